#pragma once
// Starts `magrig-sim serve` for a test on free ports and a fresh pty, and waits for the line it
// prints once it listens (no sleeps). Closing its stdin ends it; the destructor reaps it.
// PeerProcess does the same for an independent peer (a Python rig) that talks on its stdin.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

extern char** environ;

namespace magrig::testing {

// Spawns `args` with its stdin and stdout on pipes and waits (bounded, no sleeps) for the one
// JSON line it prints once it is ready; returns that line parsed.
inline nlohmann::json spawn_until_ready(const std::vector<std::string>& args, pid_t* pid,
                                        int* stdin_fd, int* stdout_fd) {
  int in[2], out[2];
  if (::pipe2(in, O_CLOEXEC) != 0 || ::pipe2(out, O_CLOEXEC) != 0) throw std::runtime_error("pipe");
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, in[0], STDIN_FILENO);
  posix_spawn_file_actions_adddup2(&fa, out[1], STDOUT_FILENO);
  std::vector<std::string> copy = args;
  std::vector<char*> argv;
  for (auto& a : copy) argv.push_back(a.data());
  argv.push_back(nullptr);
  if (posix_spawn(pid, argv[0], &fa, nullptr, argv.data(), environ) != 0)
    throw std::runtime_error("spawn " + args[0]);
  posix_spawn_file_actions_destroy(&fa);
  ::close(in[0]);
  ::close(out[1]);
  *stdin_fd = in[1];
  *stdout_fd = out[0];
  std::string line;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (line.find('\n') == std::string::npos) {
    pollfd p{*stdout_fd, POLLIN, 0};
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0 || ::poll(&p, 1, static_cast<int>(left.count())) <= 0)
      throw std::runtime_error(args[0] + " did not start");
    char ch;  // a byte at a time: what follows the line stays unread, for PeerProcess
    if (::read(*stdout_fd, &ch, 1) != 1)
      throw std::runtime_error(args[0] + " exited before it was ready");
    line += ch;
  }
  return nlohmann::json::parse(line.substr(0, line.find('\n')));
}

// Closes the child's stdin (its signal to exit) and reaps it, killing it if it lingers.
inline void close_and_reap(pid_t pid, int stdin_fd, int stdout_fd) {
  ::close(stdin_fd);
  ::close(stdout_fd);
  for (int i = 0; i < 500; ++i) {
    if (::waitpid(pid, nullptr, WNOHANG) == pid) return;
    ::usleep(10000);  // reaping, not synchronising: the child exits on EOF within a poll period
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, nullptr, 0);
}

class SimProcess {
 public:
  explicit SimProcess(std::vector<std::string> extra_args = {}) {
    std::vector<std::string> args = {std::string(MAGRIG_BIN_DIR) + "/magrig-sim", "serve"};
    args.insert(args.end(), extra_args.begin(), extra_args.end());
    info_ = spawn_until_ready(args, &pid_, &stdin_, &stdout_);
  }
  ~SimProcess() { close_and_reap(pid_, stdin_, stdout_); }
  SimProcess(const SimProcess&) = delete;
  SimProcess& operator=(const SimProcess&) = delete;

  int modbus_port() const { return info_["modbus_tcp_port"]; }
  int magnetometer_port() const { return info_["magnetometer_tcp_port"]; }
  int ctl_port() const { return info_["ctl_port"]; }
  int acutrol_port() const { return info_["acutrol_tcp_port"]; }
  std::string magnetometer_pty() const { return info_["magnetometer_pty"]; }
  // The ready line: also `instruments`, [{id, tcp_port, pty}] (--instrument).
  const nlohmann::json& info() const { return info_; }

  // Sends a control command (`magrig-sim ctl`); returns its reply line.
  std::string ctl(const std::string& command) const {
    const std::string cmd = std::string(MAGRIG_BIN_DIR) + "/magrig-sim ctl --port " +
                            std::to_string(ctl_port()) + " " + command + " 2>&1";
    FILE* p = ::popen(cmd.c_str(), "r");
    std::string out;
    char b[512];
    while (p && std::fgets(b, sizeof b, p)) out += b;
    if (p) ::pclose(p);
    while (!out.empty() && out.back() == '\n') out.pop_back();
    return out;
  }

 private:
  pid_t pid_ = -1;
  int stdin_ = -1, stdout_ = -1;
  nlohmann::json info_;
};

// A peer program that prints one JSON line when ready and takes commands on stdin, answering
// each with one line.
class PeerProcess {
 public:
  explicit PeerProcess(const std::vector<std::string>& args)
      : info_(spawn_until_ready(args, &pid_, &stdin_, &stdout_)) {}
  ~PeerProcess() { close_and_reap(pid_, stdin_, stdout_); }
  PeerProcess(const PeerProcess&) = delete;
  PeerProcess& operator=(const PeerProcess&) = delete;
  const nlohmann::json& info() const { return info_; }
  // Sends one command line; returns the peer's reply line ("" if none within 10 s).
  std::string command(const std::string& line) {
    const std::string out = line + "\n";
    if (::write(stdin_, out.data(), out.size()) != static_cast<ssize_t>(out.size())) return "";
    std::string reply;
    char ch;
    pollfd p{stdout_, POLLIN, 0};
    while (::poll(&p, 1, 10000) > 0 && ::read(stdout_, &ch, 1) == 1 && ch != '\n') reply += ch;
    return reply;
  }

 private:
  pid_t pid_ = -1;
  int stdin_ = -1, stdout_ = -1;
  nlohmann::json info_;
};

}  // namespace magrig::testing
