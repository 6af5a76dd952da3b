// magrigd end to end: the real daemon, the simulator, the socket API and magrigctl. Jobs run the
// seed's procedure on the simulated rig; results are checked against the simulator's truth; bad
// requests get coded errors; a SIGKILL in the middle of a job loses nothing and resume finishes it.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <cstdio>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <thread>

#include "api_test_helpers.hpp"
#include "calib/cramer_rao.hpp"
#include "cli/api_client.hpp"
#include "daemon_process.hpp"
#include "sim_process.hpp"

using namespace magrig;
using magrig::cli::ApiClient;
using magrig::testing::DaemonProcess;
using magrig::testing::SimProcess;
using magrig::testing::TempDir;
using nlohmann::json;
using namespace magrig::testing;

namespace {

json read_truth(const std::string& path) {
  std::ifstream in(path);
  return json::parse(in);
}

// The Cramér–Rao sd of the offset for a job's calibration attitudes, the simulator's true sensor
// (without iron) and its noise (1 nT per reading, printed to 1 nT, 8 readings per pose).
Vec3 offset_bound(const json& spec, const json& truth) {
  std::vector<Attitude> attitudes;
  for (const auto& a : spec["schedule"])
    attitudes.push_back({a[0], a[1], a[2]});  // [yaw, pitch, roll]
  PoseSetTruth t;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c)
      t.sensor_matrix(r, c) = truth["without_iron"]["sensor_matrix"][r][c];
    t.offset_nT[r] = truth["without_iron"]["offset_nT"][r];
    t.field_lab_nT[r] = truth["field_vector_nT"][r];
  }
  t.noise_nT = std::sqrt(1.0 + 1.0 / 12);
  t.readings_per_pose = 8;
  auto p = predict_uncertainty(attitudes, t, Method::ellipsoid);
  EXPECT_TRUE(p);
  return p ? p->offset_nT : Vec3::Constant(1e9);
}

}  // namespace

TEST(Daemon, HelloVersionAndCodedErrors) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  EXPECT_EQ(c->hello()["class"], "HELLO");
  EXPECT_EQ(c->hello()["proto_major"], 2);  // protocol/api.hpp: kProtoMajor
  EXPECT_TRUE(c->hello().contains("release"));
  auto v = call(*c, {{"class", "VERSION"}});
  EXPECT_EQ(v["class"], "VERSION");
  EXPECT_EQ(v["id"], 1);
  auto u = call(*c, {{"class", "FROBNICATE"}, {"extra", 1}});
  EXPECT_EQ(u["class"], "ERROR");
  EXPECT_EQ(u["code"], "unknown_command");
  EXPECT_EQ(u["id"], 2);  // the client's id is echoed
  auto nf = call(*c, {{"class", "JOB"}, {"job", 999}});
  EXPECT_EQ(nf["code"], "not_found");
  auto cf = call(*c, {{"class", "CONFIRM"}, {"job", 999}});
  EXPECT_EQ(cf["code"], "invalid_state");
  auto st = call(*c, {{"class", "STATUS"}});
  EXPECT_EQ(st["class"], "STATUS");
  EXPECT_TRUE(st.contains("turntable"));
  EXPECT_EQ(st["current"]["state"], "idle");
}

TEST(Daemon, MalformedAndOversizedRequests) {
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(magrig::testing::sim_daemon_config(sim, dir.path), dir.path);
  // Raw lines over a plain socket, as socat would send them.
  const std::string sock = d.socket();
  const std::string out = run_command(
      "printf 'this is not json\\n{\"no_class\":1,\"id\":7}\\n[1,2]\\n' | socat -t 2 - "
      "UNIX-CONNECT:" +
      sock);
  EXPECT_NE(out.find("\"class\":\"HELLO\""), std::string::npos) << out;
  EXPECT_NE(out.find("\"code\":\"bad_json\""), std::string::npos) << out;
  EXPECT_NE(out.find("\"code\":\"bad_request\",\"id\":7"), std::string::npos) << out;
  const std::string big(70000, 'x');
  std::ofstream(dir.path + "/big") << "{\"class\":\"VERSION\",\"pad\":\"" << big << "\"}\n";
  const std::string o2 =
      run_command("socat -t 2 - UNIX-CONNECT:" + sock + " < " + dir.path + "/big");
  EXPECT_NE(o2.find("\"code\":\"too_long\""), std::string::npos) << o2.substr(0, 300);
  // The daemon keeps answering others.
  auto c = connect(d);
  EXPECT_EQ(call(*c, {{"class", "VERSION"}})["class"], "VERSION");
}

