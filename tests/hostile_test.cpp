// Bad files, bad paths and careless clients, as a packager's machine, a curious user or an unlucky
// disk produce them: each is refused with a message naming it, nothing is deleted or hung, and
// the daemon that is running stays up.
#include <grp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "api_test_helpers.hpp"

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
