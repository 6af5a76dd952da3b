// The job runner in-process, over fake devices (tests/runner_fakes.hpp), a temporary SQLite store
// and a clock the test controls: the job state machine, measuring a pose (move, settle, read),
// re-sampling, re-issued moves, operator steps of any length, abort, e-stop, stop and resume,
// reset of latched faults and adaptive sessions. Each runs in well under a second of real time;
// the process tests keep what only processes show (docs/reliability.md says which).
#include "daemon/runner.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <sstream>

#include "cli/reply_text.hpp"
#include "config/daemon_config.hpp"
#include "daemon/job_spec.hpp"
#include "daemon/session_time.hpp"
#include "daemon/store.hpp"
#include "runner_fakes.hpp"

using namespace magrig;
using namespace magrig::testing;
using nlohmann::json;

namespace {

json rig_config() {
  return {{"turntable",
           {{"port", 1},
            {"pose_attempts", 3},
            {"axes",
             {{{"min_deg", -360}, {"max_deg", 360}, {"rate_deg_per_s", 20}},
              {{"min_deg", -90}, {"max_deg", 90}, {"rate_deg_per_s", 10}},
              {{"min_deg", -90}, {"max_deg", 90}, {"rate_deg_per_s", 10}}}}}},
          {"magnetometer",
           {{"driver", "hmr2300"},
            {"transport", "tcp"},
            {"port", 1},
            {"read_timeout_ms", 2000},
            {"retry_backoff_ms", 500},
            {"retry_backoff_max_ms", 4000},
            {"pose_attempts", 3}}}};
}

json spec_of(int count, int validation = 0, const char* sessions = nullptr) {
  json s = {{"schedule", {{"count", count}, {"seed", 3}}},
            {"settle_s", 2.0},
            {"samples_per_pose", 10},
            {"discard_per_pose", 2}};
  if (validation) s["validation"] = {{"count", validation}, {"seed", 4}};
  if (sessions) s["sessions"] = {sessions};
  return s;
}

bool is_final(const std::string& s) {
  return s == "done" || s == "failed" || s == "aborted" || s == "interrupted";
}

// A rig of fakes with the runner over it.
struct Rig {
  ScratchDir dir;
  TestClock clock;
  FakeTable table{clock};
  FakeMagnetometer magnetometer{clock, table};
  // The second sensor on, when the configuration has several (`magnetometers`): each its own
  // sensor errors and iron.
  std::vector<std::unique_ptr<FakeMagnetometer>> more;
  EventLog events;
  config::DaemonConfig config;
  std::unique_ptr<daemon::Store> store;
  std::unique_ptr<daemon::Runner> runner;

  // Started and its devices connected (the magnetometer's probe reading taken), unless
  // before_start leaves one of them unreachable.
  explicit Rig(const std::function<void(Rig&)>& before_start = {},
               json overrides = json::object()) {
    json c = rig_config();
    c.merge_patch(overrides);
    auto parsed = config::parse_daemon_config(c);
    if (!parsed) throw std::runtime_error(parsed.error());
    config = *parsed;
    for (std::size_t k = 1; k < config.magnetometers.size(); ++k)
      more.push_back(std::make_unique<FakeMagnetometer>(clock, table, 50, 7 + 10 * k));
    auto s = daemon::Store::open(dir.path + "/magrigd.db");
    if (!s) throw std::runtime_error(s.error());
    store = std::move(*s);
    if (before_start) before_start(*this);
    start();
    if (!before_start) {
      EXPECT_TRUE(status_until([](const json& st) {
        return st["turntable"]["connected"] == true && st["magnetometer"]["connected"] == true;
      })) << "the fakes did not connect";
    }
  }
  ~Rig() { runner.reset(); }
  void start() {
    std::vector<drivers::Magnetometer*> devices{&magnetometer};
    for (auto& m : more) devices.push_back(m.get());
    runner = std::make_unique<daemon::Runner>(
        config, *store, table, devices, [this] { (void)table.emergency_stop(); }, events.sink(),
        clock);
    runner->start();
  }
  Result<long, daemon::RequestError> submit(const json& spec) {
    auto parsed = daemon::parse_job_spec(spec, {}, config);
    if (!parsed) return daemon::RequestError{"bad_request", parsed.error()};
    return runner->submit(*parsed);
  }
  long submitted(const json& spec) {
    auto id = submit(spec);
    EXPECT_TRUE(id) << (id ? "" : id.error().message);
    return id ? *id : 0;
  }
  // The operator's step: mounts or removes the block as the prompt says, then confirms.
  json operator_step(long id) {
    auto e =
        events.await([&](const json& j) { return j["event"] == "operator" && j["job"] == id; });
    EXPECT_TRUE(e) << "no operator prompt for job " << id;
    if (!e) return json();
    magnetometer.mount_iron((*e)["session"] == "with_iron");
    for (auto& m : more) m->mount_iron((*e)["session"] == "with_iron");
    EXPECT_FALSE(runner->confirm(id)) << "CONFIRM refused";
    return *e;
  }
  std::string final_state(long id) {
    auto e = events.await([&](const json& j) {
      return j["event"] == "state" && j["job"] == id && is_final(j.value("state", ""));
    });
    return e ? (*e)["state"].get<std::string>() +
                   (e->contains("reason") ? ": " + (*e)["reason"].get<std::string>() : "")
             : "(no final state)";
  }
  json result(long id) {
    auto rec = store->job(id);
    return rec && !rec->result.empty() ? json::parse(rec->result) : json();
  }
  // The runner's part of STATUS, as the daemon sends it.
  json status() const {
    protocol::StatusEntry s;
    s.rig = runner->status();
    return protocol::status_json(s);
  }
  // Until the runner's STATUS satisfies pred (real time, bounded).
  bool status_until(const std::function<bool(const json&)>& pred) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (std::chrono::steady_clock::now() < until) {
      if (pred(status())) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return false;
  }
};

// `magnetometers`: the rig's one magnetometer, once for each id.
json sensors_config(const std::vector<const char*>& ids) {
  json sensors = json::array();
  for (const char* id : ids) {
    json m = rig_config()["magnetometer"];
    m["id"] = id;
    sensors.push_back(m);
  }
  return sensors;
}

std::string head(const std::string& s) {
  return s.substr(0, s.find(':'));
}

}  // namespace