TEST(Daemon, InvalidSpecsAreRejectedAndNothingMoves) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  struct Case {
    json spec;
    std::string expect;
  };
  for (const Case& k :
       {Case{{{"schedule", json::array({{{"pitch_deg", 80}}})}}, "pitch"},
        Case{{{"schedule", {{"count", 10}}}, {"method", "magic"}}, "spec.method: must be one of"},
        Case{{{"schedule", "no-such-schedule"}}, "no schedule named \"no-such-schedule\""},
        Case{{{"schedule", {{"count", 5}}}}, "5 poses; the ellipsoid method needs at least 9"},
        Case{{{"settle_s", 1}}, "spec.schedule: required"},
        Case{{{"schedule", "paper-18"}, {"sessions", {"with_iron", "with_iron"}}}, "twice"},
        Case{{{"schedule", "paper-18"}, {"samples_per_pose", 0}},
             "spec.samples_per_pose: must be ≥ 1"}}) {
    auto r = call(*c, {{"class", "SUBMIT"}, {"spec", k.spec}});
    EXPECT_EQ(r["class"], "ERROR") << k.spec.dump();
    EXPECT_EQ(r["code"], "invalid_spec") << r.dump();
    EXPECT_NE(r.value("message", "").find(k.expect), std::string::npos) << r.dump();
  }
  auto beyond =
      call(*c, {{"class", "SUBMIT"}, {"spec", {{"schedule", json::array({{{"pitch_deg", 80}}})}}}});
  EXPECT_NE(beyond.value("message", "").find("spec.schedule"), std::string::npos);
  EXPECT_EQ(call(*c, {{"class", "JOBS"}})["jobs"].size(), 0u);
  const auto state = json::parse(sim.ctl("state").substr(3));
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(double(state["attitude_deg"][k]), 0, 1e-9);
}

