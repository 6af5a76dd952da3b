// The rig's lifecycle at human and failure time scales, against the simulator: an operator who
// takes many watchdog timeouts, a daemon killed and restarted after the table's watchdog tripped,
// an e-stop and its RESET, SIGTERM mid-job, a second daemon on the same store, watchers that
// attach late, a controller that restarts with other power-on settings, a streaming instrument
// whose readings while moving must never reach a pose, wrong instrument settings, and the seed's
// procedure on an ACUTROL-style rig that is not ours (tests/peers/acutrol_rig.py).
#include <gtest/gtest.h>

#include <functional>

#include <filesystem>
#include <fstream>
#include <future>
#include <thread>

#include "api_test_helpers.hpp"
#include "daemon/store.hpp"
#include "ml_oracle.hpp"
#include "sim/physics.hpp"

using namespace magrig;
using namespace magrig::testing;
using magrig::testing::EllipsoidOracle;
using nlohmann::json;

namespace {

constexpr int kHeartbeatMs = 300;  // short, so that waiting 10× as long stays quick

json sim_state(const SimProcess& sim) {
  const std::string s = sim.ctl("state");
  EXPECT_EQ(s.rfind("OK ", 0), 0u) << s;
  return s.rfind("OK ", 0) == 0 ? json::parse(s.substr(3)) : json::object();
}

json status(ApiClient& c) {
  return call(c, {{"class", "STATUS"}});
}

// Polls STATUS (bounded) until the predicate holds; returns the last reply.
template <typename Pred>
json until_status(ApiClient& c, Pred pred, std::chrono::seconds limit = std::chrono::seconds(20)) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  json s = status(c);
  while (!pred(s) && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));  // polling an observable state
    s = status(c);
  }
  return s;
}

// The next event (bounded) that satisfies the predicate, or null.
template <typename Pred>
json next_event_where(ApiClient& c, Pred pred,
                      std::chrono::seconds limit = std::chrono::seconds(60)) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  std::string io;
  while (std::chrono::steady_clock::now() < deadline) {
    auto e = c.next_event(std::chrono::milliseconds(200), &io);
    if (e && pred(*e)) return *e;
  }
  return nullptr;
}

json config_with_heartbeat(const SimProcess& sim, const std::string& dir, bool ascii = false) {
  json config = sim_daemon_config(sim, dir, ascii);
  config["turntable"]["heartbeat_timeout_ms"] = kHeartbeatMs;
  return config;
}

json quick_spec(int count = 10) {
  return {{"schedule", {{"count", count}, {"seed", 5}}},
          {"sessions", {"without_iron"}},
          {"settle_s", 0.1},
          {"samples_per_pose", 6},
          {"discard_per_pose", 1}};
}

long submit(ApiClient& c, const json& spec) {
  const json r = call(c, {{"class", "SUBMIT"}, {"spec", spec}});
  EXPECT_EQ(r["class"], "SUBMITTED") << r.dump();
  return r.value("job", 0L);
}

bool running_at_pose(const json& j, int pose) {
  return j["state"] == "running" && j["poses"].size() >= static_cast<size_t>(pose);
}

std::string ctl_cmd(const DaemonProcess& d) {
  return std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
}

// A person at both operator steps: waits `wait` at each (calling `meanwhile` then), mounts the
// simulator's iron block at the second, confirms.
void answer_operator_steps(ApiClient& c, const SimProcess& sim, long id,
                           std::chrono::milliseconds wait,
                           const std::function<void()>& meanwhile = {}) {
  for (const char* step : {"remove the iron block", "mount the iron block"}) {
    json j = until(c, id, [&](const json& j) { return waiting_for(j, step); });
    ASSERT_TRUE(waiting_for(j, step)) << j.dump();
    std::this_thread::sleep_for(wait);
    if (meanwhile) meanwhile();
    EXPECT_TRUE(status(c)["turntable"]["faults"].empty());
    if (std::string(step) == "mount the iron block") {
      EXPECT_EQ(sim.ctl("iron on"), "OK iron on");
    }
    EXPECT_EQ(call(c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  }
}

// The table stands still, but for its settling ring (a few 1e-4°), over 0.3 s.
void expect_table_still(const SimProcess& sim) {
  const json s1 = sim_state(sim);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const json s2 = sim_state(sim);
  for (int n = 0; n < 3; ++n)
    EXPECT_NEAR(s2["attitude_deg"][n].get<double>(), s1["attitude_deg"][n].get<double>(), 0.01)
        << "the table must be halted: " << s1.dump() << " then " << s2.dump();
}

}  // namespace

// The operator takes ten times the table's watchdog timeout at each step: the table never
// halts, the job ends done.
TEST(Lifecycle, AnOperatorWhoTakesTenWatchdogTimeoutsDoesNotFailTheJob) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  json spec = quick_spec();
  spec["sessions"] = {"without_iron", "with_iron"};
  const long id = submit(*c, spec);
  // A person: 3 s, ten watchdog timeouts, at each step.
  answer_operator_steps(*c, sim, id, std::chrono::milliseconds(10 * kHeartbeatMs), [&] {
    const json s = sim_state(sim);
    EXPECT_EQ(s["heartbeat_lost"], false) << s.dump();
  });
  const json j = until(*c, id, [](const json& j) {
    return j["state"] != "running" && j["state"] != "awaiting_operator" && j["state"] != "fitting";
  });
  EXPECT_EQ(j["state"], "done") << j.dump();
  // Idle afterwards, for as long again: still fed.
  std::this_thread::sleep_for(std::chrono::milliseconds(10 * kHeartbeatMs));
  EXPECT_EQ(sim_state(sim)["heartbeat_lost"], false);
}