// The whole story on fakes: both sessions with their operator steps, every pose measured once,
// each reading taken after its move ended and the settle passed, the fits close to the sensor's
// true offset, and Table 5 at the noise floor.
TEST(Runner, AJobThroughBothSessionsIsMeasuredFittedAndCompared) {
  Rig rig;
  const long id = rig.submitted(spec_of(18, 6));
  const json first = rig.operator_step(id);
  EXPECT_EQ(first["session"], "without_iron");
  const json second = rig.operator_step(id);
  EXPECT_EQ(second["session"], "with_iron");
  ASSERT_EQ(rig.final_state(id), "done");

  const auto poses = rig.store->poses(id);
  ASSERT_EQ(poses.size(), 2u * (18 + 6));
  std::set<std::tuple<std::string, protocol::Phase, int>> keys;
  for (const auto& p : poses) keys.insert({p.session, p.phase, p.pose});
  EXPECT_EQ(keys.size(), poses.size()) << "a pose stored twice";

  // Each pose's readings came after its move ended plus settle_s: the moves and the readings
  // are in the same order, one burst of 10 (after 2 discarded) per successful move.
  const auto moves = rig.table.moves();
  const auto stamps = rig.magnetometer.stamps_s();
  ASSERT_EQ(moves.size(), poses.size());
  ASSERT_EQ(stamps.size(), 10 * poses.size() + 1);  // the connect probe's one reading first
  for (size_t k = 0; k < moves.size(); ++k)
    for (int i = 0; i < 10; ++i)
      ASSERT_GE(stamps[1 + 10 * k + i], moves[k].ended_s + 2.0) << "pose " << k << " reading " << i;
  for (const auto& p : poses)
    EXPECT_EQ(rig.store->samples(id, p.session, p.phase, p.pose).size(), 10u);

  const json r = rig.result(id);
  for (const char* session : {"without_iron", "with_iron"}) {
    const auto& fit = r["sessions"][session];
    ASSERT_TRUE(fit.is_object()) << session << ": " << r.dump();
    const Vec3 b = rig.magnetometer.sensor(std::string(session) == "with_iron").offset_nT;
    for (int a = 0; a < 3; ++a) {
      const double sd = fit["sd"]["offset_nT"][a].get<double>();
      EXPECT_NEAR(fit["offset_nT"][a].get<double>(), b[a], 5 * sd + 0.5)
          << session << " axis " << a;
    }
    // Per reading, from 18 poses' residuals: within about two of its own standard errors.
    EXPECT_NEAR(fit["noise_nT"].get<double>(), FakeMagnetometer::kNoise_nT, 0.35);
  }
  // Before correction the block's hundreds of nT; after it, the noise of a 10-reading mean.
  EXPECT_GT(r["comparison"]["rms_error_before_nT"].get<double>(), 50);
  EXPECT_LT(r["comparison"]["rms_error_after_nT"].get<double>(), 2.0);
}

// An operator may take an hour: the job waits, nothing moves, the runner stays alive, and the
// confirmation then goes on from exactly there.
TEST(Runner, AnOperatorWhoTakesAnHourHoldsTheJobWithNothingMoving) {
  Rig rig;
  const long id = rig.submitted(spec_of(10, 0, "with_iron"));
  ASSERT_TRUE(rig.events.await([&](const json& j) { return j["event"] == "operator"; }));
  const double asked_s = rig.clock.now_s();
  // The runner's own 100 ms polls move the clock; an hour of them.
  while (rig.clock.now_s() < asked_s + 3600) {
    rig.clock.advance(60);
    ASSERT_EQ(rig.status()["current"]["state"], "awaiting_operator");
    ASSERT_TRUE(rig.runner->liveness().alive(std::chrono::seconds(5)));
  }
  EXPECT_TRUE(rig.table.moves().empty()) << "the table moved before the operator confirmed";
  EXPECT_EQ(rig.store->job(id)->state, daemon::JobState::awaiting_operator);
  EXPECT_TRUE(rig.runner->confirm(id + 1)) << "CONFIRM of another job taken";
  rig.magnetometer.mount_iron(true);
  EXPECT_FALSE(rig.runner->confirm(id));
  EXPECT_EQ(rig.final_state(id), "done");
  EXPECT_EQ(rig.table.moves().size(), 10u);
  EXPECT_GE(rig.table.moves().front().started_s, asked_s + 3600);
}