TEST(Daemon, CalibrationJobEndToEndMatchesTruth) {
  TempDir dir;
  SimProcess sim({"--seed", "21", "--truth", dir.path + "/truth.json", "--drift-nT-per-s", "0",
                  "--magnetometer-protocol", "ascii-line"});
  const json truth = read_truth(dir.path + "/truth.json");
  DaemonProcess d(magrig::testing::sim_daemon_config(sim, dir.path, true), dir.path);
  auto c = connect(d);
  auto sub = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec()}});
  ASSERT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub["job"];
  // The operator: sensor alone first, then the block on the probe.
  auto j = until(*c, id, [](const json& j) { return waiting_for(j, "remove the iron block"); });
  ASSERT_TRUE(waiting_for(j, "remove the iron block")) << j.dump();
  EXPECT_EQ(call(*c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  j = until(*c, id, [](const json& j) {
    return waiting_for(j, "mount the iron block") || j["state"] == "failed";
  });
  ASSERT_TRUE(waiting_for(j, "mount the iron block")) << j.dump();
  EXPECT_EQ(sim.ctl("iron on"), "OK iron on");
  // magrigctl as a script uses it.
  const std::string ctl = std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
  EXPECT_EQ(std::system((ctl + " confirm " + std::to_string(id)).c_str()), 0);
  EXPECT_EQ(std::system((ctl + " wait " + std::to_string(id) + " --timeout 120").c_str()), 0);
  j = job(*c, id);
  ASSERT_EQ(j["state"], "done") << j.dump();
  EXPECT_EQ(j["poses"].size(), 2u * (14 + 4));
  EXPECT_EQ(j["samples_stored"], 2 * (14 + 4) * 8);
  const auto& fit0 = j["result"]["sessions"]["without_iron"];
  // Tolerance from the noise, not from the fit's own (few-dof) estimate: the Cramér–Rao sd of these
  // attitudes for the simulator's sensor and its 1 nT noise, 8 readings per pose.
  const auto bound = offset_bound(j["spec"], truth);
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(double(fit0["offset_nT"][k]), double(truth["without_iron"]["offset_nT"][k]),
                5 * bound[k] + 0.3)
        << k << " " << fit0.dump();
  EXPECT_EQ(j["result"]["sessions"]["with_iron"]["field_convention"], "reference");
  const auto& cmp = j["result"]["comparison"];
  EXPECT_GT(double(cmp["max_abs_error_before_nT"]), 100);  // the block disturbs by hundreds of nT
  EXPECT_LT(double(cmp["max_abs_error_after_nT"]), 10);  // correction leaves noise and quantisation
  // Exported poses fit offline to the same calibration.
  const std::string csv = dir.path + "/export.csv";
  ASSERT_EQ(std::system(
                (ctl + " export " + std::to_string(id) + " --phase calibration > " + csv).c_str()),
            0);
  const json offline = json::parse(run_command(
      std::string(MAGRIG_BIN_DIR) + "/magrigctl fit --json --session without_iron " + csv));
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(double(offline["offset_nT"][k]), double(fit0["offset_nT"][k]), 0.05);
  // The with-iron calibration exported and applied to the exported validation poses gives the
  // daemon's own corrected totals of Table 5.
  const std::string cal = dir.path + "/cal.json", all = dir.path + "/all.csv";
  ASSERT_EQ(std::system((ctl + " calibration " + std::to_string(id) +
                         " --session with_iron --format json --units mG -o " + cal)
                            .c_str()),
            0);
  ASSERT_EQ(std::system((ctl + " export " + std::to_string(id) + " > " + all).c_str()), 0);
  std::istringstream applied(
      run_command(std::string(MAGRIG_BIN_DIR) + "/magrigctl apply " + cal + " " + all));
  std::string line;
  std::vector<std::string> header;
  int matched = 0;
  while (std::getline(applied, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> cells;
    std::stringstream ss(line);
    for (std::string cell; std::getline(ss, cell, ',');) cells.push_back(cell);
    if (header.empty()) {
      header = cells;
      continue;
    }
    auto col = [&](const std::string& name) {
      const auto at = std::find(header.begin(), header.end(), name) - header.begin();
      return cells.at(static_cast<size_t>(at));
    };
    if (col("session") != "with_iron" || col("phase") != "validation") continue;
    for (const auto& r : cmp["rows"]) {
      if (std::abs(double(r["attitude_deg"][0]) - std::stod(col("yaw_deg"))) > 0.05 ||
          std::abs(double(r["attitude_deg"][1]) - std::stod(col("pitch_deg"))) > 0.05 ||
          std::abs(double(r["attitude_deg"][2]) - std::stod(col("roll_deg"))) > 0.05)
        continue;
      EXPECT_NEAR(std::stod(col("corrected_total_nT")), double(r["with_iron_corrected_nT"]), 0.01)
          << line;
      ++matched;
    }
  }
  EXPECT_EQ(matched, 4);
}

// The crash campaign: SIGKILL at 20 random moments of one job (waiting for the operator,
// moving, settling, sampling, storing, fitting). After each restart the job is interrupted and
// every sample stored before the kill is still there; resumed to the end, its result agrees with
// an uninterrupted run of the same job within the noise.
TEST(Daemon, TwentyKillsAtRandomPointsLoseNothingAndTheResultMatchesAnUninterruptedRun) {
  TempDir dir;
  SimProcess sim({"--seed", "34", "--truth", dir.path + "/truth.json", "--drift-nT-per-s", "0",
                  "--magnetometer-protocol", "ascii-line"});
  const json truth = read_truth(dir.path + "/truth.json");
  const json config = magrig::testing::sim_daemon_config(sim, dir.path, true);
  json spec = small_spec(false);
  spec["schedule"]["count"] = 16;
  std::mt19937 rng(20261213);
  std::uniform_int_distribution<int> delay_ms(30, 900);
  auto d = std::make_unique<DaemonProcess>(config, dir.path);
  long id = 0;
  {
    auto c = connect(*d);
    id = call(*c, {{"class", "SUBMIT"}, {"spec", spec}})["job"];
  }
  int kills = 0, resumes = 0;
  json seen;  // the job as last read before a kill
  while (kills < 20) {
    auto c = connect(*d);
    json j = job(*c, id);
    if (kills > 0) {
      ASSERT_EQ(j["state"], "interrupted") << "after kill " << kills << ": " << j.dump();
      // Every pose and sample stored before the kill is still there, unchanged.
      ASSERT_GE(j["poses"].size(), seen["poses"].size()) << "after kill " << kills;
      for (size_t i = 0; i < seen["poses"].size(); ++i)
        ASSERT_EQ(j["poses"][i], seen["poses"][i]) << "kill " << kills << " pose " << i;
      ASSERT_EQ(j["samples_stored"], long(j["poses"].size()) * 8) << "after kill " << kills;
      ASSERT_EQ(call(*c, {{"class", "RESUME"}, {"job", id}})["class"], "OK");
      ++resumes;
    }
    j = until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
    if (j["state"] == "done") break;
    call(*c, {{"class", "CONFIRM"}, {"job", id}});
    // Run a random while, then kill; what was stored just before must survive.
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms(rng)));  // the random point
    seen = job(*c, id);
    if (seen["state"] == "done") break;
    EXPECT_TRUE(WIFSIGNALED(d->stop(SIGKILL)));
    ++kills;
    d = std::make_unique<DaemonProcess>(config, dir.path);
  }
  EXPECT_EQ(kills, 20) << "the job finished before 20 kills; make it longer";
  auto c = connect(*d);
  if (job(*c, id)["state"] == "interrupted") {
    call(*c, {{"class", "RESUME"}, {"job", id}});
    ++resumes;
    until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
    call(*c, {{"class", "CONFIRM"}, {"job", id}});
  }
  const json interrupted =
      until(*c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  ASSERT_EQ(interrupted["state"], "done") << interrupted.dump();
  EXPECT_EQ(interrupted["poses"].size(), 16u + 4u);
  EXPECT_EQ(interrupted["samples_stored"], (16 + 4) * 8);
  // The same job again, uninterrupted.
  const long again = call(*c, {{"class", "SUBMIT"}, {"spec", interrupted["spec"]}})["job"];
  until(*c, again, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", again}});
  const json plain = until(
      *c, again, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  ASSERT_EQ(plain["state"], "done") << plain.dump();
  const auto& a = interrupted["result"]["sessions"]["without_iron"];
  const auto& b = plain["result"]["sessions"]["without_iron"];
  const auto bound = offset_bound(interrupted["spec"], truth);
  for (int k = 0; k < 3; ++k)  // two independent estimates: sd of the difference √2 × bound
    EXPECT_NEAR(double(a["offset_nT"][k]), double(b["offset_nT"][k]),
                5 * std::sqrt(2.0) * bound[k] + 0.3)
        << k << "\n"
        << a.dump() << "\n"
        << b.dump();
  EXPECT_NEAR(double(a["field_nT"]), double(b["field_nT"]), 3.0);
  for (int k = 0; k < 3; ++k)  // and both agree with the simulator's truth
    EXPECT_NEAR(double(a["offset_nT"][k]), double(truth["without_iron"]["offset_nT"][k]),
                5 * bound[k] + 0.3)
        << k << " " << a.dump();
  std::cout << "kill campaign: " << kills << " kills, " << resumes
            << " resumes, 0 samples lost; offset difference to the uninterrupted run (nT): "
            << double(a["offset_nT"][0]) - double(b["offset_nT"][0]) << " "
            << double(a["offset_nT"][1]) - double(b["offset_nT"][1]) << " "
            << double(a["offset_nT"][2]) - double(b["offset_nT"][2]) << "\n";
}

TEST(Daemon, StuckAxisFailsTheJobWithItsNameAndTheDaemonStaysUp) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  const long id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  EXPECT_EQ(sim.ctl("axis stuck pitch on"), "OK");
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  json j =
      until(*c, id, [](const json& j) { return j["state"] == "failed" || j["state"] == "done"; });
  EXPECT_EQ(j["state"], "failed");
  EXPECT_NE(j.value("reason", "").find("stuck_axis"), std::string::npos) << j.dump();
  EXPECT_NE(j.value("reason", "").find("pitch did not reach"), std::string::npos) << j.dump();
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS");
}

TEST(Daemon, AbortHaltsTheJob) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  const long id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  until(*c, id, [](const json& j) { return j["poses"].size() >= 1; });
  EXPECT_EQ(call(*c, {{"class", "ABORT"}, {"job", id}})["class"], "OK");
  json j =
      until(*c, id, [](const json& j) { return j["state"] == "aborted" || j["state"] == "done"; });
  EXPECT_EQ(j["state"], "aborted");
  EXPECT_EQ(j.value("reason", ""), "aborted by request");
}

// ABORT straight after SUBMIT lands while the runner takes the job off the queue and before it
// records it running (issue 24: "job 1 is queued; only queued or running jobs can be aborted",
// and the job then ran). Every one of 20 must take, and every job end aborted.
TEST(Daemon, AbortRightAfterSubmitAlwaysTakes) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  for (int pair = 0; pair < 20; ++pair) {
    const json submitted = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}});
    ASSERT_EQ(submitted["class"], "SUBMITTED") << submitted.dump();
    const long id = submitted["job"];
    const json aborted = call(*c, {{"class", "ABORT"}, {"job", id}});
    EXPECT_EQ(aborted["class"], "OK") << "pair " << pair << ": " << aborted.dump();
    const json j = until(*c, id, [](const json& j) {
      return j["state"] == "aborted" || j["state"] == "done" || j["state"] == "failed";
    });
    EXPECT_EQ(j["state"], "aborted") << "pair " << pair << ": " << j.dump();
    EXPECT_EQ(j["poses"].size(), 0u) << "pair " << pair;
  }
}