// A stalled magrigd (SIGSTOP) stops feeding, and the table's watchdog trips as it should; once
// it runs again it clears that latch, its own, and goes on.
TEST(Lifecycle, AStalledDaemonLetsTheTablesWatchdogTrip) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  until_status(*c, [](const json& s) { return s["turntable"]["connected"] == true; });
  ASSERT_EQ(d.signal(SIGSTOP), 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(3 * kHeartbeatMs));
  EXPECT_EQ(sim_state(sim)["heartbeat_lost"], true);
  ASSERT_EQ(d.signal(SIGCONT), 0);
  EXPECT_TRUE(d.wait_for_log("cleared its heartbeat_lost latch", std::chrono::seconds(10)))
      << d.log();
  EXPECT_EQ(sim_state(sim)["heartbeat_lost"], false);
  EXPECT_TRUE(status(*c)["turntable"]["faults"].empty());
}

// magrigd killed mid-job and restarted only after three watchdog timeouts: the table has halted
// on its own (that is what the watchdog is for), the restarted daemon clears that latch (its
// own), and RESUME finishes the job with every sample measured before the kill intact.
TEST(Lifecycle, KilledRestartedAfterTheWatchdogTrippedThenResumeFinishes) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  long id = 0;
  json before;
  {
    auto c = connect(d);
    id = submit(*c, quick_spec(14));
    until(*c, id, [](const json& j) { return waiting_for(j, "remove the iron block"); });
    EXPECT_EQ(call(*c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
    before = until(*c, id, [](const json& j) { return running_at_pose(j, 4); });
    ASSERT_TRUE(running_at_pose(before, 4)) << before.dump();
  }
  d.stop(SIGKILL);
  std::this_thread::sleep_for(std::chrono::milliseconds(3 * kHeartbeatMs));
  json s = sim_state(sim);
  EXPECT_EQ(s["heartbeat_lost"], true) << "the table's watchdog must trip: " << s.dump();
  d.start();
  auto c = connect(d);
  ASSERT_TRUE(d.wait_for_log("cleared its heartbeat_lost latch", std::chrono::seconds(20)))
      << d.log();
  EXPECT_EQ(sim_state(sim)["heartbeat_lost"], false);
  json j = job(*c, id);
  ASSERT_EQ(j["state"], "interrupted") << j.dump();
  const size_t kept = j["poses"].size();
  EXPECT_GE(kept, before["poses"].size());
  for (size_t k = 0; k < before["poses"].size(); ++k)
    EXPECT_EQ(j["poses"][k], before["poses"][k]) << "pose " << k << " changed";
  EXPECT_EQ(call(*c, {{"class", "RESUME"}, {"job", id}})["class"], "OK");
  // Resuming inside the session: asked once whether the rig is as it was.
  j = until(*c, id, [](const json& j) { return waiting_for(j, "resuming the without-iron"); });
  ASSERT_TRUE(waiting_for(j, "still alone")) << j.dump();
  EXPECT_EQ(call(*c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  j = until(*c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  ASSERT_EQ(j["state"], "done") << j.dump();
  for (size_t k = 0; k < before["poses"].size(); ++k)
    EXPECT_EQ(j["poses"][k], before["poses"][k]) << "pose " << k << " changed by the resume";
  EXPECT_EQ(j["poses"].size(), 14u);
  EXPECT_GT(j["poses"].size(), kept);
}

// ESTOP mid-job: the job is aborted, exactly one alarm reports the write, the e-stop shows in
// STATUS, new jobs are refused naming it; RESET clears it and the next job runs.
TEST(Lifecycle, EstopThenResetThenTheNextJobRuns) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  auto watcher = connect(d);
  EXPECT_EQ(call(*watcher, {{"class", "WATCH"}})["class"], "WATCH");
  json spec = quick_spec(14);
  spec["operator_steps"] = "auto";
  const long id = submit(*c, spec);
  ASSERT_TRUE(
      running_at_pose(until(*c, id, [](const json& j) { return running_at_pose(j, 3); }), 3));
  EXPECT_EQ(call(*c, {{"class", "ESTOP"}})["class"], "OK");
  const json alarm =
      next_event_where(*watcher, [](const json& e) { return e["event"] == "alarm"; });
  ASSERT_FALSE(alarm.is_null());
  EXPECT_EQ(alarm["ok"], true) << alarm.dump();
  EXPECT_EQ(sim_state(sim)["estop"], true);  // the alarm came after the write
  json j = until(*c, id, [](const json& j) { return j["state"] == "aborted"; });
  EXPECT_EQ(j["state"], "aborted") << j.dump();
  // Only one alarm for one ESTOP.
  EXPECT_TRUE(
      next_event_where(
          *watcher, [](const json& e) { return e["event"] == "alarm"; }, std::chrono::seconds(2))
          .is_null());
  json s = until_status(*c, [](const json& s) { return s["turntable"]["estop"] == true; });
  EXPECT_EQ(s["turntable"]["estop"], true) << s.dump();
  EXPECT_NE(s["turntable"]["faults"].dump().find("emergency_stop"), std::string::npos);
  const json refused = call(*c, {{"class", "SUBMIT"}, {"spec", spec}});
  EXPECT_EQ(refused["code"], "rig_fault") << refused.dump();
  EXPECT_NE(refused.value("message", "").find("emergency_stop"), std::string::npos);
  // A restart does not clear it: only RESET does, once the operator has checked the rig.
  d.stop(SIGTERM);
  d.start();
  c = connect(d);
  s = until_status(*c, [](const json& s) { return s["turntable"]["connected"] == true; });
  EXPECT_EQ(s["turntable"]["estop"], true) << s.dump();
  EXPECT_EQ(call(*c, {{"class", "SUBMIT"}, {"spec", spec}})["code"], "rig_fault");
  int rc = -1;
  const std::string out = run_command(ctl_cmd(d) + " reset 2>&1", &rc);
  EXPECT_EQ(rc, 0) << out;
  s = status(*c);
  EXPECT_TRUE(s["turntable"]["faults"].empty()) << s.dump();
  EXPECT_EQ(s["turntable"]["estop"], false);
  EXPECT_EQ(sim_state(sim)["estop"], false);
  watcher = connect(d);  // the restart closed the first one
  EXPECT_EQ(call(*watcher, {{"class", "WATCH"}})["class"], "WATCH");
  const long next = submit(*c, spec);
  const json first = next_event_where(
      *watcher, [&](const json& e) { return e["event"] == "state" && e.value("job", 0L) == next; });
  EXPECT_EQ(first.value("state", ""), "queued") << "queued must come before running";
  j = until(*c, next, [](const json& j) {
    return j["state"] == "done" || j["state"] == "failed" || j["state"] == "aborted";
  });
  EXPECT_EQ(j["state"], "done") << j.dump();
}

// A fault whose cause remains is not cleared by RESET, and RESET says so.
TEST(Lifecycle, ResetLeavesAFaultWhoseCauseRemains) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  EXPECT_EQ(sim.ctl("axis limit roll +"), "OK");
  json s = until_status(*c, [](const json& s) { return !s["turntable"]["faults"].empty(); });
  EXPECT_EQ(s["turntable"]["faults"], json::array({"roll.limit_switch"})) << s.dump();
  int rc = -1;
  std::string out = run_command(ctl_cmd(d) + " reset 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("roll.limit_switch"), std::string::npos) << out;
  EXPECT_EQ(sim.ctl("axis limit roll off"), "OK");  // the operator frees the axis
  out = run_command(ctl_cmd(d) + " reset 2>&1", &rc);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_TRUE(status(*c)["turntable"]["faults"].empty());
}

// SIGTERM mid-job: the job is left `interrupted` (the watcher is told), the daemon exits
// promptly with the table halted, and RESUME after a restart finishes it.
TEST(Lifecycle, SigtermLeavesTheJobInterruptedAndResumeFinishesIt) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  long id = 0;
  {
    auto c = connect(d);
    auto watcher = connect(d);
    json spec = quick_spec(14);
    spec["operator_steps"] = "auto";
    id = submit(*c, spec);
    EXPECT_EQ(call(*watcher, {{"class", "WATCH"}, {"job", id}})["class"], "WATCH");
    ASSERT_TRUE(
        running_at_pose(until(*c, id, [](const json& j) { return running_at_pose(j, 3); }), 3));
    int status = 0;
    const auto t0 = std::chrono::steady_clock::now();
    d.signal(SIGTERM);
    const json last = next_event_where(*watcher, [&](const json& e) {
      return e["event"] == "state" && e.value("state", "") != "running" && !e.contains("snapshot");
    });
    EXPECT_EQ(last.value("state", ""), "interrupted") << last.dump();
    EXPECT_TRUE(d.stop_within(SIGTERM, std::chrono::seconds(5), &status));
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  }
  expect_table_still(sim);
  d.start();
  auto c = connect(d);
  json j = job(*c, id);
  ASSERT_EQ(j["state"], "interrupted") << j.dump();
  EXPECT_EQ(call(*c, {{"class", "RESUME"}, {"job", id}})["class"], "OK");
  j = until(*c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  EXPECT_EQ(j["state"], "done") << j.dump();
  EXPECT_EQ(j["poses"].size(), 14u);
  // The same poses a page at a time.
  const json page = call(*c, {{"class", "POSES"}, {"job", id}, {"offset", 10}, {"limit", 10}});
  EXPECT_EQ(page["total"], 14);
  ASSERT_EQ(page["poses"].size(), 4u) << page.dump();
  for (size_t k = 0; k < 4; ++k) EXPECT_EQ(page["poses"][k], j["poses"][10 + k]);
}

// A second magrigd on the same configuration exits non-zero naming the lock and the holder,
// and touches nothing: the first keeps its socket and finishes its job. So does one that spells
// the store through a symlink, and one with a store of its own but the first one's socket
// (issue 24: each took over the rig or the socket).
TEST(Lifecycle, ASecondDaemonOnTheSameStoreExitsAndChangesNothing) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  json spec = quick_spec(12);
  spec["operator_steps"] = "auto";
  const long id = submit(*c, spec);
  ASSERT_TRUE(
      running_at_pose(until(*c, id, [](const json& j) { return running_at_pose(j, 2); }), 2));
  int rc = -1;
  const std::string out = run_command(
      std::string(MAGRIG_BIN_DIR) + "/magrigd --config " + dir.path + "/magrigd.json 2>&1", &rc);
  EXPECT_NE(rc, 0) << out;
  EXPECT_NE(out.find("magrigd.db.lock"), std::string::npos) << out;
  EXPECT_NE(out.find("pid " + std::to_string(d.pid())), std::string::npos) << out;
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << out;
  // Nor by another spelling of the store (a symlink to it), nor with a store of its own
  // but the first one's socket: refused before anything is touched, naming why.
  json first_config;
  {
    std::ifstream in(dir.path + "/magrigd.json");
    first_config = json::parse(in);
  }
  std::filesystem::create_symlink(dir.path + "/magrigd.db", dir.path + "/alias.db");
  const auto second = [&](const std::string& name, const std::string& store,
                          const std::string& socket) {
    json config = first_config;
    config["store"]["path"] = store;
    config["api"]["unix_socket"] = socket;
    const std::string file = dir.path + "/" + name + ".json";
    std::ofstream(file) << config.dump();
    int code = -1;
    // Bounded: a second magrigd that got in would serve on until stopped.
    const std::string text = run_command(
        "timeout 20 " + std::string(MAGRIG_BIN_DIR) + "/magrigd --config " + file + " 2>&1", &code);
    return std::pair{code, text};
  };
  const auto [symlinked_rc, symlinked] =
      second("symlinked", dir.path + "/alias.db", dir.path + "/second.sock");
  EXPECT_NE(symlinked_rc, 0) << symlinked;
  EXPECT_NE(symlinked.find("pid " + std::to_string(d.pid())), std::string::npos) << symlinked;
  const auto [shared_rc, shared] =
      second("shared-socket", dir.path + "/own.db", first_config["api"]["unix_socket"]);
  EXPECT_NE(shared_rc, 0) << shared;
  EXPECT_NE(shared.find("in use"), std::string::npos) << shared;
  EXPECT_NE(shared.find("api.unix_socket"), std::string::npos) << shared;
  // Still the first one's socket, its job untouched.
  auto again = connect(d);
  EXPECT_EQ(status(*again)["daemon"]["pid"], d.pid());
  const json j = until(*again, id, [](const json& j) {
    return j["state"] != "running" && j["state"] != "fitting" && j["state"] != "queued";
  });
  EXPECT_EQ(j["state"], "done") << j.dump();
}

// `magrigctl watch` attached while a prompt is pending shows it; `wait` on a queued job that is
// aborted returns 1 at once.
TEST(Lifecycle, WatchShowsAPendingPromptAndWaitReturnsForAnAbortedQueuedJob) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(config_with_heartbeat(sim, dir.path), dir.path);
  auto c = connect(d);
  const long first = submit(*c, quick_spec());
  until(*c, first, [](const json& j) { return waiting_for(j, "remove the iron block"); });
  int rc = -1;
  // watch runs until the job ends; `timeout` ends it after it has printed the present.
  std::string out =
      run_command("timeout 2 " + ctl_cmd(d) + " watch " + std::to_string(first) + " 2>&1", &rc);
  EXPECT_NE(out.find("waits for the operator: remove the iron block"), std::string::npos) << out;
  EXPECT_NE(out.find("magrigctl confirm " + std::to_string(first)), std::string::npos) << out;
  out = run_command("timeout 2 " + ctl_cmd(d) + " watch --json " + std::to_string(first), &rc);
  const json e = json::parse(out.substr(0, out.find('\n')));
  EXPECT_EQ(e["state"], "awaiting_operator") << out;
  EXPECT_NE(e.value("prompt", "").find("remove the iron block"), std::string::npos) << out;
  const long queued = submit(*c, quick_spec());
  // A waiter attached before the abort is told, and so is one that comes after.
  auto waiting = std::async(std::launch::async, [&] {
    int code = -1;
    run_command(ctl_cmd(d) + " wait " + std::to_string(queued) + " --timeout 20 2>&1", &code);
    return code;
  });
  const json w = call(*c, {{"class", "WATCH"}, {"job", queued}});
  EXPECT_EQ(w["class"], "WATCH");
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // let the waiter attach
  EXPECT_EQ(call(*c, {{"class", "ABORT"}, {"job", queued}})["class"], "OK");
  EXPECT_EQ(waiting.get(), 1);
  const auto t0 = std::chrono::steady_clock::now();
  out = run_command(ctl_cmd(d) + " wait " + std::to_string(queued) + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(3));
  EXPECT_NE(out.find("aborted"), std::string::npos) << out;
  // Global options after the subcommand, and the version.
  out = run_command(std::string(MAGRIG_BIN_DIR) + "/magrigctl status --json --socket " + d.socket(),
                    &rc);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_EQ(json::parse(out)["class"], "STATUS");
  out = run_command(std::string(MAGRIG_BIN_DIR) + "/magrigctl --version", &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find("magrigctl 0."), std::string::npos) << out;
  EXPECT_EQ(call(*c, {{"class", "ABORT"}, {"job", first}})["class"], "OK");
}

// The controller restarts mid-job (connections dropped, 0.5 s down) and comes back with other
// power-on settings (5 °/s, its own 1 s watchdog): magrigd re-applies its configuration before
// anything moves, and the job ends done at the configured rates.
TEST(Lifecycle, AControllerRestartedMidJobGetsItsSettingsBackAndTheJobIsDone) {
  TempDir dir;
  SimProcess sim({"--power-on-rate-deg-per-s", "5", "--power-on-heartbeat-timeout-ms", "1000"});
  json config = config_with_heartbeat(sim, dir.path);
  config["turntable"]["pose_attempts"] = 4;
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  json spec = quick_spec(12);
  spec["operator_steps"] = "auto";
  auto watcher = connect(d);
  EXPECT_EQ(call(*watcher, {{"class", "WATCH"}})["class"], "WATCH");
  const long id = submit(*c, spec);
  // During a move: the controller forgets the move, and the pose is issued again.
  ASSERT_FALSE(next_event_where(*watcher, [](const json& e) {
                 return e.value("reason", "") == "moving" && e.value("pose", 0) >= 3;
               }).is_null());
  EXPECT_EQ(sim.ctl("restart 500"), "OK restart");
  const json j = until(
      *c, id, [](const json& j) { return j["state"] != "running" && j["state"] != "fitting"; });
  EXPECT_EQ(j["state"], "done") << j.dump() << d.log();
  const json s = sim_state(sim);
  EXPECT_EQ(s["controller_restarts"], 1);
  EXPECT_EQ(s["heartbeat_timeout_ms"], kHeartbeatMs) << s.dump();
  EXPECT_NEAR(s["rate_deg_per_s"][0].get<double>(), 360, 1e-6) << s.dump();
  EXPECT_NEAR(s["rate_deg_per_s"][1].get<double>(), 240, 1e-6) << s.dump();
  EXPECT_EQ(s["heartbeat_lost"], false);
  EXPECT_NE(d.log().find("re-issuing the pose"), std::string::npos) << d.log();
}

// Wrong instrument settings are named at connect: the simulator speaks HMR2300, the
// configuration says ascii-line; STATUS says why, and the log says it once, not per retry.
TEST(Lifecycle, AWrongMagnetometerDriverIsNamedInStatusAndLoggedOnce) {
  TempDir dir;
  SimProcess sim;  // HMR2300
  json config = config_with_heartbeat(sim, dir.path, /*ascii=*/true);
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const json s =
      until_status(*c, [](const json& s) { return s["magnetometer"].contains("error"); });
  EXPECT_EQ(s["magnetometer"]["connected"], false) << s.dump();
  EXPECT_NE(s["magnetometer"].value("error", "").find("no valid ascii-line reading"),
            std::string::npos)
      << s.dump();
  EXPECT_NE(s["magnetometer"].value("error", "").find("is magnetometer.driver right?"),
            std::string::npos);
  // Retried every 2 s meanwhile; logged once.
  std::this_thread::sleep_for(std::chrono::seconds(6));
  const std::string log = d.log();
  size_t n = 0;
  for (size_t at = 0; (at = log.find("magnetometer not connected", at)) != std::string::npos; ++at)
    ++n;
  EXPECT_EQ(n, 1u) << log;
}

// A streaming instrument sends all the time, also while the table moves and settles; the
// simulator marks each such reading (+20 000 nT on x). No stored reading of any pose may carry
// the mark, for a free-running ASCII-line fluxgate and an HMR2300 in continuous mode.
class StreamingInstrument : public ::testing::TestWithParam<bool> {};

TEST_P(StreamingInstrument, ReadingsFromWhileMovingOrSettlingNeverReachAPose) {
  const bool ascii = GetParam();
  TempDir dir;
  const std::string truth_file = dir.path + "/truth.json";
  SimProcess sim({"--magnetometer-stream", "--stream-rate-hz", "100", "--mark-unsettled-nT",
                  "20000", "--mark-settle-s", "0.3", "--drift-nT-per-s", "0", "--truth", truth_file,
                  "--magnetometer-protocol", ascii ? "ascii-line" : "hmr2300"});
  json config = config_with_heartbeat(sim, dir.path, ascii);
  if (ascii) config["magnetometer"].erase("poll_command");  // it streams on its own
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  json spec = quick_spec(10);
  spec["operator_steps"] = "auto";
  spec["settle_s"] = 0.3;
  const long id = submit(*c, spec);
  const json j =
      until(*c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  const json st = sim_state(sim);
  EXPECT_GT(st["readings_marked"].get<long>(), 20) << "it must stream while moving";
  std::printf("streamed %ld readings, %ld of them marked (moving or settling)\n",
              st["readings_sent"].get<long>(), st["readings_marked"].get<long>());
  std::ifstream in(truth_file);
  const json t = json::parse(in);
  sim::SensorModel sensor;
  Vec3 field;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k)
      sensor.sensor_matrix(r, k) = t["without_iron"]["sensor_matrix"][r][k];
    sensor.offset_nT[r] = t["without_iron"]["offset_nT"][r];
    field[r] = t["field_vector_nT"][r];
  }
  auto store = daemon::Store::open(dir.path + "/magrigd.db");
  ASSERT_TRUE(store) << store.error();
  size_t checked = 0;
  for (const auto& p : (*store)->poses(id)) {
    const Vec3 expected = sim::true_reading(sensor, field, p.actual);
    for (const auto& s : (*store)->samples(id, p.session, p.phase, p.pose)) {
      ++checked;
      EXPECT_LT((s.field_nT - expected).cwiseAbs().maxCoeff(), 500)
          << "pose " << p.pose << ": a reading from while the table moved or settled";
    }
  }
  EXPECT_EQ(checked, 10u * 6u);  // every stored reading, rejected ones too
}