// A burst spoilt by silence or by readings that drift is sampled again after a doubling pause;
// one that drifts every time is stored flagged and named by the fit; one that never comes fails
// the job naming the pose and the count.
TEST(Runner, ASpoiltBurstIsSampledAgainAfterADoublingPause) {
  Rig rig;
  using Next = FakeMagnetometer::Next;
  // Pose 1: silence, drift, then good.
  rig.magnetometer.script({Next{DeviceErrc::timeout}, Next{std::nullopt, 40.0}, Next{}});
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  EXPECT_EQ(rig.magnetometer.reads(), 1 + 10 + 2);
  const auto poses = rig.store->poses(id);
  ASSERT_EQ(poses.size(), 10u);
  for (const auto& p : poses) EXPECT_EQ(p.flags, "") << "pose " << p.pose;
  // Readings of the first pose: its good burst came after the timeout (2 s), the first pause
  // (0.5 s), the drifting burst and the second pause (1 s).
  const auto first = rig.store->samples(id, "without_iron", protocol::Phase::calibration, 0);
  ASSERT_EQ(first.size(), 10u);
  EXPECT_GE(first.front().t - rig.table.moves()[0].ended_s, 2.0 + 2.0 + 0.5 + 1.0);

  // Drifting every time: stored flagged, and the fit says which pose.
  rig.magnetometer.script(
      {Next{std::nullopt, 40.0}, Next{std::nullopt, 40.0}, Next{std::nullopt, 40.0}});
  const long id2 = rig.submitted(spec_of(12, 0, "without_iron"));
  rig.operator_step(id2);
  ASSERT_EQ(rig.final_state(id2), "done");
  EXPECT_EQ(rig.store->poses(id2).front().flags, "non_stationary");
  const std::string warnings = rig.result(id2)["sessions"]["without_iron"]["warnings"].dump();
  EXPECT_NE(warnings.find("non_stationary_poses"), std::string::npos) << warnings;
  EXPECT_NE(warnings.find("poses 1:"), std::string::npos) << warnings;

  // Silent every time: the job fails naming the pose and the attempts; nothing is stored for it.
  rig.magnetometer.script(
      {Next{DeviceErrc::timeout}, Next{DeviceErrc::timeout}, Next{DeviceErrc::timeout}});
  const long id3 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id3);
  const std::string end = rig.final_state(id3);
  EXPECT_EQ(head(end), "failed");
  EXPECT_NE(end.find("without_iron calibration pose 1: magnetometer: timeout"), std::string::npos)
      << end;
  EXPECT_NE(end.find("sampled 3 times"), std::string::npos) << end;
  EXPECT_TRUE(rig.store->poses(id3).empty());
}

// A dropped link is reconnected before the next sampling (close, open, configure).
TEST(Runner, ADroppedMagnetometerLinkIsReopenedBeforeTheNextSampling) {
  Rig rig;
  using Next = FakeMagnetometer::Next;
  rig.magnetometer.script({Next{DeviceErrc::connection_lost}});
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  EXPECT_EQ(rig.final_state(id), "done");  // the fake refuses reads on a closed link
  EXPECT_EQ(rig.store->poses(id).size(), 10u);
  EXPECT_EQ(rig.magnetometer.opens(), 2);  // connected, then reopened once
  EXPECT_EQ(rig.magnetometer.reads(), 1 + 10 + 1);
}

// A move lost to the link or to a restarted controller is issued again, up to pose_attempts;
// a fault of the table itself is not, and the job fails naming it with the table halted.
TEST(Runner, AMoveLostToTheLinkOrARestartIsIssuedAgainAFaultIsNot) {
  Rig rig;
  rig.table.fail_next_moves({DeviceErrc::connection_lost, DeviceErrc::controller_reset});
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  EXPECT_EQ(rig.table.moves().size(), 10u + 2);
  EXPECT_EQ(rig.store->poses(id).size(), 10u);

  // A controller that power-cycles before the third pose's move: it says so once, the move is
  // issued again, and every pose is measured once.
  const auto before = rig.table.moves().size();
  rig.table.power_cycle_before_move(before + 2);
  const long id2 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id2);
  ASSERT_EQ(rig.final_state(id2), "done");
  EXPECT_EQ(rig.table.moves().size() - before, 11u);
  EXPECT_FALSE(rig.table.moves()[before + 2].ok);
  EXPECT_EQ(rig.store->poses(id2).size(), 10u);

  // Lost three times: failed, saying how often it was issued.
  rig.table.fail_next_moves({DeviceErrc::timeout, DeviceErrc::timeout, DeviceErrc::timeout});
  const long id3 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id3);
  const std::string end3 = rig.final_state(id3);
  EXPECT_NE(end3.find("pose 1: timeout"), std::string::npos) << end3;
  EXPECT_NE(end3.find("issued 3 times"), std::string::npos) << end3;

  // A stuck axis: once, and the table halted.
  const int halts = rig.table.halts();
  const auto moves = rig.table.moves().size();
  rig.table.fail_next_moves({DeviceErrc::stuck_axis});
  const long id4 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id4);
  const std::string end4 = rig.final_state(id4);
  EXPECT_NE(end4.find("pose 1: stuck_axis"), std::string::npos) << end4;
  EXPECT_EQ(rig.table.moves().size(), moves + 1);
  EXPECT_GT(rig.table.halts(), halts);
}

