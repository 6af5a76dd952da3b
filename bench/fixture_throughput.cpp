// Throughput of a fixture of several sensors (issue 26; a benchmark program, not a test): the
// seed's procedure (paper-18 and paper-validation, both sessions, operator steps `auto`) on
// magrig-sim with four instruments (two HMR2300 at 154 sps, two fluxgates streaming at 100 and
// 50 Hz), run with each sensor alone and with all four. The four share the table's moves and
// settles, and are read at once, so a job of four should take about as long as its slowest
// sensor's job alone (target: ≤ 1.15×).
// Usage: magrig_bench_fixture [rounds=2]. Starts magrig-sim and magrigd itself.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include <gtest/gtest.h>  // for daemon_process.hpp's TempDir (not used here: no test runs)
#include <stdlib.h>

#include "../tests/daemon_process.hpp"
#include "../tests/fixture_rig.hpp"
#include "bench_dir.hpp"
#include "cli/api_client.hpp"

using nlohmann::json;
using namespace magrig::testing;
using magrig::bench::BenchDir;

namespace {

double job_seconds(const std::vector<std::string>& ids) {
  BenchDir dir;
  std::vector<std::string> args{"--seed", "2026"};
  for (const auto& a : fixture_sim_args()) args.push_back(a);
  SimProcess sim(args);
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  for (const auto& id : ids) config["magnetometers"].push_back(fixture_sensor_config(sim, id));
  DaemonProcess d(config, dir.path);
  magrig::cli::ApiClient c;
  if (auto e = c.connect(d.socket(), std::chrono::seconds(10))) {
    std::fprintf(stderr, "magrig_bench_fixture: %s\n", e->c_str());
    return -1;
  }
  std::string io;
  auto call = [&](json r) { return c.request(std::move(r), std::chrono::seconds(10), &io); };
  call({{"class", "WATCH"}});
  const auto t0 = std::chrono::steady_clock::now();
  const long job = call({{"class", "SUBMIT"},
                         {"spec",
                          {{"schedule", "paper-18"},
                           {"validation", "paper-validation"},
                           {"sessions", {"without_iron", "with_iron"}},
                           {"operator_steps", "auto"},
                           {"settle_s", 0.3}}}})
                       .value("job", 0L);
  while (auto ev = c.next_event(std::chrono::seconds(120), &io)) {
    if (ev->value("job", 0L) != job || ev->value("event", "") != "state") continue;
    const std::string state = ev->value("state", "");
    if (state == "done")
      return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (state == "failed" || state == "aborted") {
      std::fprintf(stderr, "magrig_bench_fixture: job %s: %s\n", state.c_str(),
                   ev->value("reason", "").c_str());
      return -1;
    }
  }
  return -1;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  const int rounds = argc > 1 ? std::max(1, std::atoi(argv[1])) : 2;
  std::map<std::string, std::vector<double>> alone;
  std::vector<double> all;
  std::vector<std::string> every;
  for (const auto& s : kFixture) every.emplace_back(s.id);
  for (int r = 0; r < rounds; ++r) {  // interleaved, so a slow spell of the machine hits both
    for (const auto& s : kFixture) alone[s.id].push_back(job_seconds({s.id}));
    all.push_back(job_seconds(every));
  }
  for (const auto& [id, t] : alone)
    if (*std::min_element(t.begin(), t.end()) < 0) return 1;
  if (*std::min_element(all.begin(), all.end()) < 0) return 1;
  std::printf("seed procedure (paper-18 + paper-validation, both sessions), median of %d\n",
              rounds);
  double slowest = 0, fastest = 1e300;
  for (const auto& s : kFixture) {
    const double t = median(alone[s.id]);
    slowest = std::max(slowest, t);
    fastest = std::min(fastest, t);
    std::printf("  %-8s alone        %6.1f s\n", s.id, t);
  }
  const double four = median(all);
  std::printf("  all four at once     %6.1f s\n", four);
  std::printf("four / slowest alone   %.3f×   (target <= 1.15×: %s)\n", four / slowest,
              four / slowest <= 1.15 ? "met" : "MISSED");
  std::printf("four / fastest alone   %.3f×\n", four / fastest);
  return four / slowest <= 1.15 ? 0 : 1;
}
