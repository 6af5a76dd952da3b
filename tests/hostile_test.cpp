// Bad files, bad paths and careless clients, as a packager's machine, a curious user or an unlucky
// disk produce them: each is refused with a message naming it, nothing is deleted or hung, and
// the daemon that is running stays up.
#include <fcntl.h>
#include <grp.h>
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <thread>

#include "api_test_helpers.hpp"
#include "daemon/store.hpp"
#include "raw_client.hpp"

using namespace magrig::testing;
using nlohmann::json;

namespace {

const std::string kMagrigd = std::string(MAGRIG_BIN_DIR) + "/magrigd";

// A configuration with no rig (port 1 of the loopback), its own schedules directory.
json offline_config(const std::string& dir) {
  std::filesystem::create_directories(dir + "/schedules");
  std::filesystem::copy_file(std::string(MAGRIG_SOURCE_DIR) + "/config/schedules/paper-18.json",
                             dir + "/schedules/paper-18.json",
                             std::filesystem::copy_options::overwrite_existing);
  return {{"api", {{"unix_socket", dir + "/magrigd.sock"}}},
          {"turntable", {{"port", 1}}},
          {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
          {"store", {{"path", dir + "/magrigd.db"}}},
          {"schedules_dir", dir + "/schedules"}};
}

// Runs magrigd (bounded by `timeout`, so a hang fails instead of blocking) on the configuration.
std::string run_magrigd(const std::string& dir, const json& config, const std::string& args,
                        int* rc) {
  std::ofstream(dir + "/magrigd.json") << config.dump();
  return run_command(
      "timeout 10 " + kMagrigd + " " + args + " --config " + dir + "/magrigd.json 2>&1", rc);
}

}  // namespace

TEST(Hostile, SchedulesThatAreNotFilesAreRefusedNamingThem) {
  TempDir dir;
  json config = offline_config(dir.path);
  int rc = -1;
  std::filesystem::create_directories(dir.path + "/schedules/x.json");
  std::string out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("x.json: is a directory"), std::string::npos) << out;
  std::filesystem::remove(dir.path + "/schedules/x.json");
  ASSERT_EQ(::mkfifo((dir.path + "/schedules/y.json").c_str(), 0644), 0);
  out = run_magrigd(dir.path, config, "--check-config", &rc);  // must not wait for a writer
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("y.json: not a regular file"), std::string::npos) << out;
  out = run_magrigd(dir.path, config, "", &rc);  // nor start
  EXPECT_EQ(rc, 78) << out;
  std::filesystem::remove(dir.path + "/schedules/y.json");
  // The same name twice.
  std::filesystem::copy_file(dir.path + "/schedules/paper-18.json", dir.path + "/schedules/z.json");
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("schedule \"paper-18\" is already defined by"), std::string::npos) << out;
  std::filesystem::remove(dir.path + "/schedules/z.json");
  config["schedules_dir"] = dir.path + "/nowhere";
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("nowhere: no such directory"), std::string::npos) << out;
  // The configuration itself a FIFO.
  ASSERT_EQ(::mkfifo((dir.path + "/fifo.json").c_str(), 0644), 0);
  out = run_command(
      "timeout 10 " + kMagrigd + " --check-config --config " + dir.path + "/fifo.json 2>&1", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("not a regular file"), std::string::npos) << out;
}

TEST(Hostile, ABrokenScheduleAtSighupIsARefusedReloadAndTheDaemonServesOn) {
  TempDir dir;
  json config = offline_config(dir.path);
  std::ofstream(dir.path + "/magrigd.json") << config.dump();
  DaemonProcess d(config, dir.path);
  for (const char* kind : {"directory", "fifo"}) {
    const std::string bad = dir.path + "/schedules/bad.json";
    if (std::string(kind) == "directory")
      std::filesystem::create_directories(bad);
    else
      ASSERT_EQ(::mkfifo(bad.c_str(), 0644), 0);
    ASSERT_EQ(d.signal(SIGHUP), 0);
    EXPECT_TRUE(d.wait_for_log(std::string("reload refused: ") + bad, std::chrono::seconds(10)))
        << kind << ": " << d.log();
    auto c = connect(d);
    EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS") << kind;
    std::filesystem::remove(bad);
  }
}

TEST(Hostile, SocketPathsThatClashOrDoNotFitAreRefusedAndNothingIsDeleted) {
  TempDir dir;
  json config = offline_config(dir.path);
  int rc = -1;
  // An existing regular file at the socket's path: kept, and the daemon does not start.
  const std::string precious = dir.path + "/precious.txt";
  std::ofstream(precious) << "do not delete\n";
  config["api"]["unix_socket"] = precious;
  std::string out = run_magrigd(dir.path, config, "", &rc);
  EXPECT_NE(rc, 0) << out;
  EXPECT_NE(out.find("exists and is not a socket"), std::string::npos) << out;
  std::ifstream in(precious);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "do not delete");
  // The store's path.
  config["api"]["unix_socket"] = dir.path + "/magrigd.db";
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("is the store's own file"), std::string::npos) << out;
  // Both sockets on one path.
  config["api"]["unix_socket"] = dir.path + "/a.sock";
  config["api"]["read_only_socket"] = dir.path + "/a.sock";
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("the same path as api.unix_socket"), std::string::npos) << out;
  config["api"].erase("read_only_socket");
  // Longer than a Unix socket address holds.
  config["api"]["unix_socket"] = dir.path + "/" + std::string(120, 's') + ".sock";
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("a Unix socket path may have at most 107"), std::string::npos) << out;
}