INSTANTIATE_TEST_SUITE_P(Protocols, StreamingInstrument, ::testing::Values(true, false),
                         [](const auto& info) { return info.param ? "ascii_line" : "hmr2300"; });

namespace {

// The seed's procedure: paper-18 and its validation attitudes in both sessions, the ellipsoid.
json seeds_procedure(double settle_s) {
  return {{"schedule", "paper-18"},
          {"validation", "paper-validation"},
          {"sessions", {"without_iron", "with_iron"}},
          {"method", "ellipsoid"},
          {"settle_s", settle_s}};
}

// The with-iron validation RMS of a done job's Table 5 and of an independent ML fit
// (tests/ml_oracle.hpp) of the same stored with-iron calibration means, started from the
// truth (sensor matrix, offset with the block), both against the true field.
Mat3 json_matrix(const json& m) {
  Mat3 a;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) a(r, k) = m[r][k].get<double>();
  return a;
}
Vec3 json_vec(const json& v) {
  return Vec3(v[0].get<double>(), v[1], v[2]);
}

struct ValidationRms {
  double magrig_nT = 0, oracle_nT = 0;
};
ValidationRms with_iron_validation_rms(const json& job, const Mat3& sensor_matrix,
                                       const Vec3& offset_nT, double field_nT,
                                       size_t calibration_poses, size_t validation_poses) {
  std::vector<Observation> calibration;
  std::vector<Vec3> validation;
  for (const auto& p : job["poses"]) {
    if (p["session"] != "with_iron") continue;
    if (p["phase"] == "validation") {
      validation.push_back(json_vec(p["field_nT"]));
    } else {
      Observation o;
      o.field_nT = json_vec(p["field_nT"]);
      o.num_samples = p["samples"];
      calibration.push_back(o);
    }
  }
  EXPECT_EQ(calibration.size(), calibration_poses);
  const json& rows = job["result"]["comparison"]["rows"];
  EXPECT_EQ(validation.size(), validation_poses);
  if (rows.size() != validation.size()) {
    ADD_FAILURE() << "Table 5 has " << rows.size() << " rows for " << validation.size()
                  << " validation poses";
    return {};
  }
  const EllipsoidOracle oracle =
      fit_ellipsoid_oracle(calibration, sensor_matrix, offset_nT, field_nT);
  double ours_ss = 0, oracle_ss = 0;
  for (size_t k = 0; k < validation.size(); ++k) {
    const double ours = rows[k]["with_iron_corrected_nT"].get<double>() - field_nT;
    const double theirs = oracle.corrected_total_nT(validation[k]) - field_nT;
    ours_ss += ours * ours;
    oracle_ss += theirs * theirs;
  }
  const double n = double(validation.size());
  ValidationRms r{std::sqrt(ours_ss / n), std::sqrt(oracle_ss / n)};
  std::printf("with-iron validation RMS: magrig %.3f nT, oracle %.3f nT (%.2f×)\n", r.magrig_nT,
              r.oracle_nT, r.magrig_nT / r.oracle_nT);
  return r;
}

