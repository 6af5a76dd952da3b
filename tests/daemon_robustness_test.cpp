// magrigd under clients that misbehave and a configuration that changes: a client that never
// reads its replies is dropped without blocking anyone else; SIGHUP reloads the schedules, and
// a reload with a broken file is refused while the daemon keeps running.
#include <gtest/gtest.h>

#include <csignal>
#include <filesystem>
#include <fstream>

#include "cli/api_client.hpp"
#include "daemon_process.hpp"
#include "raw_client.hpp"
#include "sim_process.hpp"

using namespace magrig;
using magrig::testing::DaemonProcess;
using magrig::testing::SimProcess;
using magrig::testing::TempDir;
using nlohmann::json;

TEST(DaemonRobustness, AClientThatNeverReadsIsDroppedOthersAreServed) {
  TempDir dir;
  SimProcess sim;
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["api"]["client_stall_ms"] = 1000;  // not read from, then dropped after 1 s
  DaemonProcess d(config, dir.path);
  const int fd = magrig::testing::connect_unix(d.socket());
  ASSERT_GE(fd, 0);
  // 20 000 requests, no reads: replies pile up past the 1024-message queue.
  const std::string line = R"({"class":"STATUS"})"
                           "\n";
  std::string burst;
  for (int i = 0; i < 1000; ++i) burst += line;
  // A failed send is EPIPE / ECONNRESET: the daemon hung up on us.
  for (int i = 0; i < 20 && magrig::testing::send_all(fd, burst); ++i) {
  }
  // Whether or not our writes noticed yet, reading now ends in EOF or a reset, not in 20 000
  // replies.
  const long got = magrig::testing::drain(fd);
  ::close(fd);
  EXPECT_LT(got, 20000L * 200) << "the daemon kept queueing for a client that does not read";
  magrig::cli::ApiClient other;
  ASSERT_FALSE(other.connect(d.socket(), std::chrono::seconds(5)));
  std::string io;
  EXPECT_EQ(other.request({{"class", "VERSION"}}, std::chrono::seconds(5), &io)["class"],
            "VERSION");
  // Its log line comes through a pipe and a reader thread: waited for (bounded), not assumed.
  EXPECT_TRUE(d.wait_for_log("dropped", std::chrono::seconds(20))) << d.log().substr(0, 2000);
}

TEST(DaemonRobustness, SighupReloadsSchedulesAndRefusesABrokenFile) {
  TempDir dir;
  SimProcess sim;
  std::filesystem::create_directories(dir.path + "/schedules");
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["schedules_dir"] = dir.path + "/schedules";
  DaemonProcess d(config, dir.path);
  magrig::cli::ApiClient c;
  ASSERT_FALSE(c.connect(d.socket(), std::chrono::seconds(5)));
  std::string io;
  const json spec{{"schedule", "nine"}};
  EXPECT_EQ(c.request({{"class", "SUBMIT"}, {"spec", spec}}, std::chrono::seconds(5), &io)["code"],
            "invalid_spec");
  json nine{{"name", "nine"}, {"attitudes", json::array()}};
  for (int i = 0; i < 9; ++i)
    nine["attitudes"].push_back(
        {{"yaw_deg", 40 * i}, {"pitch_deg", i % 2 ? 30 : -30}, {"roll_deg", i % 3 * 15}});
  std::ofstream(dir.path + "/schedules/nine.json") << nine.dump();
  ASSERT_EQ(d.signal(SIGHUP), 0);
  // The reload is logged; wait for that line (bounded), then the new schedule is known.
  ASSERT_TRUE(d.wait_for_log("reloaded schedules (1)", std::chrono::seconds(10))) << d.log();
  const auto r = c.request({{"class", "SUBMIT"}, {"spec", spec}}, std::chrono::seconds(5), &io);
  EXPECT_EQ(r["class"], "SUBMITTED") << r.dump();
  c.request({{"class", "ABORT"}, {"job", r["job"]}}, std::chrono::seconds(5), &io);
  // A broken file on the next SIGHUP: refused, logged, the daemon answers as before.
  std::ofstream(dir.path + "/magrigd.json") << "{ not json";
  ASSERT_EQ(d.signal(SIGHUP), 0);
  ASSERT_TRUE(d.wait_for_log("reload refused", std::chrono::seconds(10))) << d.log();
  EXPECT_EQ(c.request({{"class", "VERSION"}}, std::chrono::seconds(5), &io)["class"], "VERSION");
}

// Found when a test ended right after a SUBMIT: a stop that landed between taking a job from the
// queue and starting it was undone, the job waited for the operator and the daemon never exited.
TEST(DaemonRobustness, SigtermRightAfterASubmitStopsPromptly) {
  TempDir dir;
  SimProcess sim;
  const json config = magrig::testing::sim_daemon_config(sim, dir.path);
  for (int trial = 0; trial < 10; ++trial) {
    DaemonProcess d(config, dir.path);
    magrig::cli::ApiClient c;
    ASSERT_FALSE(c.connect(d.socket(), std::chrono::seconds(10)));
    std::string io;
    json spec = {{"schedule", {{"count", 9}, {"seed", trial}}}, {"sessions", {"without_iron"}}};
    ASSERT_EQ(
        c.request({{"class", "SUBMIT"}, {"spec", spec}}, std::chrono::seconds(10), &io)["class"],
        "SUBMITTED");
    int status = 0;
    ASSERT_TRUE(d.stop_within(SIGTERM, std::chrono::seconds(15), &status))
        << "trial " << trial << ": magrigd did not exit on SIGTERM";
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "trial " << trial;
  }
}