TEST(Hostile, TheControlSocketHasItsModeAndGroupFromTheStart) {
  TempDir dir;
  const group* g = ::getgrnam("dialout");  // a group the daemon (root here) is not running as
  if (!g || ::geteuid() != 0) GTEST_SKIP() << "needs root and a dialout group";
  json config = offline_config(dir.path);
  config["api"]["control_group"] = "dialout";
  DaemonProcess d(config, dir.path);
  struct stat st {};
  ASSERT_EQ(::stat(d.socket().c_str(), &st), 0);
  EXPECT_TRUE(S_ISSOCK(st.st_mode));
  EXPECT_EQ(st.st_mode & 0777, 0660u);
  EXPECT_EQ(st.st_gid, g->gr_gid);
}

TEST(Hostile, DeepJsonIsRefusedOnEveryInputPath) {
  TempDir dir;
  json config = offline_config(dir.path);
  config["api"]["max_request_bytes"] = 16 * 1024 * 1024;
  config["turntable"]["heartbeat_timeout_ms"] = 2000;  // as on the rig where it was found
  DaemonProcess d(config, dir.path);
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  std::ofstream(dir.path + "/deep.txt")
      << "{\"class\":\"STATUS\",\"x\":" << deep << "}\n{\"class\":\"VERSION\",\"id\":2}\n";
  const std::string out =
      run_command("socat -t 5 - UNIX-CONNECT:" + d.socket() + " < " + dir.path + "/deep.txt");
  EXPECT_NE(out.find("\"code\":\"bad_json\""), std::string::npos) << out.substr(0, 300);
  EXPECT_NE(out.find("nested deeper than 64 levels"), std::string::npos) << out.substr(0, 300);
  EXPECT_NE(out.find("\"class\":\"VERSION\""), std::string::npos) << "the connection goes on";
  auto c = connect(d);
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS");
  // A configuration nested as deep.
  std::ofstream(dir.path + "/deep.json") << "{\"api\":" << deep << "}";
  int rc = -1;
  const std::string cfg =
      run_command(kMagrigd + " --check-config --config " + dir.path + "/deep.json 2>&1", &rc);
  EXPECT_EQ(rc, 78) << cfg;
  EXPECT_NE(cfg.find("nested deeper than 64 levels"), std::string::npos) << cfg;
}

TEST(Hostile, AnEmptyOrDamagedStoreIsRefusedNotOpenedAsAnEmptyHistory) {
  TempDir dir;
  json config = offline_config(dir.path);
  int rc = -1;
  {  // a store with one job
    DaemonProcess d(config, dir.path);
    auto c = connect(d);
    EXPECT_EQ(call(*c, {{"class", "SUBMIT"}, {"spec", {{"schedule", "paper-18"}}}})["class"],
              "SUBMITTED");
  }
  const std::string store = dir.path + "/magrigd.db";
  // Pages after the first overwritten with garbage.
  const auto size = std::filesystem::file_size(store);
  ASSERT_GT(size, 8192u);
  {
    std::fstream f(store, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(4096);
    const std::string junk(size - 4096, '\xA5');
    f.write(junk.data(), static_cast<std::streamsize>(junk.size()));
  }
  std::string out = run_magrigd(dir.path, config, "", &rc);
  EXPECT_EQ(rc, 73) << out;
  EXPECT_NE(out.find("store " + store + ": damaged"), std::string::npos) << out;
  EXPECT_EQ(std::filesystem::file_size(store), size) << "the damaged store must be left as it is";
  // An empty file where the store should be.
  std::filesystem::remove(store);
  std::ofstream{store};
  out = run_magrigd(dir.path, config, "", &rc);
  EXPECT_EQ(rc, 73) << out;
  EXPECT_NE(out.find("exists but is empty (0 bytes)"), std::string::npos) << out;
}

TEST(Hostile, AHalfClosedClientGetsEveryReply) {
  TempDir dir;
  DaemonProcess d(offline_config(dir.path), dir.path);
  // 5000 pipelined requests, then the client's write side closes (echo … | socat does that).
  {
    std::ofstream f(dir.path + "/many.txt");
    for (int i = 0; i < 5000; ++i) f << "{\"class\":\"VERSION\",\"id\":" << i << "}\n";
  }
  const std::string out = run_command("socat -t 20 - UNIX-CONNECT:" + d.socket() + " < " +
                                      dir.path + "/many.txt | grep -c '\"class\":\"VERSION\"'");
  EXPECT_EQ(std::stoi(out), 5000);
}

TEST(Hostile, TokenFilesThatOthersCanChangeOrThatAreBlankAreRefused) {
  TempDir dir;
  json config = offline_config(dir.path);
  const std::string token = dir.path + "/token";
  config["api"]["tcp"] = {{"enabled", true}, {"port", 0}, {"token_file", token}};
  int rc = -1;
  std::ofstream(token) << "0123456789abcdef0123\n";
  ASSERT_EQ(::chmod(token.c_str(), 0620), 0);
  std::string out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("writable by group or others"), std::string::npos) << out;
  std::ofstream(token) << std::string(20, '\t') << "\n";
  ASSERT_EQ(::chmod(token.c_str(), 0600), 0);
  out = run_magrigd(dir.path, config, "--check-config", &rc);
  EXPECT_EQ(rc, 78) << out;
  EXPECT_NE(out.find("the first line is blank"), std::string::npos) << out;
}