// magrig-sim's fluxgate free-running at 20 Hz on a serial line that holds 15 s of output and
// releases it late (a USB adapter behind a throttled tty), each reading taken while the table
// moves or settles marked by +20 000 nT on x; magrigd reading it over the pty.
std::vector<std::string> late_line_sim_args() {
  return {"--magnetometer-protocol",
          "ascii-line",
          "--magnetometer-stream",
          "--stream-rate-hz",
          "20",
          "--line-buffer-s",
          "15",
          "--mark-unsettled-nT",
          "20000",
          "--mark-settle-s",
          "0.4",
          "--drift-nT-per-s",
          "0"};
}
json late_line_config(const SimProcess& sim, const std::string& dir) {
  json config = config_with_heartbeat(sim, dir, /*ascii=*/true);
  config["magnetometer"] = {
      {"driver", "ascii-line"}, {"transport", "serial"}, {"device", sim.magnetometer_pty()},
      {"baud", 9600},           {"samples_per_pose", 8}, {"discard_per_pose", 1}};
  config["turntable"]["axes"][0]["rate_deg_per_s"] = 30;  // that rig's: 330° in 11 s
  return config;
}

// Each stored reading arrived after its pose's settle ended and carries no mark; returns how
// many were checked.
size_t expect_every_reading_after_its_settle(const std::string& db, long id) {
  auto store = daemon::Store::open(db);
  if (!store) {
    ADD_FAILURE() << store.error();
    return 0;
  }
  size_t checked = 0;
  for (const auto& p : (*store)->poses(id))
    for (const auto& s : (*store)->samples(id, p.session, p.phase, p.pose)) {
      ++checked;
      EXPECT_GE(s.t, p.t_start) << p.session << " " << to_string(p.phase) << " pose " << p.pose
                                << ": arrived before its settle ended";
      EXPECT_LT(std::abs(s.field_nT.x() - p.mean_nT.x()), 1000)
          << p.session << " " << to_string(p.phase) << " pose " << p.pose
          << ": a reading from while the table moved or settled";
    }
  return checked;
}

}  // namespace

