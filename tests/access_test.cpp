// Who may control the rig: control commands on the Unix socket only for the service's group
// (the kernel's peer credentials, not the socket file's mode), a read-only socket for anyone,
// and TCP control only with the token from a file. A refused client moves nothing.
#include <grp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <fstream>

#include "daemon_process.hpp"
#include "raw_client.hpp"
#include "sim_process.hpp"

using magrig::testing::DaemonProcess;
using magrig::testing::SimProcess;
using magrig::testing::TempDir;
using nlohmann::json;

namespace {

constexpr uid_t kNobody = 65534;
const std::string kSubmit =
    R"({"class":"SUBMIT","id":2,"spec":{"schedule":{"count":12,"seed":1},"settle_s":0}})";
const std::string kEstop = R"({"class":"ESTOP","id":3})";
const std::string kStatus = R"({"class":"STATUS","id":1})";
const std::string kJobs = R"({"class":"JOBS","id":4})";

json parse(const std::string& line) {
  return json::parse(line, nullptr, false);
}

// What a refused client must not have changed: no job, the table where it was, no e-stop.
void expect_rig_untouched(const std::string& socket, const SimProcess& sim,
                          const json& attitude_before) {
  const auto jobs = magrig::testing::exchange_as(0, {}, socket, {kJobs});
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(parse(jobs[0])["jobs"].size(), 0u) << jobs[0];
  const auto state = json::parse(sim.ctl("state").substr(3));
  EXPECT_EQ(state["attitude_deg"], attitude_before);
  EXPECT_EQ(state["estop"], false);
}

}  // namespace

TEST(Access, ControlSocketChecksTheKernelsPeerCredentialsNotOnlyTheFileMode) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to run clients as other users";
  group* dialout = ::getgrnam("dialout");
  if (!dialout) GTEST_SKIP() << "no dialout group on this machine";
  const gid_t control_gid = dialout->gr_gid;
  TempDir dir;
  SimProcess sim;
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["api"]["control_group"] = "dialout";
  DaemonProcess d(config, dir.path);
  // A socket file opened to everyone by mistake: the check must still hold.
  ASSERT_EQ(::chmod(dir.path.c_str(), 0755), 0);
  ASSERT_EQ(::chmod(d.socket().c_str(), 0666), 0);
  const json before = json::parse(sim.ctl("state").substr(3))["attitude_deg"];

  const auto reader =
      magrig::testing::exchange_as(kNobody, {}, d.socket(), {kStatus, kSubmit, kEstop});
  ASSERT_EQ(reader.size(), 3u) << (reader.empty() ? "" : reader[0]) << "\n" << d.log();
  EXPECT_EQ(parse(reader[0])["class"], "STATUS") << reader[0];  // reading is open
  for (int i : {1, 2}) {
    const json e = parse(reader[i]);
    EXPECT_EQ(e["class"], "ERROR") << reader[i];
    EXPECT_EQ(e["code"], "permission_denied") << reader[i];
    EXPECT_NE(e.value("message", "").find("uid 65534"), std::string::npos) << reader[i];
    EXPECT_NE(e.value("message", "").find("not in group dialout"), std::string::npos) << reader[i];
  }
  EXPECT_NE(d.log().find("refused SUBMIT"), std::string::npos) << d.log();
  expect_rig_untouched(d.socket(), sim, before);

  // The same user with the control group among its supplementary groups may submit.
  const auto member = magrig::testing::exchange_as(kNobody, {control_gid}, d.socket(), {kSubmit});
  ASSERT_EQ(member.size(), 1u);
  EXPECT_EQ(parse(member[0])["class"], "SUBMITTED") << member[0];
}

