// magrigd's log as the journal receives it. The test plays journald: in a mount namespace of its
// own it mounts a tmpfs on /run and binds /run/systemd/journal/socket there (the path libsystemd
// sends to), then starts magrigd as systemd starts a service, with JOURNAL_STREAM naming its
// stderr. Entries are read in the journal's native protocol (systemd's "Native Journal
// Protocol" document), as journald parses them.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/mount.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli/api_client.hpp"
#include "daemon_process.hpp"

extern char** environ;

using magrig::testing::SimProcess;
using magrig::testing::TempDir;
using nlohmann::json;

namespace {

using Entry = std::map<std::string, std::string>;

// KEY=VALUE\n, or KEY\n + 64-bit little-endian length + VALUE + \n for a value with newlines.
Entry parse_entry(const std::string& d) {
  Entry e;
  size_t at = 0;
  while (at < d.size()) {
    const size_t nl = d.find('\n', at);
    const std::string line = d.substr(at, nl - at);
    const size_t eq = line.find('=');
    if (eq != std::string::npos) {
      e[line.substr(0, eq)] = line.substr(eq + 1);
      at = nl + 1;
      continue;
    }
    uint64_t n = 0;
    std::memcpy(&n, d.data() + nl + 1, 8);
    e[line] = d.substr(nl + 9, n);
    at = nl + 9 + n + 1;
  }
  return e;
}

// A tmpfs on /run in a mount namespace of our own (before any thread exists), so the journal's
// socket path is ours and nothing of the machine's is touched. False, with why, where that is
// not allowed (not root).
bool private_run(std::string* why) {
  if (::unshare(CLONE_NEWNS) != 0 ||
      ::mount("none", "/", nullptr, MS_REC | MS_PRIVATE, nullptr) != 0 ||
      ::mount("tmpfs", "/run", "tmpfs", 0, "size=4m") != 0) {
    *why = std::string("needs a private mount namespace (root): ") + std::strerror(errno);
    return false;
  }
  return true;
}

class FakeJournal {
 public:
  FakeJournal() {
    std::filesystem::create_directories("/run/systemd/journal");
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strcpy(a.sun_path, "/run/systemd/journal/socket");
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0)
      throw std::runtime_error(std::string("bind the journal socket: ") + std::strerror(errno));
    int big = 1 << 22;  // a burst of pose events must not be dropped by our buffer
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &big, sizeof big);
  }
  ~FakeJournal() { ::close(fd_); }
  // Reads entries until one satisfies `until` (true) or `limit` passes (false).
  bool read_until(const std::function<bool(const Entry&)>& until, std::chrono::seconds limit) {
    const auto deadline = std::chrono::steady_clock::now() + limit;
    std::string buf(1 << 20, '\0');
    while (std::chrono::steady_clock::now() < deadline) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 200) <= 0) continue;
      const ssize_t n = ::recv(fd_, buf.data(), buf.size(), 0);
      if (n <= 0) continue;
      entries.push_back(parse_entry(buf.substr(0, static_cast<size_t>(n))));
      if (until(entries.back())) return true;
    }
    return false;
  }
  std::vector<Entry> entries;

 private:
  int fd_ = -1;
};

bool has(const Entry& e, const std::string& text) {
  auto m = e.find("MESSAGE");
  return m != e.end() && m->second.find(text) != std::string::npos;
}

// magrigd started as systemd starts a service: stderr a pipe (the journal's stream),
// JOURNAL_STREAM its device:inode.
class ServiceDaemon {
 public:
  ServiceDaemon(const json& config, const std::string& dir) {
    std::ofstream(dir + "/magrigd.json") << config.dump();
    int err[2];
    if (::pipe2(err, O_CLOEXEC) != 0) throw std::runtime_error("pipe");
    struct stat st {};
    ::fstat(err[1], &st);
    std::vector<std::string> env;
    for (char** e = environ; *e; ++e)
      if (std::strncmp(*e, "JOURNAL_STREAM=", 15) != 0) env.emplace_back(*e);
    env.push_back("JOURNAL_STREAM=" + std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino));
    std::vector<char*> envp;
    for (auto& s : env) envp.push_back(s.data());
    envp.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, err[1], STDERR_FILENO);
    std::string bin = std::string(MAGRIG_BIN_DIR) + "/magrigd", flag = "--config",
                file = dir + "/magrigd.json";
    char* argv[] = {bin.data(), flag.data(), file.data(), nullptr};
    if (posix_spawn(&pid_, argv[0], &fa, nullptr, argv, envp.data()) != 0)
      throw std::runtime_error("spawn magrigd");
    posix_spawn_file_actions_destroy(&fa);
    ::close(err[1]);
    stderr_ = err[0];
  }
  ~ServiceDaemon() {
    ::kill(pid_, SIGTERM);
    ::waitpid(pid_, nullptr, 0);
    ::close(stderr_);
  }
  // Reads the stream until it holds every text, or `limit` passes; what it holds.
  std::string read_stderr(const std::vector<std::string>& texts, std::chrono::milliseconds limit) {
    const auto deadline = std::chrono::steady_clock::now() + limit;
    auto all = [&] {
      for (const auto& t : texts)
        if (text_.find(t) == std::string::npos) return false;
      return true;
    };
    while (!all()) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      pollfd p{stderr_, POLLIN, 0};
      if (left.count() <= 0 || ::poll(&p, 1, static_cast<int>(left.count())) <= 0) break;
      char b[4096];
      const ssize_t n = ::read(stderr_, b, sizeof b);
      if (n <= 0) break;
      text_.append(b, static_cast<size_t>(n));
    }
    return text_;
  }

 private:
  pid_t pid_ = -1;
  int stderr_ = -1;
  std::string text_;
};

