// Device faults during real jobs, injected with the simulator's fault controls: link faults to
// the table are ridden out (reconnect, re-issue the pose) or end in a named failure after the
// configured attempts; faults of the table halt it; magnetometer garbage, spikes, silence and a
// dropped link are rejected, resynchronised, re-sampled or reconnected. Throughout, the daemon
// answers STATUS and nothing already measured is lost.
#include <gtest/gtest.h>

#include <functional>

#include "api_test_helpers.hpp"

using namespace magrig::testing;
using nlohmann::json;

namespace {

// Runs a job from its events: confirms each operator step, hands every progress event to
// `on_progress` (which injects the fault), and returns the JOB once the job has ended. STATUS is
// asked on a second connection at every event; `max_status_ms` is its slowest reply.
json drive_job(DaemonProcess& d, const json& spec,
               const std::function<void(const json&)>& on_progress, double* max_status_ms) {
  auto c = connect(d);
  auto probe = connect(d);
  EXPECT_EQ(call(*c, {{"class", "WATCH"}})["enable"], true);
  const json sub = call(*c, {{"class", "SUBMIT"}, {"spec", spec}});
  EXPECT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub.value("job", 0L);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(150);
  std::string io;
  *max_status_ms = 0;
  while (std::chrono::steady_clock::now() < deadline) {
    auto e = c->next_event(std::chrono::milliseconds(250), &io);
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(call(*probe, {{"class", "STATUS"}})["class"], "STATUS");
    *max_status_ms = std::max(
        *max_status_ms,
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    if (!e || e->value("job", 0L) != id) continue;
    const std::string kind = e->value("event", "");
    if (kind == "operator") call(*c, {{"class", "CONFIRM"}, {"job", id}});
    if (kind == "progress") on_progress(*e);
    if (kind == "state") {
      const std::string s = e->value("state", "");
      if (s == "done" || s == "failed" || s == "aborted") break;
    }
  }
  return job(*c, id);
}

// True once, at the first progress event of `reason` at or after pose `pose`.
std::function<bool(const json&)> once_at(int pose, std::string reason) {
  auto fired = std::make_shared<bool>(false);
  return [=](const json& e) {
    if (*fired || e.value("reason", "") != reason || e.value("pose", 0) < pose) return false;
    return *fired = true;
  };
}

int sum_samples(const json& j) {
  int n = 0;
  for (const auto& p : j["poses"]) n += p["samples"].get<int>() + p["rejected"].get<int>();
  return n;
}

json one_session_spec() {
  return small_spec(false);
}

}  // namespace

TEST(Faults, DroppedConnectionAndExceptionRepliesDuringMovesAreRiddenOut) {
  Rig rig;
  // Named references, not a structured binding: clang 14 cannot capture those in a lambda.
  auto& sim = rig.sim;
  auto& d = rig.daemon;
  auto drop_at = once_at(3, "moving"), exception_at = once_at(8, "moving");
  double max_status_ms = 0;
  const json j = drive_job(
      d, one_session_spec(),
      [&](const json& e) {
        if (drop_at(e)) {
          EXPECT_EQ(sim.ctl("modbus drop 1"), "OK");
        }
        if (exception_at(e)) {
          EXPECT_EQ(sim.ctl("modbus exception 4 2"), "OK");
        }
      },
      &max_status_ms);
  ASSERT_EQ(j["state"], "done") << j.dump();
  EXPECT_EQ(j["poses"].size(), 14u + 4u);
  EXPECT_EQ(j["samples_stored"], sum_samples(j));
  EXPECT_NE(d.log().find("re-issuing the pose (2 of 3) after modbus_exception"), std::string::npos)
      << d.log();
  EXPECT_LT(max_status_ms, 1000);
}

TEST(Faults, TableThatStopsAnsweringFailsTheJobNamedAfterTheConfiguredAttempts) {
  TempDir dir;
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["turntable"]["response_timeout_ms"] = 150;
  config["turntable"]["max_attempts"] = 2;
  config["turntable"]["pose_attempts"] = 2;
  // Short enough that the lapse is certain before the test clears the fault (the failing
  // attempts and the halt take about 2 s).
  config["turntable"]["heartbeat_timeout_ms"] = 500;
  DaemonProcess d(config, dir.path);
  auto silence_at = once_at(4, "moving");
  double max_status_ms = 0;
  const json j = drive_job(
      d, one_session_spec(),
      [&](const json& e) {
        if (silence_at(e)) {
          EXPECT_EQ(sim.ctl("modbus timeout on"), "OK");
        }
      },
      &max_status_ms);
  ASSERT_EQ(j["state"], "failed") << j.dump();
  const std::string reason = j.value("reason", "");
  EXPECT_NE(reason.find("without_iron calibration pose"), std::string::npos) << reason;
  EXPECT_NE(reason.find("timeout"), std::string::npos) << reason;
  EXPECT_NE(reason.find("(the move was issued 2 times)"), std::string::npos) << reason;
  EXPECT_GE(j["poses"].size(), 3u);  // measured before the fault: kept
  EXPECT_EQ(j["samples_stored"], sum_samples(j));
  EXPECT_LT(max_status_ms, 1000);  // the socket thread never waits for the table
  // Without our heartbeat the table stops itself; once the link is back magrigd clears that
  // latch (its own watchdog's) and says so.
  EXPECT_EQ(sim.ctl("modbus timeout off"), "OK");
  EXPECT_TRUE(d.wait_for_log("cleared its heartbeat_lost latch", std::chrono::seconds(20)))
      << d.log();
}

TEST(Faults, HeartbeatLossStopsTheTableAndFailsTheJobNamed) {
  TempDir dir;
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["turntable"]["heartbeat_timeout_ms"] = 300;
  config["turntable"]["response_timeout_ms"] = 2000;
  DaemonProcess d(config, dir.path);
  auto slow_at = once_at(3, "moving");
  double max_status_ms = 0;
  const json j = drive_job(
      d, one_session_spec(),
      [&](const json& e) {
        if (slow_at(e)) {  // every reply now takes longer than the table's watchdog allows
          EXPECT_EQ(sim.ctl("modbus delay 400"), "OK");
        }
      },
      &max_status_ms);
  ASSERT_EQ(j["state"], "failed") << j.dump();
  EXPECT_NE(j.value("reason", "").find("heartbeat_lost"), std::string::npos) << j.dump();
  EXPECT_GE(j["poses"].size(), 2u);
  EXPECT_EQ(j["samples_stored"], sum_samples(j));
  EXPECT_LT(max_status_ms, 1000);
  EXPECT_EQ(sim.ctl("modbus delay 0"), "OK");
  EXPECT_TRUE(d.wait_for_log("cleared its heartbeat_lost latch", std::chrono::seconds(20)))
      << d.log();
  EXPECT_EQ(json::parse(sim.ctl("state").substr(3))["heartbeat_lost"], false);
}