// ABORT takes during a move (the table halted, the job `aborted`) and of a queued job (never
// moved); an e-stop ends the running job `aborted` and refuses SUBMITs until a RESET.
TEST(Runner, AbortAndEstopTakeDuringAMoveAndOfAQueuedJob) {
  Rig rig;
  rig.table.hold_moves(true);
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  const long queued = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  EXPECT_FALSE(rig.runner->abort(queued, "not needed"));
  EXPECT_FALSE(rig.runner->abort(id, "wrong sensor"));
  EXPECT_EQ(rig.final_state(id), "aborted: wrong sensor");
  EXPECT_EQ(rig.store->job(queued)->state, daemon::JobState::aborted);
  EXPECT_GE(rig.table.halts(), 1);
  EXPECT_EQ(rig.table.moves().size(), 1u);  // the cancelled one; the queued job never ran
  EXPECT_TRUE(rig.store->poses(id).empty());
  auto again = rig.runner->abort(id);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->code, "invalid_state");

  const long id2 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id2);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  rig.runner->estop();
  EXPECT_EQ(rig.final_state(id2), "aborted: emergency stop");
  rig.table.hold_moves(false);
  auto refused = rig.submit(spec_of(10, 0, "without_iron"));
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, "rig_fault");
  EXPECT_NE(refused.error().message.find("emergency_stop"), std::string::npos);
  EXPECT_FALSE(rig.runner->reset());
  auto reset = rig.events.await([](const json& j) { return j["event"] == "reset"; });
  ASSERT_TRUE(reset);
  EXPECT_EQ((*reset)["ok"], true) << reset->dump();
  const long id3 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id3);
  EXPECT_EQ(rig.final_state(id3), "done");
}

// A latched axis fault refuses SUBMITs; RESET leaves it while its cause remains (and says so),
// clears it once the cause is gone, and the next job runs.
TEST(Runner, ALatchedFaultRefusesJobsUntilAResetFindsItsCauseGone) {
  Rig rig;
  rig.table.fail_next_moves({DeviceErrc::axis_fault});  // latches pitch.axis_fault
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  EXPECT_NE(rig.final_state(id).find("axis_fault"), std::string::npos);
  rig.table.latch_fault(1, /*cause_remains=*/true);
  ASSERT_TRUE(rig.status_until([](const json& s) {
    return s["turntable"]["faults"].dump().find("pitch.axis_fault") != std::string::npos;
  }));
  auto refused = rig.submit(spec_of(10, 0, "without_iron"));
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, "rig_fault");
  EXPECT_NE(refused.error().message.find("pitch.axis_fault"), std::string::npos);

  EXPECT_FALSE(rig.runner->reset());
  auto kept = rig.events.await([](const json& j) { return j["event"] == "reset"; });
  ASSERT_TRUE(kept);
  EXPECT_EQ((*kept)["ok"], false);
  EXPECT_NE((*kept)["error"].get<std::string>().find("still latched"), std::string::npos);

  rig.table.remove_fault_cause();
  EXPECT_FALSE(rig.runner->reset());
  auto cleared = rig.events.await([](const json& j) { return j["event"] == "reset"; });
  ASSERT_TRUE(cleared);
  EXPECT_EQ((*cleared)["ok"], true) << cleared->dump();
  const long id2 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id2);
  EXPECT_EQ(rig.final_state(id2), "done");
}

// Stopped mid-job (magrigd's SIGTERM), the job is `interrupted` with its poses kept; a new runner
// on the same store resumes it: the operator checks the rig, and only the poses not yet measured
// are measured.
TEST(Runner, StoppedMidJobItIsInterruptedAndANewRunnerResumesWithTheNextPose) {
  Rig rig;
  const long id = rig.submitted(spec_of(10, 4));
  rig.table.hold_from_move(5);  // the sixth move creeps: SIGTERM comes during it
  rig.operator_step(id);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  rig.runner->stop();
  EXPECT_EQ(head(rig.final_state(id)), "interrupted");
  const auto kept = rig.store->poses(id).size();
  EXPECT_EQ(kept, 5u);
  rig.table.hold_moves(false);
  const auto moved_before = rig.table.moves().size();

  rig.start();  // the daemon restarted
  EXPECT_FALSE(rig.runner->resume(id));
  const json again = rig.operator_step(id);
  EXPECT_NE(again["prompt"].get<std::string>().find("resuming the without-iron session"),
            std::string::npos)
      << again.dump();
  rig.operator_step(id);  // with iron, from its start
  ASSERT_EQ(rig.final_state(id), "done");
  EXPECT_EQ(rig.table.moves().size() - moved_before, 2 * 14 - kept);
  const auto poses = rig.store->poses(id);
  std::set<std::tuple<std::string, protocol::Phase, int>> keys;
  for (const auto& p : poses) keys.insert({p.session, p.phase, p.pose});
  EXPECT_EQ(poses.size(), 28u);
  EXPECT_EQ(keys.size(), 28u);
  EXPECT_LT(rig.result(id)["comparison"]["rms_error_after_nT"].get<double>(), 2.5);
}

// A device that is not there fails the job naming it; once it is back, the next job runs.
TEST(Runner, ADeviceThatIsNotThereIsNamedAndTheNextJobRunsOnceItIs) {
  Rig rig([](Rig& r) { r.magnetometer.set_down(true); });
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  const std::string end = rig.final_state(id);
  EXPECT_EQ(head(end), "failed");
  EXPECT_NE(end.find("devices unavailable"), std::string::npos) << end;
  EXPECT_NE(end.find("no such device"), std::string::npos) << end;
  EXPECT_TRUE(rig.table.moves().empty());
  EXPECT_EQ(rig.status()["magnetometer"]["connected"], false);
  rig.magnetometer.set_down(false);
  ASSERT_TRUE(
      rig.status_until([](const json& s) { return s["magnetometer"]["connected"] == true; }));
  const long id2 = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id2);
  EXPECT_EQ(rig.final_state(id2), "done");
}

