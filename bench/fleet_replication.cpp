// Replication to the fleet's PostgreSQL (issue 27; a benchmark program, not a test): a real
// server from initdb with fsync on (tests/postgres_server.hpp), a real store, the Replicator as
// magrigd runs it. Two figures: one job of 10⁴ readings, from its final state until the store's
// outbox no longer holds it (target ≤ 1 s); a backlog of 1 000 jobs of the seed's size (18 poses
// of 10 readings) drained (target ≥ 20 jobs/s).
// Usage: magrig_bench_fleet [rounds=5].
#include <gtest/gtest.h>  // for daemon_process.hpp's TempDir (not used here: no test runs)

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <thread>

#include "../tests/fleet_jobs.hpp"
#include "../tests/postgres_server.hpp"
#include "bench_dir.hpp"
#include "daemon/replicator.hpp"

using namespace magrig;
using namespace magrig::testing;
using magrig::bench::BenchDir;

namespace {

double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// Until the outbox is empty, looking every millisecond.
double drain_s(daemon::Store& store, const PostgresServer& pg, const std::string& pw,
               const std::string& rig, double* connected_at = nullptr) {
  daemon::ReplicatorOptions o;
  o.pg = {pg.conninfo(), pw, "bench", false, 10, 60, {}};
  o.rig_id = rig;
  o.idle_poll_s = 0.001;
  daemon::Replicator r(store, o);
  const double t0 = now_s();
  r.start();
  while (store.outbox_stats().pending > 0)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  const double t = now_s() - t0;
  if (connected_at) *connected_at = t;
  r.stop();
  return t;
}

}  // namespace

int main(int argc, char** argv) {
  const int rounds = argc > 1 ? std::atoi(argv[1]) : 5;
  PostgresServer pg(/*durable=*/true);
  BenchDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  std::mt19937_64 rng(27);
  {
    auto store = daemon::Store::open(dir.path + "/one.db");
    if (!store) return std::fprintf(stderr, "%s\n", store.error().c_str()), 1;
    // 50 poses of 200 readings: 10⁴ readings. Delivered once to connect and migrate, then timed
    // as a redelivery (the job made final again), which replaces every row.
    const long id = add_finished_job(*store.value(), rng, 50, 200, JobState::done);
    drain_s(*store.value(), pg, pw, "bench-one");
    std::vector<double> t;
    for (int i = 0; i < rounds; ++i) {
      (void)store.value()->set_state(id, JobState::done, "");
      t.push_back(drain_s(*store.value(), pg, pw, "bench-one"));
    }
    std::sort(t.begin(), t.end());
    std::printf(
        "one job of 10000 readings: median %.3f s, max %.3f s over %d (target <= 1 s; "
        "includes connecting)\n",
        t[t.size() / 2], t.back(), rounds);
  }
  {
    auto store = daemon::Store::open(dir.path + "/backlog.db");
    if (!store) return std::fprintf(stderr, "%s\n", store.error().c_str()), 1;
    for (int i = 0; i < 1000; ++i)
      add_finished_job(*store.value(), rng, 18, 10, i % 10 ? JobState::done : JobState::failed);
    const double t = drain_s(*store.value(), pg, pw, "bench-backlog");
    std::printf(
        "backlog of 1000 jobs (18 poses x 10 readings): %.2f s, %.0f jobs/s "
        "(target >= 20)\n",
        t, 1000 / t);
    std::printf("server holds %s jobs, %s readings\n",
                pg.scalar("SELECT count(*) FROM jobs").c_str(),
                pg.scalar("SELECT count(*) FROM readings").c_str());
  }
  return 0;
}