// The rig that found it, and the seed's procedure as it ran it: a fluxgate streaming on a line
// that holds 15 s of output, paper-18 and the validation attitudes in both sessions, the block
// mounted by a person between them, yaw at that rig's 30°/s (it stored readings from its
// 345° → 15° move of 11 s): short moves between neighbouring attitudes, long ones where the
// calibration attitudes give way to the validation ones and back (the longest is measured). Every
// stored reading must have arrived after its pose's settle ended and carry no mark of the move, and
// the with-iron validation must come within 2× an independent fit of the same readings (that rig:
// 47.5 nT RMS against about 1 nT, before readings were stamped on arrival).
TEST(StreamingInstrumentOnALateLine,
     EveryReadingAfterItsSettleAndTheSeedsProcedureWithinTwiceAnOracle) {
  TempDir dir;
  const std::string truth_file = dir.path + "/truth.json";
  auto args = late_line_sim_args();
  args.insert(args.end(), {"--truth", truth_file});
  SimProcess sim(args);
  std::ifstream in(truth_file);
  const json truth = json::parse(in);
  const double field_nT = truth["field_nT"];
  json config = late_line_config(sim, dir.path);
  config["site"] = {{"field_nT", field_nT}};
  config["magnetometer"]["samples_per_pose"] = 6;
  config["schedules_dir"] = std::string(MAGRIG_SOURCE_DIR) + "/config/schedules";
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = submit(*c, seeds_procedure(0.4));
  ASSERT_GT(id, 0);
  answer_operator_steps(*c, sim, id, std::chrono::milliseconds(0));
  const json j = until(
      *c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; },
      std::chrono::seconds(300));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  EXPECT_GT(sim_state(sim)["readings_marked"].get<long>(), 500) << "it must stream while moving";
  EXPECT_EQ(expect_every_reading_after_its_settle(dir.path + "/magrigd.db", id),
            2u * (18u + 9u) * 6u);
  {
    // The longest time between one pose's last reading and the next one's settle ending: a
    // move (and its settle) during which the line buffered what the fluxgate streamed.
    auto store = daemon::Store::open(dir.path + "/magrigd.db");
    ASSERT_TRUE(store) << store.error();
    auto poses = (*store)->poses(id);
    std::sort(poses.begin(), poses.end(),
              [](const auto& a, const auto& b) { return a.t_start < b.t_start; });
    double longest_s = 0;
    for (size_t k = 1; k < poses.size(); ++k)
      if (poses[k].session == poses[k - 1].session)
        longest_s = std::max(longest_s, poses[k].t_start - poses[k - 1].t_end);
    std::printf("longest move and settle within a session: %.1f s\n", longest_s);
    EXPECT_GT(longest_s, 8.0) << "the schedule must hold a long move";  // 11.7 s measured
  }
  const json& w = truth["with_iron"];
  const ValidationRms rms = with_iron_validation_rms(j, json_matrix(w["sensor_matrix"]),
                                                     json_vec(w["offset_nT"]), field_nT, 18, 9);
  EXPECT_LE(rms.magrig_nT, 2 * rms.oracle_nT) << j["result"].dump();
  EXPECT_GT(j["result"]["comparison"]["rms_error_before_nT"].get<double>(), 100)
      << "the block must be real";
}