// An adaptive session (spec.stop_when) measures until its offset sd reaches the target, and the
// result says why it stopped, with the truth within the sd it stopped at (20 nT per reading,
// 10 readings a pose, target 2.5 nT: more poses than its start of 15); a target it cannot reach
// stops at max_poses.
TEST(Runner, AnAdaptiveSessionStopsAtItsTargetOrItsBudget) {
  Rig rig;
  rig.magnetometer.set_noise(20);
  json spec = spec_of(0, 0, "without_iron");
  spec.erase("schedule");
  spec["stop_when"] = {{"offset_sd_nT", 2.5}, {"max_poses", 60}};
  const long id = rig.submitted(spec);
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  const json result = rig.result(id);
  const json& outcome = result["adaptive"]["without_iron"];
  ASSERT_TRUE(outcome.is_object()) << result.dump();
  std::printf("adaptive session: %d poses, %s, offset sd %s nT, noise %.1f nT\n",
              outcome["poses"].get<int>(), outcome["reason"].get<std::string>().c_str(),
              outcome["offset_sd_nT"].dump().c_str(), outcome.value("noise_nT", 0.0));
  EXPECT_EQ(outcome["reason"], "target_met");
  const json& fit = result["sessions"]["without_iron"];
  for (int a = 0; a < 3; ++a) {
    EXPECT_LE(outcome["offset_sd_nT"][a].get<double>(), 2.5);
    EXPECT_NEAR(fit["offset_nT"][a].get<double>(), rig.magnetometer.sensor(false).offset_nT[a],
                4 * 2.5);
  }
  const int measured = static_cast<int>(rig.store->poses(id).size());
  EXPECT_EQ(outcome["poses"].get<int>(), measured);
  EXPECT_GT(measured, 15);
  EXPECT_LT(measured, 60);

  rig.magnetometer.set_noise(1);
  spec["stop_when"] = {{"offset_sd_nT", 0.001}, {"max_poses", 15}};
  const long id2 = rig.submitted(spec);
  rig.operator_step(id2);
  ASSERT_EQ(rig.final_state(id2), "done");
  EXPECT_EQ(rig.store->poses(id2).size(), 15u);
  EXPECT_EQ(rig.result(id2)["adaptive"]["without_iron"]["poses"], 15);
}

// Spikes within a burst are left out of the pose's mean, kept in the store flagged as rejected.
TEST(Runner, SpikesInABurstAreRejectedAndStoredAsSuch) {
  Rig rig;
  using Next = FakeMagnetometer::Next;
  rig.magnetometer.script({Next{std::nullopt, 0, 3}});  // 3 of the first pose's 10 readings
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  const auto pose = rig.store->poses(id).front();
  EXPECT_EQ(pose.num_rejected, 3);
  EXPECT_EQ(pose.num_samples, 7);
  const Vec3 truth = sim::true_reading(rig.magnetometer.sensor(false),
                                       sim::SiteField{}.vector_lab_nT(), pose.actual);
  EXPECT_LT((pose.mean_nT - truth).norm(), 3.0) << "a spike reached the mean";
  const auto samples = rig.store->samples(id, "without_iron", protocol::Phase::calibration, 0);
  EXPECT_EQ(std::count_if(samples.begin(), samples.end(), [](auto& s) { return s.rejected; }), 3);
  EXPECT_EQ(rig.magnetometer.reads(), 1 + 10);  // not re-sampled: the rest is one attitude
}

// The table's watchdog tripped alone (magrigd silent too long) is magrigd's own latch: cleared
// without a RESET. Tripped together with an axis fault, it is left with it for the operator.
TEST(Runner, OnlyALoneHeartbeatLatchIsClearedWithoutAReset) {
  Rig rig;
  rig.table.latch_heartbeat_lost();
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.fault_resets() == 1; }));
  ASSERT_TRUE(rig.status_until([](const json& s) { return s["turntable"]["faults"].empty(); }));
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.operator_step(id);
  EXPECT_EQ(rig.final_state(id), "done");

  rig.table.latch_fault(2);
  rig.table.latch_heartbeat_lost();
  ASSERT_TRUE(rig.status_until([](const json& s) {
    return s["turntable"]["faults"] == json{"heartbeat_lost", "roll.axis_fault"};
  })) << rig.status().dump();
  EXPECT_EQ(rig.table.fault_resets(), 1);  // not cleared behind the operator's back
  EXPECT_EQ(rig.submit(spec_of(10, 0, "without_iron")).error().code, "rig_fault");
}

// A fault part-way through a session keeps every pose measured before it, with its readings.
TEST(Runner, AFaultMidSessionKeepsWhatWasMeasured) {
  Rig rig;
  rig.table.fail_moves_from(6, {DeviceErrc::limit_switch});
  const long id = rig.submitted(spec_of(12, 0, "without_iron"));
  rig.operator_step(id);
  const std::string end = rig.final_state(id);
  EXPECT_EQ(head(end), "failed");
  EXPECT_NE(end.find("pose 7: limit_switch"), std::string::npos) << end;
  const auto poses = rig.store->poses(id);
  ASSERT_EQ(poses.size(), 6u);
  EXPECT_EQ(rig.store->count_samples(id), static_cast<long>(10 * poses.size()));
  EXPECT_EQ(rig.store->job(id)->state, daemon::JobState::failed);
}