// FIT runs off the io thread: while the heaviest FIT we know of is computed, STATUS is answered
// at once. The heaviest is not the largest request but a small one whose step 5 runs all 199 null
// replicates of its search: 40 poses, three displaced by 7 σ radially (step 3 takes the three; the
// larger sets step 5 tries contain them, so each beats every replicate before its members' test
// refuses it; docs/method.md) — about 0.7 s in the plain build, while its
// 1.5 KB parse takes microseconds, so the other clients' FITs arrive while it runs whatever the
// build. (A thousand-sample FIT is parsed for longer than it is fitted: with fits that fast,
// whether a third FIT found the worker full was a race.) Two fits wait or run at most: of three
// clients' FITs one is `busy`. One client's requests are answered in order, one at a time: its
// second FIT, pipelined behind its first, comes after it and is not refused.
TEST(Hostile, AHeavyFitDoesNotStallTheDaemon) {
  TempDir dir;
  json config = offline_config(dir.path);
  DaemonProcess d(config, dir.path);
  json samples = json::array();
  std::mt19937_64 rng(11);
  std::normal_distribution<double> g(0, 1);
  for (int i = 0; i < 40; ++i) {
    double u[3] = {g(rng), g(rng), g(rng)};
    const double norm = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    const double r = 48000 + (i < 3 ? 70.0 : 0.0);
    samples.push_back(json{{"bx_nT", r * u[0] / norm + 10 * g(rng)},
                           {"by_nT", r * u[1] / norm + 10 * g(rng)},
                           {"bz_nT", r * u[2] / norm + 10 * g(rng)}});
  }
  std::vector<int> fitters;
  std::vector<std::string> rest(3);
  for (int k = 0; k < 3; ++k) {
    fitters.push_back(magrig::testing::connect_unix(d.socket()));
    ASSERT_GE(fitters.back(), 0);
    ASSERT_EQ(
        magrig::testing::read_lines(fitters.back(), 1, std::chrono::seconds(5), &rest[k]).size(),
        1u);
  }
  auto prober = connect(d);
  const auto send_fit = [&](int fitter, int id) {
    return magrig::testing::send_all(
        fitter, json{{"class", "FIT"}, {"id", id}, {"samples", samples}}.dump() + "\n");
  };
  ASSERT_TRUE(send_fit(fitters[0], 1));
  ASSERT_TRUE(send_fit(fitters[0], 4));  // behind 1 on the same connection
  // Until fit 1 has begun (STATUS counts the fits): the others come after it.
  const auto started = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (call(*prober, {{"class", "STATUS"}})["daemon"]["fits"] != 1 &&
         std::chrono::steady_clock::now() < started) {
  }
  ASSERT_TRUE(send_fit(fitters[1], 2));
  ASSERT_TRUE(send_fit(fitters[2], 3));
  std::vector<double> ms;
  std::map<int, json> replies;
  std::vector<int> order_on_first;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  while (replies.size() < 4 && std::chrono::steady_clock::now() < deadline) {
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(call(*prober, {{"class", "STATUS"}})["class"], "STATUS");
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    for (int k = 0; k < 3; ++k)
      for (const auto& line :
           magrig::testing::read_lines(fitters[k], 2, std::chrono::milliseconds(7), &rest[k])) {
        const json m = json::parse(line);
        replies[m.value("id", 0)] = m;
        if (k == 0) order_on_first.push_back(m.value("id", 0));
      }
  }
  for (int f : fitters) ::close(f);
  ASSERT_EQ(replies.size(), 4u);
  EXPECT_EQ(order_on_first, (std::vector<int>{1, 4}));
  EXPECT_EQ(replies[1]["class"], "FIT") << replies[1].dump().substr(0, 300);
  EXPECT_EQ(replies[4]["class"], "FIT") << replies[4].dump().substr(0, 300);
  // Client 2's and 3's FITs came while 1 ran: one of them waited, the other was refused.
  const bool second_busy = replies[2].value("code", "") == "busy";
  const bool third_busy = replies[3].value("code", "") == "busy";
  EXPECT_NE(second_busy, third_busy) << replies[2].dump().substr(0, 200) << "\n"
                                     << replies[3].dump().substr(0, 200);
  EXPECT_EQ(replies[second_busy ? 3 : 2]["class"], "FIT");

  std::sort(ms.begin(), ms.end());
  const double p99 = ms[std::min(ms.size() - 1, ms.size() * 99 / 100)];
  std::printf(
      "STATUS while three FITs ran (each %.3f s): %zu replies, p50 %.2f ms, p99 %.2f ms, max %.2f "
      "ms\n",
      replies[1].contains("summary") ? replies[1]["summary"].value("time_s", 0.0) : 0.0, ms.size(),
      ms[ms.size() / 2], p99, ms.back());
  EXPECT_GE(ms.size(), 10u) << "the fits ended too soon to show anything";
  EXPECT_LT(p99, 50.0);
}

