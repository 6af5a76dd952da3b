// Scale of `magrigctl fit` (issue 10, item 8): wall time and peak RSS from a CSV of many readings
// to the result, for `ellipsoid` and `vector`, measured on the real binary as a user runs it (a
// child process; its peak RSS from wait4). Targets: 10⁶ readings in ≤ 3 s and ≤ 200 MB; memory
// linear in poses, not readings, where readings are grouped by pose (10⁷ in bounded memory).
// Usage: magrig_bench_fit_scale [readings=1000000] [readings_per_pose...]
//   (default cases: 1000 and 10000 readings per pose, and 1: every reading its own attitude).
#include <fcntl.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "sim/physics.hpp"

using namespace magrig;

namespace {

// Readings of a random sensor at random attitudes within ±60° pitch/roll, `per_pose` readings of
// 1 nT noise each per attitude, written as they are generated (no copy held).
void write_csv(const std::string& path, long readings, long per_pose) {
  std::mt19937_64 rng(7);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  std::normal_distribution<double> noise(0, 1);
  std::FILE* f = std::fopen(path.c_str(), "w");
  std::fputs(per_pose > 1 ? "pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n"
                          : "yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n",
             f);
  for (long p = 0; p * per_pose < readings; ++p) {
    const Attitude a{yaw(rng), tilt(rng), tilt(rng)};
    const Vec3 h = sim::true_reading(sensor, m, a);
    for (long k = 0; k < per_pose; ++k) {
      if (per_pose > 1) std::fprintf(f, "%ld,", p);
      const Vec3 r = h + sim::draw_xyz([&] { return noise(rng); });
      std::fprintf(f, "%.4f,%.4f,%.4f,%.3f,%.3f,%.3f\n", a.yaw_deg, a.pitch_deg, a.roll_deg, r.x(),
                   r.y(), r.z());
    }
  }
  std::fclose(f);
}

struct Run {
  double wall_s = 0;
  double max_rss_MB = 0;
  int status = -1;
};

Run run_fit(const std::string& csv, const std::string& method) {
  const std::string bin = std::string(MAGRIG_BIN_DIR) + "/magrigctl";
  std::vector<std::string> args = {bin, "fit", csv, "--method", method, "--json"};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
  const auto t0 = std::chrono::steady_clock::now();
  pid_t pid = 0;
  Run run;
  if (posix_spawn(&pid, bin.c_str(), &actions, nullptr, argv.data(), environ) != 0) return run;
  int status = 0;
  rusage usage{};
  ::wait4(pid, &status, 0, &usage);
  run.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  run.max_rss_MB = double(usage.ru_maxrss) / 1024.0;
  run.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  posix_spawn_file_actions_destroy(&actions);
  return run;
}

}  // namespace

int main(int argc, char** argv) {
  const long readings = argc > 1 ? std::atol(argv[1]) : 1'000'000;
  std::vector<long> per_pose_cases;
  for (int i = 2; i < argc; ++i) per_pose_cases.push_back(std::atol(argv[i]));
  if (per_pose_cases.empty()) per_pose_cases = {1000, 10000, 1};
  const auto dir =
      std::filesystem::temp_directory_path() / ("magrig-bench-scale-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  std::printf("%10s %10s %10s %10s %12s %6s\n", "readings", "per_pose", "method", "wall_s",
              "max_rss_MB", "exit");
  int failures = 0;
  for (long per_pose : per_pose_cases) {
    const std::string csv = dir / ("readings-" + std::to_string(per_pose) + ".csv");
    write_csv(csv, readings, per_pose);
    for (const char* method : {"ellipsoid", "vector"}) {
      const Run r = run_fit(csv, method);
      std::printf("%10ld %10ld %10s %10.2f %12.1f %6d\n", readings, per_pose, method, r.wall_s,
                  r.max_rss_MB, r.status);
      std::fflush(stdout);
      failures += r.status != 0;
    }
    std::filesystem::remove(csv);
  }
  std::filesystem::remove_all(dir);
  return failures ? 1 : 0;
}