TEST(Daemon, EstopDuringAMoveStopsTheTableAndAbortsTheJob) {
  Rig rig;
  auto& [dir, sim, d, c] = rig;
  EXPECT_EQ(call(*c, {{"class", "WATCH"}})["enable"], true);
  const long id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
  std::string io;
  bool moving = false, stopped = false;
  for (int i = 0; i < 400 && !moving; ++i) {  // events, not time: confirm, then wait for a move
    auto e = c->next_event(std::chrono::milliseconds(250), &io);
    if (!e) continue;
    if (e->value("event", "") == "operator") call(*c, {{"class", "CONFIRM"}, {"job", id}});
    moving = e->value("event", "") == "progress" && e->value("reason", "") == "moving" &&
             e->value("pose", 0) >= 2;
  }
  ASSERT_TRUE(moving);
  EXPECT_EQ(call(*c, {{"class", "ESTOP"}})["class"], "OK");
  for (int i = 0; i < 40 && !stopped; ++i) {
    auto e = c->next_event(std::chrono::milliseconds(250), &io);
    stopped = e && e->value("alarm", "") == "emergency_stop" && e->value("ok", false);
  }
  EXPECT_TRUE(stopped);
  json j = until(*c, id, [](const json& j) {
    return j["state"] == "aborted" || j["state"] == "failed" || j["state"] == "done";
  });
  EXPECT_TRUE(j["state"] == "aborted" || j["state"] == "failed")
      << j.dump();  // aborted, or failed on the latched stop
  const auto state = json::parse(sim.ctl("state").substr(3));
  EXPECT_EQ(state["estop"], true);
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS");
}