namespace {
double cpu_seconds(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string s((std::istreambuf_iterator<char>(in)), {});
  std::istringstream fields(s.substr(s.rfind(')') + 2));
  std::string f;
  long ticks = 0;
  for (int i = 3; fields >> f; ++i)
    if (i == 14 || i == 15) ticks += std::stol(f);  // utime, stime
  return double(ticks) / double(::sysconf(_SC_CLK_TCK));
}
}  // namespace

// systemd's default nofile of 1024 and 1100 idle connections: beyond api.max_clients each gets
// ERROR too_many_clients; with the cap raised past the descriptors, accept backs off instead of
// spinning (logged once); a control client is served throughout, and a fresh one once
// descriptors are free again.
TEST(Hostile, ElevenHundredIdleConnectionsAtNofile1024) {
  rlimit own{};
  ::getrlimit(RLIMIT_NOFILE, &own);
  if (own.rlim_max < 4096) GTEST_SKIP() << "needs a hard nofile limit of 4096";
  rlimit raised = own;
  raised.rlim_cur = 4096;
  ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &raised), 0);
  for (const int max_clients : {256, 4000}) {
    TempDir dir;
    json config = offline_config(dir.path);
    config["api"]["max_clients"] = max_clients;
    config["api"]["read_only_socket"] = dir.path + "/public.sock";
    DaemonProcess d(config, dir.path);
    const rlimit limit{1024, 1024};
    ASSERT_EQ(::prlimit(d.pid(), RLIMIT_NOFILE, &limit, nullptr), 0);
    std::vector<int> idle;
    int refused = 0;
    // On the read-only socket, where anyone may connect.
    for (int i = 0; i < 1100; ++i) {
      const int fd = magrig::testing::connect_unix(dir.path + "/public.sock");
      if (fd >= 0) idle.push_back(fd);
    }
    // What each got: HELLO, too_many_clients, or (starved) nothing yet.
    for (int fd : idle) {
      const auto lines = magrig::testing::read_lines(fd, 1, std::chrono::milliseconds(20));
      if (!lines.empty() && lines[0].find("too_many_clients") != std::string::npos) ++refused;
    }
    const double cpu0 = cpu_seconds(d.pid());
    std::this_thread::sleep_for(std::chrono::seconds(2));
    const double cpu = cpu_seconds(d.pid()) - cpu0;
    EXPECT_LT(cpu, 0.5) << "max_clients " << max_clients << ": the accept loop spins";
    if (max_clients == 256)
      EXPECT_GE(refused, 1100 - 256 - 10) << "beyond the cap: ERROR too_many_clients";
    else
      EXPECT_NE(d.log().find("cannot accept a client"), std::string::npos) << d.log();
    // Root on the control socket: inside the reserve (cap) or once idle ones go (descriptors).
    if (max_clients == 4000)
      for (int k = 0; k < 100; ++k) {
        ::close(idle.back());
        idle.pop_back();
      }
    auto c = connect(d);
    EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS")
        << max_clients << d.log().substr(d.log().size() > 3000 ? d.log().size() - 3000 : 0);
    for (int fd : idle) ::close(fd);
  }
  ::setrlimit(RLIMIT_NOFILE, &own);
}

TEST(Hostile, SilentConnectionsTimeOutWatchersDoNot) {
  TempDir dir;
  json config = offline_config(dir.path);
  config["api"]["idle_timeout_ms"] = 500;
  DaemonProcess d(config, dir.path);
  const int silent = magrig::testing::connect_unix(d.socket());
  auto watcher = connect(d);
  EXPECT_EQ(call(*watcher, {{"class", "WATCH"}})["class"], "WATCH");
  const auto lines = magrig::testing::read_lines(silent, 2, std::chrono::seconds(3));
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_NE(lines[1].find("idle_timeout"), std::string::npos) << lines[1];
  EXPECT_EQ(magrig::testing::drain(silent), 0);  // then closed
  ::close(silent);
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  EXPECT_EQ(call(*watcher, {{"class", "STATUS"}})["class"], "STATUS") << "a watcher stays";
}

