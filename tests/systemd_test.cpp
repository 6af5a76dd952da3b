// The service as systemd runs it: the units verify, the hardening scores, READY=1 / STATUS= /
// WATCHDOG=1 arrive on a NOTIFY_SOCKET the test owns, and a socket passed by socket activation
// is used. READY does not wait for hardware: these daemons point at a turntable that is not there.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <thread>

#include "cli/api_client.hpp"
#include "daemon_process.hpp"

extern char** environ;

using magrig::testing::run_command;
using magrig::testing::TempDir;

namespace {

// A configuration whose turntable and magnetometer are absent (port 1 of the loopback).
std::string write_config(const std::string& dir) {
  nlohmann::json c{{"api", {{"unix_socket", dir + "/own.sock"}}},
                   {"turntable", {{"port", 1}}},
                   {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
                   {"store", {{"path", dir + "/magrigd.db"}}},
                   {"schedules_dir", std::string(MAGRIG_SOURCE_DIR) + "/config/schedules"}};
  std::ofstream(dir + "/magrigd.json") << c.dump();
  return dir + "/magrigd.json";
}

// Starts a process; its stderr goes to /dev/null, or to a pipe whose read end is stored in *err.
pid_t spawn(const std::vector<std::string>& args, const std::vector<std::string>& extra_env,
            int* err = nullptr) {
  std::vector<std::string> env;
  for (char** e = environ; *e; ++e) env.emplace_back(*e);
  env.insert(env.end(), extra_env.begin(), extra_env.end());
  std::vector<char*> argv, envp;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  for (const auto& e : env) envp.push_back(const_cast<char*>(e.c_str()));
  envp.push_back(nullptr);
  pid_t pid = -1;
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  int p[2] = {-1, -1};
  if (err && ::pipe2(p, O_CLOEXEC) == 0)
    posix_spawn_file_actions_adddup2(&fa, p[1], STDERR_FILENO);
  else
    posix_spawn_file_actions_addopen(&fa, STDERR_FILENO, "/dev/null", O_WRONLY, 0);
  posix_spawnp(&pid, argv[0], &fa, nullptr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&fa);
  if (err) {
    ::close(p[1]);
    *err = p[0];
  }
  return pid;
}

}  // namespace

TEST(Systemd, UnitsVerify) {
  TempDir dir;
  std::ifstream in(std::string(MAGRIG_SOURCE_DIR) + "/systemd/magrigd.service");
  std::stringstream ss;
  ss << in.rdbuf();
  // The unit as installed, with ExecStart pointing at this build's binary.
  const std::string unit = std::regex_replace(ss.str(), std::regex("/usr/sbin/magrigd"),
                                              std::string(MAGRIG_BIN_DIR) + "/magrigd");
  std::ofstream(dir.path + "/magrigd.service") << unit;
  std::filesystem::copy_file(std::string(MAGRIG_SOURCE_DIR) + "/systemd/magrigd.socket",
                             dir.path + "/magrigd.socket");
  int status = -1;
  const std::string out = run_command("systemd-analyze verify --man=no " + dir.path +
                                          "/magrigd.service " + dir.path + "/magrigd.socket 2>&1",
                                      &status);
  EXPECT_EQ(status, 0) << out;
  EXPECT_EQ(out.find("rror"), std::string::npos) << out;
}

TEST(Systemd, HardeningExposureAtMostTwo) {
  const std::string out =
      run_command("systemd-analyze security --offline=true " + std::string(MAGRIG_SOURCE_DIR) +
                  "/systemd/magrigd.service 2>&1");
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      out, m, std::regex(R"(Overall exposure level for magrigd.service: ([0-9.]+))")))
      << out;
  EXPECT_LE(std::stod(m[1]), 2.0) << out;  // gpsd's unit scores 9.6, chrony's restricted unit 2.1
}