TEST(Access, ReadOnlySocketRefusesControlToEveryone) {
  TempDir dir;
  SimProcess sim;
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["api"]["read_only_socket"] = dir.path + "/ro.sock";
  DaemonProcess d(config, dir.path);
  struct stat st {};
  ASSERT_EQ(::stat((dir.path + "/ro.sock").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0666u);
  const json before = json::parse(sim.ctl("state").substr(3))["attitude_deg"];
  const int fd = magrig::testing::connect_unix(dir.path + "/ro.sock");
  ASSERT_GE(fd, 0);
  std::string rest;
  ASSERT_EQ(magrig::testing::read_lines(fd, 1, std::chrono::seconds(10), &rest).size(), 1u);
  ASSERT_TRUE(magrig::testing::send_all(fd, kStatus + "\n" + kSubmit + "\n" + kEstop + "\n"));
  const auto replies = magrig::testing::read_lines(fd, 3, std::chrono::seconds(10), &rest);
  ::close(fd);
  ASSERT_EQ(replies.size(), 3u);
  EXPECT_EQ(parse(replies[0])["class"], "STATUS");
  for (int i : {1, 2}) {
    EXPECT_EQ(parse(replies[i])["code"], "permission_denied") << replies[i];
    EXPECT_NE(replies[i].find("read-only"), std::string::npos) << replies[i];
  }
  expect_rig_untouched(d.socket(), sim, before);
}

TEST(Access, TcpControlNeedsTheTokenFromTheFile) {
  TempDir dir;
  SimProcess sim;
  const std::string token = "7f3c9a1e5b2d4f608e1a3c5b7d9f0e2a";
  const std::string token_file = dir.path + "/token";
  std::ofstream(token_file) << token << "\n";
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["api"]["tcp"] = {
      {"enabled", true}, {"address", "127.0.0.1"}, {"port", 0}, {"token_file", token_file}};

  // A token anyone can read protects nothing: refused at start, naming the file.
  ASSERT_EQ(::chmod(token_file.c_str(), 0644), 0);
  std::ofstream(dir.path + "/magrigd.json") << config.dump();
  int check_status = 0;
  const std::string out = magrig::testing::run_command(std::string(MAGRIG_BIN_DIR) +
                                                           "/magrigd --check-config --config " +
                                                           dir.path + "/magrigd.json 2>&1",
                                                       &check_status);
  EXPECT_EQ(check_status, 78);
  EXPECT_NE(out.find("api.tcp.token_file " + token_file + ": readable by others"),
            std::string::npos)
      << out;

  ASSERT_EQ(::chmod(token_file.c_str(), 0600), 0);
  DaemonProcess d(config, dir.path);
  const std::string log = d.log();
  const auto at = log.find("listening on tcp 127.0.0.1:");
  ASSERT_NE(at, std::string::npos) << log;
  const int port = std::stoi(log.substr(at + std::string("listening on tcp 127.0.0.1:").size()));
  const json before = json::parse(sim.ctl("state").substr(3))["attitude_deg"];

  auto over_tcp = [&](const std::vector<std::string>& requests) {
    return magrig::testing::exchange(magrig::testing::connect_tcp(port), requests);
  };
  json wrong = json::parse(kSubmit);
  wrong["token"] = token.substr(0, 31) + "b";  // all but the last character right
  json estop_wrong = json::parse(kEstop);
  estop_wrong["token"] = "";
  const auto refused = over_tcp({kSubmit, wrong.dump(), estop_wrong.dump()});
  ASSERT_EQ(refused.size(), 3u);
  EXPECT_NE(refused[0].find("needs \\\"token\\\""), std::string::npos) << refused[0];
  EXPECT_NE(refused[1].find("the token is wrong"), std::string::npos) << refused[1];
  EXPECT_NE(refused[2].find("the token is wrong"), std::string::npos) << refused[2];
  for (const auto& r : refused) EXPECT_EQ(parse(r)["code"], "permission_denied") << r;
  EXPECT_EQ(d.log().find(token), std::string::npos) << "the token must never be logged";
  expect_rig_untouched(d.socket(), sim, before);

  json right = json::parse(kSubmit);
  right["token"] = token;
  const auto accepted = over_tcp({right.dump()});
  ASSERT_EQ(accepted.size(), 1u);
  EXPECT_EQ(parse(accepted[0])["class"], "SUBMITTED") << accepted[0];

  // magrigctl over TCP: reading needs nothing, control needs --token-file.
  const std::string job = std::to_string(parse(accepted[0]).value("job", 0));
  const std::string ctl =
      std::string(MAGRIG_BIN_DIR) + "/magrigctl --tcp 127.0.0.1:" + std::to_string(port);
  auto run = [](const std::string& cmd, std::string* output) {
    int status = -1;
    *output = magrig::testing::run_command(cmd + " 2>&1", &status);
    return status;
  };
  std::string status, refused_abort, abort;
  EXPECT_EQ(run(ctl + " status --json", &status), 0) << status;
  EXPECT_EQ(run(ctl + " abort " + job, &refused_abort), 1) << refused_abort;
  EXPECT_NE(refused_abort.find("permission_denied"), std::string::npos) << refused_abort;
  EXPECT_EQ(run(ctl + " --token-file " + token_file + " abort " + job, &abort), 0) << abort;
}