TEST(Daemon, BadConfigurationExits78NamingTheKey) {
  TempDir dir;
  std::ofstream(dir.path + "/bad.json") << R"({"turntable": {"axes": [{}, {"max_deg": 120}, {}]}})";
  const std::string cmd = std::string(MAGRIG_BIN_DIR) + "/magrigd --config " + dir.path +
                          "/bad.json 2>" + dir.path + "/err";
  const int rc = std::system(cmd.c_str());
  EXPECT_EQ(WEXITSTATUS(rc), 78);
  const std::string err = read_text(dir.path + "/err");
  EXPECT_NE(err.find("turntable.axes[1].max_deg: must be ≤ 90, got 120"), std::string::npos) << err;
}

TEST(Daemon, TcpListenerIsOffByDefaultAndReadOnlyWhenOn) {
  TempDir dir;
  SimProcess sim;
  json config = magrig::testing::sim_daemon_config(sim, dir.path);
  {
    DaemonProcess plain(config, dir.path);
    EXPECT_EQ(plain.log().find("tcp"), std::string::npos);
  }
  config["api"]["tcp"] = {{"enabled", true}, {"address", "127.0.0.1"}, {"port", 0}};
  DaemonProcess d(config, dir.path);
  const std::string log = d.log();
  const auto at = log.find("listening on tcp 127.0.0.1:");
  ASSERT_NE(at, std::string::npos) << log;
  const int port = std::stoi(log.substr(at + std::string("listening on tcp 127.0.0.1:").size()));
  const std::string out = run_command(
      "printf "
      "'{\"class\":\"VERSION\",\"id\":1}\\n{\"class\":\"SUBMIT\",\"id\":2,\"spec\":{"
      "\"schedule\":\"paper-18\"}}\\n"
      "{\"class\":\"ESTOP\",\"id\":3}\\n' | socat -t 2 - TCP:127.0.0.1:" +
      std::to_string(port));
  EXPECT_NE(out.find("\"class\":\"VERSION\""), std::string::npos) << out;
  EXPECT_NE(out.find("\"code\":\"permission_denied\",\"id\":2"), std::string::npos) << out;
  EXPECT_NE(out.find("\"code\":\"permission_denied\",\"id\":3"), std::string::npos) << out;
  auto c = connect(d);
  EXPECT_EQ(call(*c, {{"class", "JOBS"}})["jobs"].size(), 0u);  // nothing was submitted
}