TEST(Systemd, ReadyStatusAndWatchdogOnTheNotifySocket) {
  TempDir dir;
  const std::string notify = dir.path + "/notify";
  const int fd = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, notify.c_str(), sizeof a.sun_path - 1);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  timeval tv{10, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  const pid_t pid =
      spawn({std::string(MAGRIG_BIN_DIR) + "/magrigd", "--config", write_config(dir.path)},
            {"NOTIFY_SOCKET=" + notify, "WATCHDOG_USEC=300000"});
  ASSERT_GT(pid, 0);
  std::string ready;
  int watchdogs = 0;
  std::vector<std::string> statuses;
  for (int i = 0; i < 50 && (ready.empty() || watchdogs < 3); ++i) {
    char b[1024];
    const ssize_t n = ::recv(fd, b, sizeof b, 0);
    if (n <= 0) break;
    const std::string msg(b, static_cast<size_t>(n));
    if (msg.find("READY=1") != std::string::npos) ready = msg;
    if (msg.find("WATCHDOG=1") != std::string::npos) ++watchdogs;
    if (msg.find("STATUS=") != std::string::npos) statuses.push_back(msg);
  }
  ::kill(pid, SIGTERM);
  int st = 0;
  ::waitpid(pid, &st, 0);
  ::close(fd);
  ASSERT_FALSE(ready.empty()) << "no READY=1 although the rig is absent";
  EXPECT_NE(ready.find("STATUS="), std::string::npos) << ready;
  EXPECT_GE(watchdogs, 3);
  bool says_why = false;
  for (const auto& s : statuses) says_why = says_why || s.find("turntable") != std::string::npos;
  EXPECT_TRUE(says_why) << "STATUS should say the turntable is not connected";
  EXPECT_TRUE(WIFEXITED(st) && WEXITSTATUS(st) == 0);
}

TEST(Systemd, SocketActivationUsesThePassedSocket) {
  TempDir dir;
  const std::string activated = dir.path + "/activated.sock";
  int err = -1;
  const pid_t pid =
      spawn({"systemd-socket-activate", "-l", activated, "--fdname=api",
             std::string(MAGRIG_BIN_DIR) + "/magrigd", "--config", write_config(dir.path)},
            {}, &err);
  ASSERT_GT(pid, 0);
  // systemd-socket-activate says "Listening on …" once bound, and starts magrigd on the first
  // connection with the socket as fd 3 named "api".
  std::string said;
  char ch;
  while (said.find("Listening on") == std::string::npos && ::read(err, &ch, 1) == 1) said += ch;
  ASSERT_NE(said.find("Listening on"), std::string::npos) << said;
  magrig::cli::ApiClient c;
  auto e = c.connect(activated, std::chrono::seconds(10));
  ASSERT_FALSE(e) << *e;
  EXPECT_EQ(c.hello()["class"], "HELLO");
  std::string io;
  EXPECT_EQ(c.request({{"class", "VERSION"}}, std::chrono::seconds(5), &io)["class"], "VERSION");
  EXPECT_FALSE(
      std::filesystem::exists(dir.path + "/own.sock"));  // it did not make a socket of its own
  ::kill(pid, SIGTERM);
  ::waitpid(pid, nullptr, 0);
  ::close(err);
}

// `cmake --install` (staged with DESTDIR): the unit's ExecStart, magrigd's default --config and
// the configuration's schedules_dir all follow the configured prefix (GNUInstallDirs: /etc for
// /usr); a second install keeps an edited configuration and puts the default beside it.
TEST(Systemd, InstallPathsMatchAndAnEditedConfigurationIsKept) {
  TempDir dir;
  const std::string build = std::string(MAGRIG_BIN_DIR) + "/..";
  int rc = -1;
  std::string out = run_command("DESTDIR=" + dir.path + " cmake --install " + build + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  const std::string prefix = run_command("sed -n 's/^CMAKE_INSTALL_PREFIX:PATH=//p' " + build +
                                         "/CMakeCache.txt | tr -d '\\n'");
  const std::string sysconf = prefix == "/usr" ? "/etc" : prefix + "/etc";
  const std::string unit =
      run_command("cat " + dir.path + prefix + "/lib/systemd/system/magrigd.service");
  EXPECT_NE(unit.find("ExecStart=" + prefix + "/sbin/magrigd --config " + sysconf +
                      "/magrigd/magrigd.json"),
            std::string::npos)
      << unit;
  const std::string staged_config = dir.path + sysconf + "/magrigd/magrigd.json";
  const std::string config = run_command("cat " + staged_config);
  EXPECT_NE(config.find("\"schedules_dir\": \"" + sysconf + "/magrigd/schedules\""),
            std::string::npos)
      << config;
  EXPECT_NE(run_command(dir.path + prefix + "/sbin/magrigd --help")
                .find(sysconf + "/magrigd/magrigd.json"),
            std::string::npos);
  std::ofstream(staged_config) << "{\"edited\": true}\n";
  out = run_command("DESTDIR=" + dir.path + " cmake --install " + build + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_EQ(run_command("cat " + staged_config), "{\"edited\": true}\n");
  EXPECT_NE(run_command("cat " + staged_config + ".dist").find("schedules_dir"), std::string::npos);
}
