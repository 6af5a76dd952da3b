#pragma once
// Runs magrigd for a test with a configuration pointing at a SimProcess, in a fresh directory.
// Ready when its log says it listens (read from its stderr by a thread, which also keeps the
// pipe drained); stopped with SIGTERM, or killed with SIGKILL when a test wants a crash.
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <mutex>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <thread>

#include "sim_process.hpp"

namespace magrig::testing {

// ascii_line: the simulator must run `--magnetometer-protocol ascii-line` (a fluxgate with 1 nT
// resolution); otherwise the HMR2300 (6.67 nT counts).
inline nlohmann::json sim_daemon_config(const SimProcess& sim, const std::string& dir,
                                        bool ascii_line = false) {
  nlohmann::json magnetometer =
      ascii_line
          ? nlohmann::json{{"driver", "ascii-line"},          {"transport", "tcp"},
                           {"port", sim.magnetometer_port()}, {"poll_command", "D\r\n"},
                           {"samples_per_pose", 8},           {"discard_per_pose", 1}}
          : nlohmann::json{
                {"driver", "hmr2300"}, {"transport", "tcp"},    {"port", sim.magnetometer_port()},
                {"rate_sps", 154},     {"samples_per_pose", 8}, {"discard_per_pose", 2}};
  return {{"api", {{"unix_socket", dir + "/magrigd.sock"}}},
          {"turntable",
           {{"port", sim.modbus_port()},
            {"axes",
             {{{"min_deg", -360},
               {"max_deg", 360},
               {"rate_deg_per_s", 360},
               {"acceleration_deg_per_s2", 1500}},
              {{"min_deg", -60},
               {"max_deg", 60},
               {"rate_deg_per_s", 240},
               {"acceleration_deg_per_s2", 1200}},
              {{"min_deg", -60},
               {"max_deg", 60},
               {"rate_deg_per_s", 240},
               {"acceleration_deg_per_s2", 1200}}}}}},
          {"magnetometer", magnetometer},
          {"store", {{"path", dir + "/magrigd.db"}}},
          {"schedules_dir", std::string(MAGRIG_SOURCE_DIR) + "/config/schedules"}};
}

class DaemonProcess {
 public:
  DaemonProcess(const nlohmann::json& config, const std::string& dir) : dir_(dir) {
    std::ofstream(dir + "/magrigd.json") << config.dump(2);
    start();
  }
  ~DaemonProcess() { stop(SIGTERM); }

  std::string socket() const { return dir_ + "/magrigd.sock"; }
  std::string log() {
    std::lock_guard l(m_);
    return log_;
  }
  void start() {
    int err[2];
    if (::pipe2(err, O_CLOEXEC) != 0) throw std::runtime_error("pipe");
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, err[1], STDERR_FILENO);
    std::string bin = std::string(MAGRIG_BIN_DIR) + "/magrigd", flag = "--config",
                file = dir_ + "/magrigd.json";
    char* argv[] = {bin.data(), flag.data(), file.data(), nullptr};
    if (posix_spawn(&pid_, argv[0], &fa, nullptr, argv, environ) != 0)
      throw std::runtime_error("spawn magrigd");
    posix_spawn_file_actions_destroy(&fa);
    ::close(err[1]);
    {
      std::lock_guard l(m_);
      log_.clear();
      eof_ = false;
    }
    reader_ = std::thread([this, fd = err[0]] {
      char b[4096];
      ssize_t n;
      while ((n = ::read(fd, b, sizeof b)) > 0) {
        std::lock_guard l(m_);
        log_.append(b, static_cast<size_t>(n));
        cv_.notify_all();
      }
      ::close(fd);
      std::lock_guard l(m_);
      eof_ = true;
      cv_.notify_all();
    });
    std::unique_lock l(m_);
    if (!cv_.wait_for(l, std::chrono::seconds(20),
                      [&] { return eof_ || log_.find("listening on") != std::string::npos; }) ||
        eof_) {
      const std::string log = log_;
      l.unlock();
      stop(SIGKILL);  // no thread left running: the exception reaches the test, not terminate()
      throw std::runtime_error("magrigd did not start: " + log);
    }
  }
  int signal(int sig) { return pid_ > 0 ? ::kill(pid_, sig) : -1; }
  pid_t pid() const { return pid_; }
  // Waits (bounded) until the daemon's log contains the text.
  bool wait_for_log(const std::string& text, std::chrono::seconds limit) {
    std::unique_lock l(m_);
    return cv_.wait_for(l, limit, [&] { return log_.find(text) != std::string::npos; });
  }
  // Ends the daemon (SIGTERM: clean; SIGKILL: a crash) and waits for it.
  int stop(int sig) {
    if (pid_ <= 0) return -1;
    ::kill(pid_, sig);
    int status = 0;
    ::waitpid(pid_, &status, 0);
    pid_ = -1;
    if (reader_.joinable()) reader_.join();
    return status;
  }
  // As stop(), but a daemon that has not exited within `limit` is killed: returns false then.
  bool stop_within(int sig, std::chrono::milliseconds limit, int* status) {
    if (pid_ <= 0) return false;
    ::kill(pid_, sig);
    const auto deadline = std::chrono::steady_clock::now() + limit;
    pid_t done = 0;
    while ((done = ::waitpid(pid_, status, WNOHANG)) == 0 &&
           std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(std::chrono::milliseconds(5));  // bounded poll of the exit
    if (done == 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, status, 0);
    }
    pid_ = -1;
    if (reader_.joinable()) reader_.join();
    return done == pid_ || done > 0;
  }

 private:
  std::string dir_;
  pid_t pid_ = -1;
  std::thread reader_;
  std::mutex m_;
  std::condition_variable cv_;
  std::string log_;
  bool eof_ = false;
};

// A field of /proc/PID/status in kB (VmRSS, VmHWM), -1 when absent.
inline long proc_status_kib(pid_t pid, const std::string& field) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string key;
  long value = -1;
  while (in >> key)
    if (key == field + ":") {
      in >> value;
      break;
    }
  return value;
}

// A whole file as it is on disk; empty when it cannot be opened.
inline std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// Runs a shell command; returns its standard output (append " 2>&1" for errors too) and, if
// asked, its exit status (-1 when it did not exit normally).
inline std::string run_command(const std::string& cmd, int* exit_status = nullptr) {
  FILE* p = ::popen(cmd.c_str(), "r");
  std::string out;
  char b[4096];
  while (p && std::fgets(b, sizeof b, p)) out += b;
  const int rc = p ? ::pclose(p) : -1;
  if (exit_status) *exit_status = rc != -1 && WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  return out;
}

// A fresh directory for one test, removed afterwards.
struct TempDir {
  std::string path;
  TempDir() {
    path = std::filesystem::temp_directory_path() /
           ("magrig-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(path);
    std::filesystem::create_directories(path);
  }
  ~TempDir() { std::filesystem::remove_all(path); }
};

}  // namespace magrig::testing