// EXPORT raw: every reading, as a user's DAQ tool expects it. Checked against the job's own pose
// records: each pose's mean is the mean of its readings not flagged rejected, its rejected
// count the flags, its attitude the readings' attitude; pages of any size add up to the whole.
TEST(Daemon, RawExportHoldsEveryReadingWithItsTimeAttitudeAndRejectionFlag) {
  TempDir dir;
  // A polled fluxgate: readings are made when asked for, so the spikes land in the first pose.
  SimProcess sim({"--magnetometer-protocol", "ascii-line"});
  DaemonProcess d(magrig::testing::sim_daemon_config(sim, dir.path, true), dir.path);
  auto c = connect(d);
  EXPECT_EQ(sim.ctl("mag spikes 3"), "OK");  // one discarded, two kept and flagged
  const json spec{{"schedule", {{"count", 9}, {"seed", 4}}},
                  {"sessions", {"without_iron"}},
                  {"operator_steps", "auto"},
                  {"validation", json::array({{{"yaw_deg", 30}, {"pitch_deg", 20}}})},
                  {"settle_s", 0.05}};
  auto sub = call(*c, {{"class", "SUBMIT"}, {"spec", spec}});
  ASSERT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub["job"];
  const auto j = until(*c, id, [](const json& j) { return j["state"] == "done"; });
  ASSERT_EQ(j["state"], "done") << j.dump();
  const long stored = j["samples_stored"];

  const std::string ctl = std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
  std::istringstream csv(run_command(ctl + " export --raw " + std::to_string(id)));
  std::string line;
  std::getline(csv, line);
  EXPECT_EQ(line,
            "session,phase,pose,t_s,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT,rejected,sensor");
  struct Pose {
    Vec3 sum = Vec3::Zero();
    int kept = 0, rejected = 0;
    std::vector<double> t;
    Vec3 attitude;
  };
  std::map<std::pair<std::string, int>, Pose> poses;
  long rows = 0;
  while (std::getline(csv, line)) {
    std::vector<std::string> f;
    std::stringstream ss(line);
    for (std::string cell; std::getline(ss, cell, ',');) f.push_back(cell);
    ASSERT_EQ(f.size(), 12u) << line;
    EXPECT_EQ(f[11], "m0") << line;  // the one sensor of `magnetometer`
    ++rows;
    auto& p = poses[{f[1], std::stoi(f[2])}];
    p.t.push_back(std::stod(f[3]));
    p.attitude = Vec3(std::stod(f[4]), std::stod(f[5]), std::stod(f[6]));
    if (f[10] == "1") {
      ++p.rejected;
    } else {
      ASSERT_EQ(f[10], "0");
      p.sum += Vec3(std::stod(f[7]), std::stod(f[8]), std::stod(f[9]));
      ++p.kept;
    }
  }
  EXPECT_EQ(rows, stored);
  ASSERT_EQ(j["poses"].size(), 10u);
  int rejected = 0;
  for (const auto& rec : j["poses"]) {
    const auto& p = poses.at({rec["phase"], rec["pose"]});
    EXPECT_EQ(p.kept, rec["samples"]);
    EXPECT_EQ(p.rejected, rec["rejected"]);
    rejected += p.rejected;
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(p.sum[k] / p.kept, double(rec["field_nT"][k]), 2e-3) << rec.dump();
      EXPECT_NEAR(p.attitude[k], double(rec["attitude_deg"][k]), 1e-4);
    }
    // In reading order (readings that arrived in one read share its time).
    for (size_t i = 1; i < p.t.size(); ++i) EXPECT_GE(p.t[i], p.t[i - 1]);
    EXPECT_NEAR(p.t.front(), double(j["created"]), 600);  // Unix seconds
  }
  EXPECT_GE(rejected, 1);  // the spikes are there, flagged, not dropped

  // Pages of 7 through the API add up to the same readings, in the same order.
  std::string paged;
  long after = 0, pages = 0;
  for (bool more = true; more; ++pages) {
    auto r =
        call(*c, {{"class", "EXPORT"}, {"job", id}, {"raw", true}, {"after", after}, {"limit", 7}});
    ASSERT_EQ(r["class"], "EXPORT") << r.dump();
    EXPECT_EQ(r["total"], stored);
    EXPECT_LE(r["count"].get<long>(), 7);
    paged += r["csv"].get<std::string>();
    more = r["more"];
    after = r["next"];
  }
  EXPECT_EQ(pages, (stored + 6) / 7);
  EXPECT_EQ(paged, run_command(ctl + " export --raw " + std::to_string(id)));
  // JSON: the same readings; --phase selects.
  const auto js = json::parse(
      run_command(ctl + " export --raw --json --phase validation " + std::to_string(id)));
  ASSERT_EQ(js["readings"].size(), poses.at({"validation", 1}).t.size());
  EXPECT_EQ(js["readings"][0]["phase"], "validation");
  EXPECT_EQ(js["readings"][0]["field_nT"].size(), 3u);
  EXPECT_TRUE(js["readings"][0]["rejected"].is_boolean());

  for (const auto& [request, expect] : std::vector<std::pair<json, std::string>>{
           {{{"raw", "yes"}}, "raw: true or false"},
           {{{"raw", true}, {"limit", 0}}, "limit: a whole number 1–20000"},
           {{{"raw", true}, {"limit", 20001}}, "limit"},
           {{{"raw", true}, {"after", -1}}, "after"},
           {{{"raw", true}, {"format", "xml"}}, "format: csv or json"}}) {
    json r = request;
    r["class"] = "EXPORT";
    r["job"] = id;
    auto e = call(*c, r);
    EXPECT_EQ(e["class"], "ERROR") << r.dump();
    EXPECT_EQ(e["code"], "bad_request");
    EXPECT_NE(e.value("message", "").find(expect), std::string::npos) << e.dump();
  }
}