// The same lifecycle on the ACUTROL-style table (magrig-sim's ACUTROL emulator), configured
// only through turntable.driver and its keys (docs/configuration.md): the operator's steps, a
// controller restart mid-job (the connection drops, it comes back with its interlocks open),
// SIGKILL and resume, SIGTERM, e-stop and reset, a stuck axis and a demand the controller
// refuses.
namespace {

json acutrol_config(const SimProcess& sim, const std::string& dir) {
  json config = sim_daemon_config(sim, dir);
  json axes = config["turntable"]["axes"];
  config["turntable"] = {{"driver", "acutrol"},     {"transport", "tcp"},
                         {"host", "127.0.0.1"},     {"port", sim.acutrol_port()},
                         {"reply_timeout_ms", 500}, {"backoff_initial_ms", 50},
                         {"backoff_max_ms", 400},   {"max_attempts", 6},
                         {"pose_attempts", 4},      {"axes", axes}};
  return config;
}

bool ended(const json& j) {
  return j["state"] == "done" || j["state"] == "failed" || j["state"] == "aborted" ||
         j["state"] == "interrupted";
}

}  // namespace

TEST(AcutrolLifecycle, OperatorStepsARestartMidJobAndSigkillThenResumeEndDone) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(acutrol_config(sim, dir.path), dir.path);
  auto c = connect(d);
  auto watcher = connect(d);
  EXPECT_EQ(call(*watcher, {{"class", "WATCH"}})["class"], "WATCH");
  EXPECT_EQ(status(*c)["turntable"]["driver"], "acutrol");
  json spec = quick_spec(12);
  spec["sessions"] = {"without_iron", "with_iron"};
  const long id = submit(*c, spec);
  answer_operator_steps(*c, sim, id, std::chrono::seconds(2));  // a person; no watchdog to trip
  // Mid-move in the with-iron session: the controller restarts, the pose is issued again.
  ASSERT_FALSE(next_event_where(*watcher, [](const json& e) {
                 return e.value("session", "") == "with_iron" &&
                        e.value("reason", "") == "moving" && e.value("pose", 0) >= 3;
               }).is_null());
  EXPECT_EQ(sim.ctl("restart 300"), "OK restart");
  json j = until(*c, id, ended, std::chrono::seconds(120));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  EXPECT_EQ(sim_state(sim)["controller_restarts"], 1);
  EXPECT_EQ(sim_state(sim)["acutrol_interlocks_closed"], json({true, true, true}));
  EXPECT_NE(d.log().find("re-issuing the pose"), std::string::npos) << d.log();

  // SIGKILL at pose 3 of another job: interrupted with every sample, resumed to done.
  spec = quick_spec(10);
  spec["operator_steps"] = "auto";
  const long second = submit(*c, spec);
  ASSERT_TRUE(
      running_at_pose(until(*c, second, [](const json& j) { return running_at_pose(j, 3); }), 3));
  d.stop(SIGKILL);
  d.start();
  c = connect(d);
  j = job(*c, second);
  ASSERT_EQ(j["state"], "interrupted") << j.dump();
  const size_t kept = j["poses"].size();
  EXPECT_GE(kept, 3u);
  EXPECT_EQ(call(*c, {{"class", "RESUME"}, {"job", second}})["class"], "OK");
  j = until(*c, second, ended, std::chrono::seconds(120));
  EXPECT_EQ(j["state"], "done") << j.dump() << d.log();
  EXPECT_EQ(j["poses"].size(), 10u);

  // SIGTERM at pose 3: interrupted, the table halted where it stands.
  const long third = submit(*c, spec);
  ASSERT_TRUE(
      running_at_pose(until(*c, third, [](const json& j) { return running_at_pose(j, 3); }), 3));
  int exit_status = 0;
  EXPECT_TRUE(d.stop_within(SIGTERM, std::chrono::seconds(5), &exit_status));
  EXPECT_TRUE(WIFEXITED(exit_status) && WEXITSTATUS(exit_status) == 0) << exit_status;
  expect_table_still(sim);
  d.start();
  c = connect(d);
  EXPECT_EQ(job(*c, third)["state"], "interrupted");
}