json job_spec() {
  return {{"schedule", {{"count", 9}, {"seed", 4}}},
          {"sessions", {"without_iron"}},
          {"operator_steps", "auto"},
          {"samples_per_pose", 4},
          {"settle_s", 0.05}};
}

}  // namespace

TEST(Journal, EntriesCarryPrioritiesAndTheJobSessionPhaseAndPoseAsFields) {
  std::string why;
  if (!private_run(&why)) GTEST_SKIP() << why;
  FakeJournal journal;
  TempDir dir;
  SimProcess sim({"--seed", "8", "--magnetometer-protocol", "ascii-line"});
  ServiceDaemon d(magrig::testing::sim_daemon_config(sim, dir.path, true), dir.path);
  ASSERT_TRUE(journal.read_until([](const Entry& e) { return has(e, "listening on"); },
                                 std::chrono::seconds(20)))
      << d.read_stderr({}, std::chrono::milliseconds(0));
  magrig::cli::ApiClient c;
  ASSERT_FALSE(c.connect(dir.path + "/magrigd.sock", std::chrono::seconds(5)));
  std::string io;
  const auto sub =
      c.request({{"class", "SUBMIT"}, {"spec", job_spec()}}, std::chrono::seconds(10), &io);
  ASSERT_EQ(sub.value("class", ""), "SUBMITTED") << sub.dump() << io;
  const long id = sub["job"];
  ASSERT_TRUE(journal.read_until([](const Entry& e) { return has(e, "\"state\":\"done\""); },
                                 std::chrono::seconds(120)))
      << d.read_stderr({}, std::chrono::milliseconds(0));
  // An emergency stop: its alarm is news a journal query for warnings must find.
  c.request({{"class", "ESTOP"}}, std::chrono::seconds(10), &io);
  ASSERT_TRUE(journal.read_until([](const Entry& e) { return has(e, "\"event\":\"alarm\""); },
                                 std::chrono::seconds(20)));

  int poses = 0;
  for (const auto& e : journal.entries) {
    EXPECT_EQ(e.at("SYSLOG_IDENTIFIER"), "magrigd");
    ASSERT_TRUE(e.count("PRIORITY"));
    const std::string& m = e.at("MESSAGE");
    EXPECT_EQ(m.rfind("info:", 0), std::string::npos) << m;  // the priority says it, not text
    if (has(e, "listening on")) {
      EXPECT_EQ(e.at("PRIORITY"), "6");
    }
    if (has(e, "\"event\":\"alarm\"")) {
      EXPECT_EQ(e.at("PRIORITY"), "4") << m;
    }
    if (!has(e, "\"event\":\"pose\"")) continue;
    // Each pose's entry names its job, session, phase and pose as its message does.
    const auto event = json::parse(m);
    ++poses;
    EXPECT_EQ(e.at("PRIORITY"), "6");
    EXPECT_EQ(e.at("JOB"), std::to_string(id));
    EXPECT_EQ(e.at("SESSION"), "without_iron");
    EXPECT_EQ(e.at("PHASE"), "calibration");
    EXPECT_EQ(e.at("POSE"), std::to_string(event["pose"].get<int>()));
  }
  EXPECT_EQ(poses, 9);
  // Every line went to the journal; stderr, the journal's stream, held none of them twice.
  const std::string text = d.read_stderr({}, std::chrono::milliseconds(0));
  EXPECT_EQ(text.find("listening on"), std::string::npos) << text;
}

TEST(Journal, WithoutJournaldTheStreamGetsPriorityPrefixes) {
  // JOURNAL_STREAM says stderr is the journal, but nothing listens on the journal's socket (a
  // journald that stopped): each line goes to stderr with the "<N>" prefix the stream reads.
  std::string why;
  if (!private_run(&why)) GTEST_SKIP() << why;
  TempDir dir;
  json config{{"api", {{"unix_socket", dir.path + "/magrigd.sock"}}},
              {"turntable", {{"port", 1}}},
              {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
              {"store", {{"path", dir.path + "/magrigd.db"}}},
              {"schedules_dir", std::string(MAGRIG_SOURCE_DIR) + "/config/schedules"}};
  ServiceDaemon d(config, dir.path);
  // The turntable is absent (port 1): a warning.
  const std::string text =
      d.read_stderr({"<6>listening on", "<4>turntable not connected"}, std::chrono::seconds(20));
  EXPECT_NE(text.find("<6>listening on"), std::string::npos) << text;
  EXPECT_NE(text.find("<4>turntable not connected"), std::string::npos) << text;
  EXPECT_EQ(text.find("info:"), std::string::npos) << text;
}