// One session's fit failing (a frozen instrument with the block on) keeps the other's result.
TEST(Runner, OneFailedFitKeepsTheOtherSessionsResult) {
  Rig rig;
  const long id = rig.submitted(spec_of(12, 3));
  rig.operator_step(id);
  auto e =
      rig.events.await([&](const json& j) { return j["event"] == "operator" && j["job"] == id; });
  ASSERT_TRUE(e);
  rig.magnetometer.freeze(true);
  EXPECT_FALSE(rig.runner->confirm(id));
  const std::string end = rig.final_state(id);
  EXPECT_NE(end.find("fit of with_iron"), std::string::npos) << end;
  const json r = rig.result(id);
  EXPECT_TRUE(r["sessions"]["without_iron"].is_object()) << r.dump();
  EXPECT_TRUE(r["fit_errors"]["with_iron"].is_object()) << r.dump();
  EXPECT_FALSE(r.contains("comparison"));
  EXPECT_EQ(rig.store->poses(id).size(), 2u * 15);
  std::ostringstream text;  // what `magrigctl result` prints of it
  cli::print_result(r, text);
  EXPECT_NE(text.str().find("without_iron: field"), std::string::npos) << text.str();
  EXPECT_NE(text.str().find("with_iron: fit failed"), std::string::npos) << text.str();
}

// An adaptive session stopped part-way resumes from its last pose: nothing measured again, and
// it still stops by its rule.
TEST(Runner, AnAdaptiveSessionStoppedAndResumedGoesOnFromItsLastPose) {
  Rig rig;
  json spec = spec_of(0, 0, "without_iron");
  spec.erase("schedule");
  spec["stop_when"] = {{"offset_sd_nT", 0.001}, {"max_poses", 20}};
  const long id = rig.submitted(spec);
  rig.table.hold_from_move(14);
  rig.operator_step(id);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  rig.runner->stop();
  EXPECT_EQ(head(rig.final_state(id)), "interrupted");
  const auto kept = rig.store->poses(id).size();
  EXPECT_EQ(kept, 14u);
  rig.table.hold_moves(false);
  const auto moved_before = rig.table.moves().size();
  rig.start();
  EXPECT_FALSE(rig.runner->resume(id));
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  const auto poses = rig.store->poses(id);
  EXPECT_EQ(poses.size(), 20u);
  std::set<int> numbers;
  for (const auto& p : poses) numbers.insert(p.pose);
  EXPECT_EQ(numbers.size(), 20u);
  EXPECT_EQ(rig.table.moves().size() - moved_before, 20u - kept);
}

// WATCH's first event is the job's present: a pending prompt with it, and after the end the end.
TEST(Runner, TheSnapshotOfAJobIsItsPresent) {
  Rig rig;
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  ASSERT_TRUE(rig.events.await([&](const json& j) { return j["event"] == "operator"; }));
  json now = rig.runner->snapshot_event(id);
  EXPECT_EQ(now["state"], "awaiting_operator");
  EXPECT_EQ(now["snapshot"], true);
  EXPECT_NE(now["prompt"].get<std::string>().find("remove the iron block"), std::string::npos);
  EXPECT_FALSE(rig.runner->confirm(id));
  EXPECT_EQ(rig.final_state(id), "done");
  now = rig.runner->snapshot_event(id);
  EXPECT_EQ(now["state"], "done");
  EXPECT_TRUE(rig.runner->snapshot_event(id + 7).is_null());
}

// The time model takes the rate the instrument delivers once the runner has read it (a polled
// instrument can beat its configured rate several times over): before any burst the
// configuration's 20 readings/s (HMR2300 rate_sps), after a job the fake's 50, exactly, since
// the test clock charges each reading 1/50 s. The model against real motion is
// Planning.MeasuredSessionTimeIsTheModelsWithinFivePercent's, on the simulator.
TEST(Runner, TheTimeModelLearnsTheRateTheInstrumentDelivers) {
  Rig rig;
  const json spec = spec_of(10, 0, "without_iron");
  auto parsed = daemon::parse_job_spec(spec, {}, rig.config);
  ASSERT_TRUE(parsed) << parsed.error();
  // What a runner that has read nothing forecasts: the configured rate.
  const auto before = daemon::predict_job_time(*parsed, rig.config, Attitude{}, 0);
  EXPECT_NEAR(before["without_iron"]["readings"].get<double>(), 10 * 12 / 20.0, 1e-9);
  const long id = rig.submitted(spec);
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  EXPECT_NEAR(rig.runner->delivered_rate_hz(), 50, 0.5);
  const auto after =
      daemon::predict_job_time(*parsed, rig.config, Attitude{}, rig.runner->delivered_rate_hz());
  EXPECT_NEAR(after["without_iron"]["readings"].get<double>(), 10 * 12 / 50.0, 0.05);
  const json t = rig.result(id)["session_time_s"]["without_iron"];
  EXPECT_NEAR(t["predicted"]["readings"].get<double>(), 10 * 12 / 50.0, 0.05) << t.dump();
}