TEST(AcutrolLifecycle, EstopAndResetThenAStuckAxisIsNamed) {
  TempDir dir;
  SimProcess sim;
  json config = acutrol_config(sim, dir.path);
  config["turntable"]["settle_allowance_ms"] = 500;
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  json spec = quick_spec(12);
  spec["operator_steps"] = "auto";
  const long id = submit(*c, spec);
  ASSERT_TRUE(
      running_at_pose(until(*c, id, [](const json& j) { return running_at_pose(j, 3); }), 3));
  EXPECT_EQ(call(*c, {{"class", "ESTOP"}})["class"], "OK");
  json j = until(*c, id, ended);
  EXPECT_EQ(j["state"], "aborted") << j.dump();
  EXPECT_EQ(sim_state(sim)["acutrol_interlocks_closed"], json({false, false, false}));
  json s = until_status(*c, [](const json& s) { return s["turntable"]["estop"] == true; });
  EXPECT_NE(s["turntable"]["faults"].dump().find("emergency_stop"), std::string::npos);
  EXPECT_EQ(call(*c, {{"class", "SUBMIT"}, {"spec", spec}})["code"], "rig_fault");
  int rc = -1;
  const std::string out = run_command(ctl_cmd(d) + " reset 2>&1", &rc);
  EXPECT_EQ(rc, 0) << out;
  s = status(*c);
  EXPECT_TRUE(s["turntable"]["faults"].empty()) << s.dump();
  j = until(*c, submit(*c, spec), ended, std::chrono::seconds(120));
  EXPECT_EQ(j["state"], "done") << j.dump() << d.log();

  // A stuck axis: the job fails naming it, the table halted.
  EXPECT_EQ(sim.ctl("axis stuck roll"), "OK");
  const long stuck = submit(*c, spec);
  j = until(*c, stuck, ended, std::chrono::seconds(60));
  EXPECT_EQ(j["state"], "failed") << j.dump();
  EXPECT_NE(j.dump().find("stuck_axis"), std::string::npos) << j.dump();
  EXPECT_NE(j.dump().find("roll did not reach"), std::string::npos) << j.dump();
  EXPECT_EQ(sim.ctl("clear"), "OK");
  EXPECT_EQ(d.log().find("re-issuing the pose"), std::string::npos) << d.log();
}

