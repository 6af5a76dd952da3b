// End-to-end figures on the simulator's defaults (a benchmark program, not a test):
//  - a paper-18 job with both sessions and paper-validation: raw with-iron total-field errors
//    against the RMS after correction on the validation attitudes (target ≤ 2 nT);
//  - STATUS latency while the job runs, with 50 clients polling (target p99 < 5 ms).
// Usage: magrig_bench_daemon [clients=50]. Starts magrig-sim and magrigd itself.
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>
#include <vector>

#include "../tests/sim_process.hpp"
#include "cli/api_client.hpp"

using nlohmann::json;

int main(int argc, char** argv) {
  const int clients = argc > 1 ? std::atoi(argv[1]) : 50;
  const std::string dir =
      std::filesystem::temp_directory_path() / ("magrig-bench-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  magrig::testing::SimProcess sim({"--seed", "2026", "--magnetometer-protocol", "ascii-line"});
  std::ifstream in(std::string(MAGRIG_SOURCE_DIR) + "/config/magrigd-sim.json");
  json config = json::parse(in);
  config["turntable"]["port"] = sim.modbus_port();
  config["magnetometer"]["port"] = sim.magnetometer_port();
  config["api"]["unix_socket"] = dir + "/magrigd.sock";
  config["store"]["path"] = dir + "/magrigd.db";
  config["schedules_dir"] = std::string(MAGRIG_SOURCE_DIR) + "/config/schedules";
  std::ofstream(dir + "/magrigd.json") << config.dump();
  std::string bin = std::string(MAGRIG_BIN_DIR) + "/magrigd", flag = "--config",
              file = dir + "/magrigd.json";
  char* args[] = {bin.data(), flag.data(), file.data(), nullptr};
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, STDERR_FILENO, (dir + "/magrigd.log").c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  pid_t pid = 0;
  posix_spawn(&pid, args[0], &fa, nullptr, args, environ);
  magrig::cli::ApiClient c;
  std::optional<std::string> e;
  for (int i = 0; i < 200 && (e = c.connect(dir + "/magrigd.sock", std::chrono::seconds(2))); ++i)
    std::this_thread::sleep_for(
        std::chrono::milliseconds(25));  // start-up of a benchmark, not a test
  if (e) {
    std::fprintf(stderr, "magrig_bench_daemon: %s\n", e->c_str());
    return 1;
  }
  std::string io;
  auto call = [&](json r) { return c.request(std::move(r), std::chrono::seconds(10), &io); };
  call({{"class", "WATCH"}});
  const long job = call(
      {{"class", "SUBMIT"},
       {"spec",
        {{"schedule", "paper-18"}, {"validation", "paper-validation"}, {"settle_s", 0.2}}}})["job"];

  std::atomic<bool> running{true};
  std::mutex m;
  std::vector<double> latencies_ms;
  std::vector<std::thread> pollers;
  for (int i = 0; i < clients; ++i)
    pollers.emplace_back([&] {
      magrig::cli::ApiClient p;
      if (p.connect(dir + "/magrigd.sock", std::chrono::seconds(5))) return;
      std::vector<double> mine;
      std::string err;
      while (running) {
        const auto t0 = std::chrono::steady_clock::now();
        auto r = p.request({{"class", "STATUS"}}, std::chrono::seconds(5), &err);
        if (r.is_null()) break;
        mine.push_back(
            std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                .count());
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      }
      std::lock_guard l(m);
      latencies_ms.insert(latencies_ms.end(), mine.begin(), mine.end());
    });
  const auto t0 = std::chrono::steady_clock::now();
  std::string state;
  while (true) {
    auto ev = c.next_event(std::chrono::seconds(30), &io);
    if (!ev) break;
    if (ev->value("job", 0L) != job) continue;
    if (ev->value("event", "") == "operator") {
      if (ev->value("prompt", "").find("mount the iron block") != std::string::npos)
        sim.ctl("iron on");
      call({{"class", "CONFIRM"}, {"job", job}});
    }
    if (ev->value("event", "") == "state") {
      state = ev->value("state", "");
      if (state == "done" || state == "failed" || state == "aborted") break;
    }
  }
  const double job_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  running = false;
  for (auto& t : pollers) t.join();
  const json j = call({{"class", "JOB"}, {"job", job}});
  ::kill(pid, SIGTERM);
  ::waitpid(pid, nullptr, 0);
  std::filesystem::remove_all(dir);
  if (state != "done") {
    std::fprintf(stderr, "magrig_bench_daemon: job %s: %s\n", state.c_str(),
                 j.value("reason", "").c_str());
    return 1;
  }
  std::sort(latencies_ms.begin(), latencies_ms.end());
  auto pct = [&](double p) {
    return latencies_ms.empty() ? NAN
                                : latencies_ms[static_cast<size_t>(p * (latencies_ms.size() - 1))];
  };
  const auto& cmp = j["result"]["comparison"];
  double ss = 0;
  for (const auto& r : cmp["rows"]) ss += std::pow(double(r["error_after_nT"]), 2);
  const double rms_after = std::sqrt(ss / cmp["rows"].size());
  std::printf(
      "paper-18, both sessions, paper-validation on the simulator (seed 2026, ascii-line fluxgate, "
      "1 nT)\n");
  std::printf("job time                          %.1f s\n", job_s);
  std::printf("with-iron error before correction  max %.1f nT, rms %.1f nT\n",
              double(cmp["max_abs_error_before_nT"]), double(cmp["rms_error_before_nT"]));
  std::printf(
      "after correction                   max %.2f nT, rms %.2f nT   (target rms <= 2 nT: %s)\n",
      double(cmp["max_abs_error_after_nT"]), rms_after, rms_after <= 2 ? "met" : "MISSED");
  std::printf(
      "STATUS latency, %d clients polling  n %zu, p50 %.2f ms, p99 %.2f ms, max %.2f ms   (target "
      "p99 < 5 ms: %s)\n",
      clients, latencies_ms.size(), pct(0.5), pct(0.99),
      latencies_ms.empty() ? NAN : latencies_ms.back(), pct(0.99) < 5 ? "met" : "MISSED");
  return rms_after <= 2 && pct(0.99) < 5 ? 0 : 1;
}