TEST(Hostile, NumbersAreRangeCheckedNotTruncated) {
  TempDir dir;
  DaemonProcess d(offline_config(dir.path), dir.path);
  auto c = connect(d);
  json r = call(*c, {{"class", "JOB"}, {"job", 18446744073709551615ull}});
  EXPECT_EQ(r["code"], "bad_request") << r.dump();
  EXPECT_NE(r.value("message", "").find("a whole number ≥ 1"), std::string::npos) << r.dump();
  r = call(*c, {{"class", "SUBMIT"}, {"spec", {{"schedule", {{"count", 4294967305ll}}}}}});
  EXPECT_EQ(r["code"], "invalid_spec") << r.dump();
  EXPECT_NE(r.value("message", "").find("got 4294967305"), std::string::npos) << r.dump();
  r = call(*c, {{"class", "FIT"}, {"method", 5}, {"samples", json::array()}});
  EXPECT_EQ(r["code"], "bad_request") << r.dump();
  EXPECT_NE(r.value("message", "").find("method: must be a string"), std::string::npos);
  EXPECT_EQ(call(*c, {{"class", "JOBS"}})["jobs"].size(), 0u) << "nothing was created";
}

// Limits that bound the work a client can ask for: attitudes per job, jobs queued, and big
// results read in pages.
TEST(Hostile, LimitsOnJobsAndPagedPoses) {
  TempDir dir;
  json config = offline_config(dir.path);
  config["limits"] = {{"max_attitudes_per_job", 50}, {"max_queued_jobs", 2}};
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  json many = json::array();
  for (int i = 0; i < 51; ++i) many.push_back({{"yaw_deg", i}});
  json r = call(*c, {{"class", "SUBMIT"}, {"spec", {{"schedule", many}}}});
  EXPECT_EQ(r["code"], "invalid_spec") << r.dump();
  EXPECT_NE(r.value("message", "").find("limits.max_attitudes_per_job"), std::string::npos);
  // A generated schedule is counted once expanded: 40 generated and 11 listed are 51.
  json listed = json::array();
  for (int i = 0; i < 11; ++i) listed.push_back({{"yaw_deg", i}});
  r = call(
      *c, {{"class", "SUBMIT"}, {"spec", {{"schedule", {{"count", 40}}}, {"validation", listed}}}});
  EXPECT_EQ(r["code"], "invalid_spec") << r.dump();
  EXPECT_NE(r.value("message", "").find("51 attitudes (40 in the schedule, 11 in the validation)"),
            std::string::npos)
      << r.dump();
  // No rig: the first job waits to connect and fail; two queued fill the queue.
  std::vector<long> ids;
  for (int k = 0; k < 4; ++k) {
    r = call(*c, {{"class", "SUBMIT"}, {"spec", {{"schedule", "paper-18"}}}});
    if (r["class"] == "SUBMITTED") ids.push_back(r["job"]);
  }
  EXPECT_EQ(r["code"], "queue_full") << r.dump();
  EXPECT_NE(r.value("message", "").find("limits.max_queued_jobs 2"), std::string::npos);
  EXPECT_GE(ids.size(), 2u);
  const json j = call(*c, {{"class", "JOB"}, {"job", ids[0]}, {"poses", false}});
  EXPECT_EQ(j["class"], "JOB");
  EXPECT_FALSE(j.contains("poses")) << j.dump();
  EXPECT_EQ(j["num_poses"], 0);
  const json page = call(*c, {{"class", "POSES"}, {"job", ids[0]}, {"offset", 0}, {"limit", 10}});
  EXPECT_EQ(page["class"], "POSES") << page.dump();
  EXPECT_EQ(page["total"], 0);
  EXPECT_EQ(call(*c, {{"class", "POSES"}, {"job", ids[0]}, {"limit", 5000}})["code"],
            "bad_request");
}