// Several sensors on one fixture (issue 26): each read at every pose and stored as its own, with
// its own readings a pose (spec.sensors), and one unplugged mid-job: marked failed from that
// pose, the others go on to the end, and the job is done naming it, with an event when it fails.
TEST(RunnerSensors, EachSensorIsStoredAsItsOwnAndOneUnpluggedMidJobIsNamedWhileTheOthersFinish) {
  json sensors = sensors_config({"left", "right", "tail"});
  sensors[1]["samples_per_pose"] = 6;
  Rig rig({}, {{"magnetometer", nullptr}, {"magnetometers", sensors}});
  ASSERT_EQ(rig.more.size(), 2u);
  EXPECT_TRUE(rig.status_until([](const json& st) {
    return st["magnetometers"].size() == 3 && st["magnetometers"][2]["connected"] == true;
  })) << rig.status().dump();
  json spec = spec_of(12, 4);
  spec.erase("samples_per_pose");                           // each sensor's own: 20, 6, 20 …
  spec["sensors"] = {{"tail", {{"samples_per_pose", 8}}}};  // … but the spec's for tail
  // The tail sensor's cable is pulled after its fifth pose (its probe reading and five bursts).
  rig.more[1]->unplug_after(1 + 5);
  const long id = rig.submitted(spec);
  rig.operator_step(id);
  rig.operator_step(id);
  const std::string end = rig.final_state(id);
  EXPECT_EQ(head(end), "done") << end;
  EXPECT_NE(end.find("sensor tail failed at without_iron calibration pose 6"), std::string::npos)
      << end;
  const auto events = rig.events.all();
  const auto failed = std::find_if(events.begin(), events.end(), [&](const json& e) {
    return e["event"] == "sensor_failed" && e["job"] == id && e["sensor"] == "tail";
  });
  ASSERT_NE(failed, events.end());
  EXPECT_EQ((*failed)["pose"], 6);
  EXPECT_EQ((*failed)["session"], "without_iron");

  // Each sensor's stored poses are its own: its readings count, and means at its own truth
  // (the fakes' sensors differ by hundreds of nT: a pose of the wrong sensor shows).
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  const std::map<std::string, std::pair<FakeMagnetometer*, int>> fakes{
      {"left", {&rig.magnetometer, 20}},
      {"right", {rig.more[0].get(), 6}},
      {"tail", {rig.more[1].get(), 8}}};
  std::map<std::string, int> count;
  for (const auto& p : rig.store->poses(id)) {
    ++count[p.sensor];
    const auto& [fake, readings] = fakes.at(p.sensor);
    EXPECT_EQ(p.num_samples + p.num_rejected, readings) << p.sensor;
    const Vec3 truth = sim::true_reading(fake->sensor(p.session == "with_iron"), m, p.actual);
    EXPECT_LT((p.mean_nT - truth).norm(), 5) << p.sensor << " " << p.session << " pose " << p.pose;
    EXPECT_EQ(rig.store->samples(id, p.session, p.phase, p.pose, p.sensor).size(),
              static_cast<size_t>(readings))
        << p.sensor;
  }
  EXPECT_EQ(count["left"], 2 * (12 + 4));
  EXPECT_EQ(count["right"], 2 * (12 + 4));
  EXPECT_EQ(count["tail"], 5);
  // Each sensor's fits are of its own poses: at its own offsets, within the fits' sd; the top
  // level is the first sensor's; tail, with 5 poses, has no fit and says where it failed.
  const json r = rig.result(id);
  for (const auto& [sensor, fake] : fakes) {
    const json& mine = r["sensors"][sensor];
    ASSERT_TRUE(mine.is_object()) << sensor << ": " << r.dump().substr(0, 400);
    if (sensor == "tail") {
      EXPECT_FALSE(mine.contains("sessions")) << mine.dump().substr(0, 400);
      EXPECT_TRUE(mine["fit_errors"].contains("without_iron"));
      EXPECT_NE(mine.value("failed", "").find("without_iron calibration pose 6"),
                std::string::npos);
      continue;
    }
    EXPECT_FALSE(mine.contains("failed"));
    ASSERT_TRUE(mine.contains("comparison")) << sensor;
    for (const char* session : {"without_iron", "with_iron"}) {
      const json& fit = mine["sessions"][session];
      ASSERT_TRUE(fit.is_object()) << sensor << " " << session;
      const Vec3 b = fake.first->sensor(std::string(session) == "with_iron").offset_nT;
      for (int a = 0; a < 3; ++a) {
        const double sd = fit["sd"]["offset_nT"][a].get<double>();
        EXPECT_NEAR(fit["offset_nT"][a].get<double>(), b[a], 5 * sd + 0.5)
            << sensor << " " << session << " axis " << a;
      }
    }
  }
  EXPECT_EQ(r["sessions"], r["sensors"]["left"]["sessions"]);
  EXPECT_NE(end.find("sensor tail: fit of without_iron"), std::string::npos) << end;
  const json st = rig.status();
  EXPECT_EQ(st["magnetometers"][2]["id"], "tail");
  EXPECT_EQ(st["magnetometers"][2]["connected"], false) << st.dump();
  EXPECT_EQ(st["magnetometers"][0]["connected"], true) << st.dump();
}

