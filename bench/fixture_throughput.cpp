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
#include "cli/api_client.hpp"

using nlohmann::json;
using namespace magrig::testing;

namespace {

struct Sensor {
  const char* id;
  const char* sim;
};
constexpr Sensor kSensors[] = {
    {"board", "id=board,protocol=hmr2300,pty=0"},
    {"flipped", "id=flipped,protocol=hmr2300,mount-deg=90:0:180,pty=0"},
    {"skewed", "id=skewed,protocol=ascii-line,stream,rate-hz=100,mount-deg=30:0:0,pty=0"},
    {"rolled", "id=rolled,protocol=ascii-line,stream,rate-hz=50,mount-deg=0:0:90,pty=0"},
};

json sensor_config(const json& instrument) {
  const std::string id = instrument["id"];
  if (id == "board" || id == "flipped")
    return {{"id", id},
            {"driver", "hmr2300"},
            {"transport", "tcp"},
            {"port", instrument["tcp_port"]},
            {"rate_sps", 154},
            {"samples_per_pose", 8},
            {"discard_per_pose", 2}};
  return {{"id", id},
          {"driver", "ascii-line"},
          {"transport", "tcp"},
          {"port", instrument["tcp_port"]},
          {"sample_rate_hz", id == "skewed" ? 100 : 50},
          {"samples_per_pose", 10},
          {"discard_per_pose", 2}};
}

// One job on a fresh simulator and daemon with the sensors named; its wall time in seconds from
// SUBMIT to `done` (negative: it did not end done).
struct BenchDir {
  std::string path;
  BenchDir() {
    std::string t = (std::filesystem::temp_directory_path() / "magrig-bench-XXXXXX").string();
    path = ::mkdtemp(t.data()) ? t : std::string();
  }
  ~BenchDir() { std::filesystem::remove_all(path); }
};

double job_seconds(const std::vector<std::string>& ids) {
  BenchDir dir;
  std::vector<std::string> args{"--seed", "2026"};
  for (const auto& s : kSensors) args.insert(args.end(), {"--instrument", s.sim});
  SimProcess sim(args);
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  for (const auto& id : ids)
    for (const auto& e : sim.info()["instruments"])
      if (e["id"] == id) config["magnetometers"].push_back(sensor_config(e));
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
  for (const auto& s : kSensors) every.emplace_back(s.id);
  for (int r = 0; r < rounds; ++r) {  // interleaved, so a slow spell of the machine hits both
    for (const auto& s : kSensors) alone[s.id].push_back(job_seconds({s.id}));
    all.push_back(job_seconds(every));
  }
  for (const auto& [id, t] : alone)
    if (*std::min_element(t.begin(), t.end()) < 0) return 1;
  if (*std::min_element(all.begin(), all.end()) < 0) return 1;
  std::printf("seed procedure (paper-18 + paper-validation, both sessions), median of %d\n",
              rounds);
  double slowest = 0, fastest = 1e300;
  for (const auto& s : kSensors) {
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