namespace {
// A store holding one done job with `poses` poses in each session (written directly, in one
// transaction: a real run of that size would take a day).
void large_job_store(const std::string& path, int poses) {
  {
    auto store = magrig::daemon::Store::open(path);
    ASSERT_TRUE(store) << store.error();
    ASSERT_TRUE((*store)->create_job(
        R"({"schedule_name":"large","sessions":["without_iron","with_iron"]})", "large"));
    ASSERT_TRUE((*store)->set_state(1, magrig::daemon::JobState::done, ""));
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "BEGIN", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  ASSERT_EQ(
      sqlite3_prepare_v2(
          db,
          "INSERT INTO poses(job, sensor, session, phase, pose, target_yaw, target_pitch, "
          "target_roll, yaw, pitch, roll, bx, by, bz, spread, n, rejected, t_start, t_end, flags) "
          "VALUES(1,'m0',?,'calibration',?, 0,0,0, ?,?,?, ?,?,?, 1.5,20,0, 0,1, '')",
          -1, &st, nullptr),
      SQLITE_OK);
  for (const char* session : {"without_iron", "with_iron"})
    for (int k = 0; k < poses; ++k) {
      sqlite3_bind_text(st, 1, session, -1, SQLITE_STATIC);
      sqlite3_bind_int(st, 2, k);
      for (int i = 0; i < 3; ++i) sqlite3_bind_double(st, 3 + i, 0.01 * k + 17.123456 * i);
      for (int i = 0; i < 3; ++i) sqlite3_bind_double(st, 6 + i, 48000.0 / 1.7 + k + 1.0 / 3 * i);
      ASSERT_EQ(sqlite3_step(st), SQLITE_DONE);
      sqlite3_reset(st);
    }
  sqlite3_finalize(st);
  ASSERT_EQ(sqlite3_exec(db, "COMMIT", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
}
}  // namespace

// The issue's measurement: eight read-only clients pipeline JOB on a large job and never read.
// Each has one reply computed at a time and its unread output bounded; it is not read from while
// that output is large, and dropped once it has read nothing for client_stall_ms. magrigd's peak
// RSS stays under 150 MB and a polling client is answered throughout.
TEST(Hostile, EightNonReadersPipeliningJobOnALargeJobKeepMemoryBounded) {
  TempDir dir;
  // AddressSanitizer's quarantine (256 MiB by default) would hold every freed reply: a small one
  // keeps the figure about magrigd's own memory.
  const char* asan = std::getenv("ASAN_OPTIONS");
  ::setenv(
      "ASAN_OPTIONS",
      (std::string(asan ? asan : "") + ":quarantine_size_mb=4:thread_local_quarantine_size_kb=64")
          .c_str(),
      1);
  json config = offline_config(dir.path);
  config["api"]["client_stall_ms"] = 1000;
  large_job_store(dir.path + "/magrigd.db", 10000);
  DaemonProcess d(config, dir.path);
  auto prober = connect(d);
  const json whole = call(*prober, {{"class", "JOB"}, {"job", 1}, {"poses", true}});
  ASSERT_EQ(whole["class"], "JOB") << whole.dump().substr(0, 300);
  ASSERT_EQ(whole["poses"].size(), 20000u);
  const std::size_t reply_bytes = whole.dump().size();
  const long start_kib = proc_status_kib(d.pid(), "VmRSS");
  std::vector<int> readers_not;
  const std::string request = json{{"class", "JOB"}, {"job", 1}}.dump() + "\n";
  std::string pipelined;
  for (int k = 0; k < 200; ++k) pipelined += request;
  for (int c = 0; c < 8; ++c) {
    const int fd = magrig::testing::connect_unix(d.socket());
    ASSERT_GE(fd, 0);
    // Non-blocking: the daemon stops reading, the test must not block on the rest.
    ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK);
    (void)!::write(fd, pipelined.data(), pipelined.size());
    readers_not.push_back(fd);
  }
  // Poll until every non-reader is dropped (each once its first reply is queued and it has read
  // nothing for the stall limit; the replies are built one at a time, slowly under a
  // sanitizer), the prober answered meanwhile.
  long peak_kib = 0, clients = -1;
  int probes = 0;
  double worst_ms = 0;
  const auto t_start = std::chrono::steady_clock::now();
  const auto until = t_start + std::chrono::seconds(180);
  while (std::chrono::steady_clock::now() < until && clients != 1) {
    const auto t0 = std::chrono::steady_clock::now();
    const json s = call(*prober, {{"class", "STATUS"}});
    worst_ms = std::max(
        worst_ms,
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    ASSERT_EQ(s["class"], "STATUS");
    ++probes;
    clients = s["daemon"]["clients"];
    peak_kib = std::max(peak_kib, proc_status_kib(d.pid(), "VmRSS"));
  }
  const double drop_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  const long hwm_kib = proc_status_kib(d.pid(), "VmHWM");
  for (int fd : readers_not) ::close(fd);
  std::printf(
      "8 non-readers × 200 pipelined JOB (reply %.1f MB, 20 000 poses): RSS %.1f MB before, peak "
      "%.1f MB sampled, high-water %.1f MB; all dropped after %.1f s; %d STATUS answered, "
      "slowest %.0f ms\n",
      reply_bytes / 1e6, start_kib / 1024.0, peak_kib / 1024.0, hwm_kib / 1024.0, drop_s, probes,
      worst_ms);
  EXPECT_EQ(clients, 1) << "the non-readers were not dropped";
  // Growth is what the clients cost (before: 2 GB in 60 s). The absolute figure is the
  // issue's limit for the plain build; AddressSanitizer's allocator keeps what it once held.
  EXPECT_LT(peak_kib - start_kib, 64 * 1024);
#if !defined(__SANITIZE_ADDRESS__)
  EXPECT_LT(hwm_kib, 150 * 1024);
#endif
  EXPECT_LT(worst_ms, 1000);
  // Still serves the job to whoever reads.
  EXPECT_EQ(call(*prober, {{"class", "JOB"}, {"job", 1}, {"poses", false}})["num_poses"], 20000);
}

// SUBMIT expands its schedule off the io thread: four clients pipelining five SUBMITs each (each
// takes about 0.4 s) of a generated 1 000-pose schedule (the most a count may ask; refused only
// after expansion, for a bad session) do not delay STATUS; every SUBMIT is answered, in order on
// its connection.
TEST(Hostile, SubmitExpansionDoesNotStallTheDaemon) {
  TempDir dir;
  DaemonProcess d(offline_config(dir.path), dir.path);
  auto prober = connect(d);
  std::vector<int> clients;
  std::vector<std::string> rest(4);
  for (int c = 0; c < 4; ++c) {
    clients.push_back(magrig::testing::connect_unix(d.socket()));
    ASSERT_GE(clients.back(), 0);
    ASSERT_EQ(
        magrig::testing::read_lines(clients.back(), 1, std::chrono::seconds(5), &rest[c]).size(),
        1u);
    std::string lines;
    for (int k = 0; k < 2; ++k)
      lines += json{{"class", "SUBMIT"},
                    {"id", k},
                    {"spec", {{"schedule", {{"count", 1000}}}, {"sessions", {"bogus"}}}}}
                   .dump() +
               "\n";
    ASSERT_TRUE(magrig::testing::send_all(clients.back(), lines));
  }
  std::vector<double> ms;
  std::vector<std::vector<int>> ids(4);
  std::size_t answered = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  while (answered < 8 && std::chrono::steady_clock::now() < deadline) {
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(call(*prober, {{"class", "STATUS"}})["class"], "STATUS");
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    for (int c = 0; c < 4; ++c)
      for (const auto& line :
           magrig::testing::read_lines(clients[c], 50, std::chrono::milliseconds(2), &rest[c])) {
        const json m = json::parse(line);
        EXPECT_EQ(m.value("code", ""), "invalid_spec") << line.substr(0, 200);
        EXPECT_NE(m.value("message", "").find("spec.sessions"), std::string::npos) << line;
        ids[c].push_back(m.value("id", -1));
        ++answered;
      }
  }
  for (int fd : clients) ::close(fd);
  ASSERT_EQ(answered, 8u);
  for (const auto& on_one : ids) EXPECT_TRUE(std::is_sorted(on_one.begin(), on_one.end()));
  std::sort(ms.begin(), ms.end());
  const double p99 = ms[std::min(ms.size() - 1, ms.size() * 99 / 100)];
  std::printf(
      "STATUS while 8 SUBMITs of 1 000 generated poses expanded: %zu replies, p50 %.2f ms, p99 "
      "%.2f ms, max %.2f ms\n",
      ms.size(), ms[ms.size() / 2], p99, ms.back());
  EXPECT_LT(p99, 50.0);
}

// Slow requests have workers of their own (issue 24: one worker served PLAN, planned SUBMITs and
// JOB, and a JOB waited 4.1 s behind them): while three clients PLAN 40 vector poses and three
// SUBMIT schedules planned the same way (refused after planning, for a bad session), a JOB is
// answered within a second throughout, and every slow request is answered.
TEST(Hostile, AJobIsAnsweredWithinASecondWhilePlansAndPlannedSubmitsRun) {
  TempDir dir;
  DaemonProcess d(offline_config(dir.path), dir.path);
  auto prober = connect(d);
  const json submitted = call(*prober, {{"class", "SUBMIT"}, {"spec", {{"schedule", "paper-18"}}}});
  ASSERT_EQ(submitted["class"], "SUBMITTED") << submitted.dump();
  // The SUBMITs plan 40 vector poses (1.1 s each in a plain build): three of them on the JOB's
  // worker held it 4.1 s before the plan worker, 0.75 s with 20 poses, which would not show it.
  // The PLANs plan 20 with 2 restarts (a quarter of the default 8's work): they share the plan
  // worker either way.
  const json plan{{"count", 40}, {"model", "vector"}};
  std::vector<int> clients;
  std::vector<std::string> rest(6);
  for (int c = 0; c < 6; ++c) {
    clients.push_back(magrig::testing::connect_unix(d.socket()));
    ASSERT_GE(clients.back(), 0);
    ASSERT_EQ(
        magrig::testing::read_lines(clients.back(), 1, std::chrono::seconds(5), &rest[c]).size(),
        1u);
    json request = c < 3 ? json{{"class", "PLAN"},
                                {"id", c},
                                {"count", 20},
                                {"model", "vector"},
                                {"restarts", 2}}
                         : json{{"class", "SUBMIT"},
                                {"id", c},
                                {"spec",
                                 {{"schedule", {{"plan", plan}}},
                                  {"method", "vector"},
                                  {"sessions", {"bogus"}}}}};
    ASSERT_TRUE(magrig::testing::send_all(clients.back(), request.dump() + "\n"));
  }
  std::vector<double> ms;
  std::map<int, json> replies;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(600);
  while (replies.size() < 6 && std::chrono::steady_clock::now() < deadline) {
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(call(*prober, {{"class", "JOB"}, {"job", submitted["job"]}})["class"], "JOB");
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    for (int c = 0; c < 6; ++c)
      for (const auto& line :
           magrig::testing::read_lines(clients[c], 1, std::chrono::milliseconds(5), &rest[c]))
        replies[c] = json::parse(line);
  }
  for (int fd : clients) ::close(fd);
  ASSERT_EQ(replies.size(), 6u);
  for (int c = 0; c < 3; ++c) EXPECT_EQ(replies[c]["class"], "PLAN") << replies[c].dump();
  for (int c = 3; c < 6; ++c) {
    EXPECT_EQ(replies[c].value("code", ""), "invalid_spec") << replies[c].dump().substr(0, 300);
    EXPECT_NE(replies[c].value("message", "").find("spec.sessions"), std::string::npos);
  }
  std::sort(ms.begin(), ms.end());
  std::printf(
      "JOB while 3 PLANs and 3 planned SUBMITs ran: %zu replies, p50 %.2f ms, max %.2f ms\n",
      ms.size(), ms[ms.size() / 2], ms.back());
  EXPECT_LT(ms.back(), 1000.0);
}

// A 16 MiB request (api.max_request_bytes allows it) is parsed and freed off the io loop: another
// client's STATUS is answered again and again while it is parsed (before: the io loop stood
// still for its parse, 2.08 s under ASan, and the table's watchdog feed with it), it is answered,
// and the polling goes on for 3 s after, while the request is freed: its 8 million values took
// 1.5 s to free on the io loop in 3 runs of 10 beside another daemon's PLANs (Worker's queue kept
// a copy of the freeing task, Worker.APostedTasksState…), which polling that stopped at the
// answer missed and CI's run of f6a740c caught once.
TEST(Hostile, ASixteenMiBRequestIsParsedOffTheIoLoop) {
  TempDir dir;
  json config = offline_config(dir.path);
  config["api"]["max_request_bytes"] = 16 * 1024 * 1024;
  config["turntable"]["heartbeat_timeout_ms"] = 2000;  // as on the rig where it was found
  DaemonProcess d(config, dir.path);
  auto prober = connect(d);
  std::string big = R"({"class":"STATUS","id":"big","pad":[0)";
  big.reserve(16 * 1024 * 1024);
  while (big.size() < 16 * 1024 * 1024 - 64) big += ",0";
  big += "]}\n";
  const int fd = magrig::testing::connect_unix(d.socket());
  ASSERT_GE(fd, 0);
  std::string rest;
  ASSERT_EQ(magrig::testing::read_lines(fd, 1, std::chrono::seconds(5), &rest).size(), 1u);
  using Clock = std::chrono::steady_clock;
  std::atomic<Clock::rep> sent_at{0}, answered_at{0};
  std::string answer;
  std::thread sender([&] {
    EXPECT_TRUE(magrig::testing::send_all(fd, big));
    sent_at = Clock::now().time_since_epoch().count();
    const auto lines = magrig::testing::read_lines(fd, 1, std::chrono::seconds(120), &rest);
    if (!lines.empty()) answer = lines[0];
    answered_at = Clock::now().time_since_epoch().count();
  });
  std::vector<Clock::rep> probes;  // when each STATUS of the prober was answered
  const auto after_answer = std::chrono::duration_cast<Clock::duration>(std::chrono::seconds(3));
  while (answered_at == 0 ||
         Clock::now().time_since_epoch().count() < answered_at + after_answer.count()) {
    EXPECT_EQ(call(*prober, {{"class", "STATUS"}})["class"], "STATUS");
    probes.push_back(Clock::now().time_since_epoch().count());
  }
  sender.join();
  ::close(fd);
  ASSERT_EQ(json::parse(answer).value("class", ""), "STATUS") << answer.substr(0, 200);
  const auto during = std::count_if(probes.begin(), probes.end(),
                                    [&](Clock::rep t) { return t > sent_at && t < answered_at; });
  const double window_ms =
      std::chrono::duration<double, std::milli>(Clock::duration(answered_at - sent_at)).count();
  Clock::rep longest = 0;  // the longest the prober waited for one answer
  for (std::size_t i = 1; i < probes.size(); ++i)
    longest = std::max(longest, probes[i] - probes[i - 1]);
  std::printf(
      "16 MiB request: %.0f ms from its last byte to its reply, %ld STATUS answered meanwhile, "
      "longest wait for one %.0f ms\n",
      window_ms, static_cast<long>(during),
      std::chrono::duration<double, std::milli>(Clock::duration(longest)).count());
  EXPECT_GE(during, 20);
  EXPECT_EQ(d.log().find("io loop has not run"), std::string::npos) << d.log();
}