// A sensor a job needs that is not there at its start fails the job before anything moves,
// naming it; with every sensor down mid-job the job fails (never done with no readings).
TEST(RunnerSensors, ASensorDownAtTheStartFailsTheJobNamingItAndAllDownMidJobFailsIt) {
  const json sensors = sensors_config({"m0", "m1"});
  {
    Rig rig([](Rig& r) { r.more[0]->set_down(true); },
            {{"magnetometer", nullptr}, {"magnetometers", sensors}});
    const long id = rig.submitted(spec_of(9));
    const std::string end = rig.final_state(id);
    EXPECT_EQ(head(end), "failed") << end;
    EXPECT_NE(end.find("magnetometer m1: "), std::string::npos) << end;
    EXPECT_TRUE(rig.table.moves().empty()) << "the table moved for a job that could not run";
  }
  Rig rig({}, {{"magnetometer", nullptr}, {"magnetometers", sensors}});
  EXPECT_TRUE(rig.status_until([](const json& st) {
    return st["magnetometers"].size() == 2 && st["magnetometers"][1]["connected"] == true;
  }));
  rig.magnetometer.unplug_after(rig.magnetometer.reads() + 2);  // after two poses
  rig.more[0]->unplug_after(rig.more[0]->reads() + 2);
  const long id = rig.submitted(spec_of(9, 0, "without_iron"));
  rig.operator_step(id);
  const std::string end = rig.final_state(id);
  EXPECT_EQ(head(end), "failed") << end;
  EXPECT_NE(end.find("every sensor failed"), std::string::npos) << end;
}

// Resumed, a job of several sensors measures at each pose only the sensors that lack it: one
// sensor failed at pose 3, the job was stopped during its sixth move; with the sensor back, the
// table returns to poses 3–5 for it alone, then measures 6–10 for both; each pose stored once.
TEST(RunnerSensors, AResumedJobMeasuresEachPoseForTheSensorsThatLackItAlone) {
  const json sensors = sensors_config({"m0", "m1"});
  Rig rig({}, {{"magnetometer", nullptr}, {"magnetometers", sensors}});
  ASSERT_TRUE(rig.status_until([](const json& st) {
    return st["magnetometers"].size() == 2 && st["magnetometers"][1]["connected"] == true;
  }));
  rig.more[0]->unplug_after(rig.more[0]->reads() + 2);  // m1: two poses, then its cable
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.table.hold_from_move(5);  // the sixth move creeps: SIGTERM comes during it
  rig.operator_step(id);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  rig.runner->stop();
  EXPECT_EQ(head(rig.final_state(id)), "interrupted");
  std::map<std::string, int> kept;
  for (const auto& p : rig.store->poses(id)) ++kept[p.sensor];
  EXPECT_EQ(kept["m0"], 5);
  EXPECT_EQ(kept["m1"], 2);
  rig.table.hold_moves(false);
  rig.more[0]->unplug_after(1 << 30);
  rig.more[0]->set_down(false);  // plugged in again
  const auto moved_before = rig.table.moves().size();

  rig.start();
  ASSERT_TRUE(rig.status_until([](const json& st) {
    return st["magnetometers"].size() == 2 && st["magnetometers"][1]["connected"] == true;
  })) << rig.status().dump();
  EXPECT_FALSE(rig.runner->resume(id));
  rig.operator_step(id);
  const std::string end = rig.final_state(id);
  ASSERT_EQ(end, "done");
  EXPECT_EQ(rig.table.moves().size() - moved_before, 3u + 5u);
  std::set<std::tuple<std::string, int>> keys;
  const auto poses = rig.store->poses(id);
  for (const auto& p : poses) keys.insert({p.sensor, p.pose});
  EXPECT_EQ(poses.size(), 20u);
  EXPECT_EQ(keys.size(), 20u);
  EXPECT_TRUE(rig.result(id)["sensors"]["m1"]["sessions"].contains("without_iron"))
      << rig.result(id).dump().substr(0, 300);
}

// A unit swapped while its job was interrupted: the serial the instrument said when the job
// began is kept in the stored spec, so the resumed job fails before it moves, naming both
// serials; with the unit put back it resumes, measures only what is missing, and its result
// names the unit.
TEST(RunnerSensors, AUnitSwappedWhileTheJobWasInterruptedIsRefusedOnResume) {
  Rig rig;
  rig.magnetometer.set_serial("HX-1");
  const long id = rig.submitted(spec_of(10, 0, "without_iron"));
  rig.table.hold_from_move(5);
  rig.operator_step(id);
  ASSERT_TRUE(rig.status_until([&](const json&) { return rig.table.moves_in_progress() > 0; }));
  rig.runner->stop();
  ASSERT_EQ(head(rig.final_state(id)), "interrupted");
  EXPECT_EQ(json::parse(rig.store->job(id)->spec)["sensors"]["m0"]["serial"], "HX-1");
  rig.table.hold_moves(false);

  rig.magnetometer.set_serial("HX-2");  // another unit on the probe
  rig.start();
  const auto moves_before = rig.table.moves().size();
  EXPECT_FALSE(rig.runner->resume(id));
  const std::string refused = rig.final_state(id);
  EXPECT_EQ(head(refused), "failed");
  EXPECT_NE(refused.find("the instrument answers serial HX-2, the spec names HX-1"),
            std::string::npos)
      << refused;
  EXPECT_EQ(rig.table.moves().size(), moves_before) << "nothing moves for another unit";
  EXPECT_EQ(rig.store->poses(id).size(), 5u);

  rig.magnetometer.set_serial("HX-1");  // the right one back
  EXPECT_FALSE(rig.runner->resume(id));
  rig.operator_step(id);
  ASSERT_EQ(rig.final_state(id), "done");
  EXPECT_EQ(rig.store->poses(id).size(), 10u);
  EXPECT_EQ(rig.result(id)["serial"], "HX-1");
  EXPECT_EQ(rig.result(id)["serial_source"], "instrument");
  EXPECT_EQ(rig.result(id)["serials"]["m0"], "HX-1");
}