TEST(AcutrolLifecycle, ADemandTheControllerRefusesFailsTheJobNamingItNotRetried) {
  TempDir dir;
  SimProcess sim;
  json config = acutrol_config(sim, dir.path);
  // Our reach wider than the controller's own ±60° on pitch: it refuses (−222) what we allow.
  config["turntable"]["axes"][1]["min_deg"] = -80;
  config["turntable"]["axes"][1]["max_deg"] = 80;
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  json spec = quick_spec(12);
  spec["operator_steps"] = "auto";
  json attitudes = json::array();
  for (int k = 0; k < 12; ++k)
    attitudes.push_back({{"yaw_deg", 30 * k},
                         {"pitch_deg", k == 2 ? 75 : 40 - 8 * (k % 10)},
                         {"roll_deg", k % 2 ? 30 : -30}});
  spec["schedule"] = attitudes;
  spec["order"] = "as_given";
  const long id = submit(*c, spec);
  ASSERT_GT(id, 0);
  const json j = until(*c, id, ended, std::chrono::seconds(60));
  EXPECT_EQ(j["state"], "failed") << j.dump();
  EXPECT_NE(j.dump().find("-222"), std::string::npos) << j.dump();
  EXPECT_NE(j.dump().find("pose 3"), std::string::npos) << j.dump();
  EXPECT_EQ(j["poses"].size(), 2u);  // the two before it kept
  EXPECT_EQ(d.log().find("re-issuing the pose"), std::string::npos) << d.log();
}

// A rig that is not ours: tests/peers/acutrol_rig.py, an ACUTROL-style table and a fluxgate
// streaming while it moves, written from docs/ alone (no code shared with magrig-sim), with a
// sensor and an iron block of its own. magrigd configured from docs/configuration.md's keys
// runs the seed's procedure on it — the 18 attitudes, the operator's steps, the validation
// attitudes in both sessions — and its with-iron validation must come within 2× that of an
// independent maximum-likelihood fit (tests/ml_oracle.hpp) of the same stored readings.
TEST(AcutrolInterop, AnIndependentTableAndFluxgateRunTheSeedsProcedureWithinTwiceAnOracle) {
  TempDir dir;
  PeerProcess peer(
      {"/usr/bin/python3", std::string(MAGRIG_SOURCE_DIR) + "/tests/peers/acutrol_rig.py"});
  const json& info = peer.info();
  const double field_nT = info["field_nT"];
  json axis = {{"min_deg", -80},
               {"max_deg", 80},
               {"rate_deg_per_s", 240},
               {"acceleration_deg_per_s2", 1200}};
  json yaw = {{"min_deg", -360},
              {"max_deg", 360},
              {"rate_deg_per_s", 360},
              {"acceleration_deg_per_s2", 1800}};
  const json config = {{"api", {{"unix_socket", dir.path + "/magrigd.sock"}}},
                       {"turntable",
                        {{"driver", "acutrol"},
                         {"transport", "tcp"},
                         {"host", "127.0.0.1"},
                         {"port", info["acutrol_port"]},
                         {"axes", {yaw, axis, axis}}}},
                       {"magnetometer",
                        {{"driver", "ascii-line"},
                         {"transport", "tcp"},
                         {"port", info["fluxgate_port"]},
                         {"sample_rate_hz", 100},
                         {"resolution_nT", 0.1},
                         {"samples_per_pose", 10},
                         {"discard_per_pose", 2}}},
                       {"site", {{"field_nT", field_nT}}},
                       {"store", {{"path", dir.path + "/magrigd.db"}}},
                       {"schedules_dir", std::string(MAGRIG_SOURCE_DIR) + "/config/schedules"}};
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = submit(*c, seeds_procedure(0.1));
  ASSERT_GT(id, 0);
  for (const char* step : {"remove the iron block", "mount the iron block"}) {
    json j = until(
        *c, id, [&](const json& j) { return waiting_for(j, step) || ended(j); },
        std::chrono::seconds(180));
    ASSERT_TRUE(waiting_for(j, step)) << j.dump() << d.log();
    if (std::string(step) == "mount the iron block") {
      EXPECT_EQ(peer.command("iron on"), R"({"ok": "iron on"})");
    }
    EXPECT_EQ(call(*c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  }
  const json j = until(*c, id, ended, std::chrono::seconds(180));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();

  // The oracle started from the peer's truth (with the block: A' = A·S, b' = A·h_iron + b).
  const json& truth = info["truth"];
  const Mat3 a_iron = json_matrix(truth["sensor_matrix"]) * json_matrix(truth["iron_matrix"]);
  const Vec3 b_iron = json_matrix(truth["sensor_matrix"]) * json_vec(truth["iron_nT"]) +
                      json_vec(truth["offset_nT"]);
  const ValidationRms rms = with_iron_validation_rms(j, a_iron, b_iron, field_nT, 18, 9);
  EXPECT_LE(rms.magrig_nT, 2 * rms.oracle_nT) << j["result"].dump();
  // The block is real: uncorrected, the with-iron totals are far off the field.
  const double before_nT = j["result"]["comparison"]["rms_error_before_nT"];
  std::printf("the block's effect uncorrected: %.1f nT RMS\n", before_nT);
  EXPECT_GT(before_nT, 100);
}
