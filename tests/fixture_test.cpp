// Several sensors on one fixture, as only processes show it (issue 26): magrig-sim serving four
// instruments of two protocols on two transports, each with its own errors, block and mounting;
// magrigd configured with `magnetometers` only through docs/configuration.md's keys. Each
// sensor's fits are compared with an independent vector ML fit (tests/ml_oracle.hpp) of that
// sensor's own stored poses, its mounting with the simulator's truth.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <iterator>
#include <map>

#include "api_test_helpers.hpp"
#include "daemon_process.hpp"
#include "fixture_rig.hpp"
#include "ml_oracle.hpp"

using namespace magrig;
using namespace magrig::testing;
using nlohmann::json;

namespace {

Mat3 matrix_of(const json& m) {
  Mat3 a;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) a(r, k) = m[r][k].get<double>();
  return a;
}
Vec3 vec_of(const json& v) {
  return Vec3(v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
}

json status(ApiClient& c) {
  return call(c, {{"class", "STATUS"}});
}

long submit(ApiClient& c, const json& spec) {
  const json r = call(c, {{"class", "SUBMIT"}, {"spec", spec}});
  EXPECT_EQ(r["class"], "SUBMITTED") << r.dump();
  return r.value("job", 0L);
}

bool ended(const json& j) {
  return j["state"] == "done" || j["state"] == "failed" || j["state"] == "aborted";
}

json sensor_config(const SimProcess& sim, const std::string& id) {
  json s = fixture_sensor_config(sim, id);
  if (s.is_null())
    ADD_FAILURE() << "the simulator has no instrument " << id << ": " << sim.info().dump();
  return s;
}

std::vector<std::string> sim_args() {
  return fixture_sim_args();
}

// The seed's procedure with the vector model (which gives each sensor's mounting).
json vector_procedure() {
  return {{"schedule", "paper-18"},
          {"validation", "paper-validation"},
          {"sessions", {"without_iron", "with_iron"}},
          {"method", "vector"},
          {"settle_s", 0.3}};
}

void answer_operator(ApiClient& c, const SimProcess& sim, long id) {
  for (const char* step : {"remove the iron block", "mount the iron block"}) {
    const json j = until(
        c, id, [&](const json& j) { return waiting_for(j, step) || ended(j); },
        std::chrono::seconds(240));
    ASSERT_TRUE(waiting_for(j, step)) << j.dump();
    if (std::string(step) == "mount the iron block") {
      EXPECT_EQ(sim.ctl("iron on"), "OK iron on");
    }
    EXPECT_EQ(call(c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  }
}

// One sensor's stored poses of a session and phase, as the oracle takes them.
std::vector<Observation> poses_of(const json& job, const std::string& sensor,
                                  const std::string& session, const std::string& phase) {
  std::vector<Observation> out;
  for (const auto& p : job["poses"]) {
    if (p["sensor"] != sensor || p["session"] != session || p["phase"] != phase) continue;
    Observation o;
    o.field_nT = vec_of(p["field_nT"]);
    o.num_samples = p["samples"];
    o.attitude = Attitude{p["attitude_deg"][0], p["attitude_deg"][1], p["attitude_deg"][2]};
    out.push_back(o);
  }
  return out;
}

// The smallest rotation between two mountings, as angles about the table's x, y, z (degrees).
Vec3 rotation_between_deg(const Mat3& truth, const Mat3& estimate) {
  const Eigen::AngleAxisd e(Mat3(truth.transpose() * estimate));
  return e.angle() * e.axis() * 180 / M_PI;
}

}  // namespace

TEST(Fixture, FourSensorsOfTwoProtocolsEachMatchTheirOracleAndMounting) {
  TempDir dir;
  std::vector<std::string> args = sim_args();
  args.insert(args.end(), {"--truth", dir.path + "/truth.json"});
  SimProcess sim(args);
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  for (const auto& f : kFixture) config["magnetometers"].push_back(sensor_config(sim, f.id));
  config["site"] = {{"field_nT", 46520}};
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  ASSERT_EQ(status(*c)["magnetometers"].size(), 4u);

  const long id = submit(*c, vector_procedure());
  ASSERT_GT(id, 0);
  answer_operator(*c, sim, id);
  const json j = until(*c, id, ended, std::chrono::seconds(300));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  const json st = status(*c);  // each instrument answered through its own link
  for (const auto& s : st["magnetometers"]) EXPECT_TRUE(s["connected"].get<bool>()) << s.dump();
  const json truth = json::parse(read_text(dir.path + "/truth.json"));
  const json& sensors = j["result"]["sensors"];
  ASSERT_EQ(sensors.size(), 4u) << j["result"].dump();
  const Vec3 m = vec_of(truth["field_vector_nT"]);
  const double field_nT = truth["field_nT"];

  for (const auto& f : kFixture) {
    SCOPED_TRACE(f.id);
    const json& t = truth["instruments"][f.id];
    const json& r = sensors[f.id];
    ASSERT_TRUE(r.contains("sessions")) << r.dump();
    EXPECT_FALSE(r.contains("failed")) << r.dump();
    for (const char* phase : {"calibration", "validation"})
      for (const char* session : {"without_iron", "with_iron"})
        EXPECT_EQ(poses_of(j, f.id, session, phase).size(),
                  std::string(phase) == "calibration" ? 18u : 9u)
            << session << " " << phase;

    // Each session's fit against the oracle's on the same stored poses: the validation RMS of
    // the corrected vector's total against the field, both from the same validation poses.
    const json& rows = r["comparison"]["rows"];
    ASSERT_EQ(rows.size(), 9u) << r["comparison"].dump();
    for (const char* session : {"without_iron", "with_iron"}) {
      const json& ts = t[session];
      const VectorOracle oracle =
          fit_vector_oracle(poses_of(j, f.id, session, "calibration"),
                            matrix_of(ts["sensor_matrix"]), vec_of(ts["offset_nT"]), m);
      const std::vector<Observation> validation = poses_of(j, f.id, session, "validation");
      double ours_ss = 0, theirs_ss = 0;
      for (size_t k = 0; k < validation.size(); ++k) {
        const double ours =
            rows[k][std::string(session) + "_corrected_nT"].get<double>() - field_nT;
        const double theirs =
            (oracle.a.inverse() * (validation[k].field_nT - oracle.offset)).norm() - field_nT;
        ours_ss += ours * ours;
        theirs_ss += theirs * theirs;
      }
      const double ours_nT = std::sqrt(ours_ss / 9), theirs_nT = std::sqrt(theirs_ss / 9);
      std::printf("%-8s %-12s validation RMS: magrig %.3f nT, oracle %.3f nT (%.3f×)\n", f.id,
                  session, ours_nT, theirs_nT, ours_nT / theirs_nT);
      EXPECT_LE(ours_nT, 1.05 * theirs_nT) << r["sessions"][session].dump();
    }

    // The mounting from the without-iron fit (the block's soft iron is no part of it): within
    // 4 sd of the simulator's (the rotation of its A = P·Q), the sd at most 0.05°. Four, not
    // three: these are 12 components of one run, each sd from about 40 degrees of freedom — an
    // honest sd puts one of 12 beyond 3 sd in about 4 % of runs (CI saw 3.4 sd once), beyond 4
    // in 0.1 %. That the sd is the scatter is MountEstimate's test, over 150 fits.
    const json& mount = r["sessions"]["without_iron"]["mount"];
    const Vec3 error_deg =
        rotation_between_deg(matrix_of(t["mount"]["matrix"]), matrix_of(mount["matrix"]));
    for (int k = 0; k < 3; ++k) {
      const double sd = mount["sd_deg"][k];
      EXPECT_GT(sd, 0) << k;
      EXPECT_LE(sd, 0.05) << k;
      EXPECT_LE(std::abs(error_deg[k]), 4 * sd) << k << ": " << mount.dump();
      std::printf("%-8s mount error about axis %d: %.2f sd\n", f.id, k, error_deg[k] / sd);
    }
    std::printf("%-8s mount %s (truth %s), sd %s, nearest %s\n", f.id,
                mount["rotation_deg"].dump().c_str(), t["mount"]["rotation_deg"].dump().c_str(),
                mount["sd_deg"].dump().c_str(), mount["nearest"].dump().c_str());
  }
  // The 30° mounting is reported as 30°, not snapped: its nearest preset is named with the
  // angle left, which is the angle between them (15° to YAW_45 less the sensor's own ±2°).
  const json& skewed = sensors["skewed"]["sessions"]["without_iron"]["mount"];
  EXPECT_NEAR(skewed["rotation_deg"][0].get<double>(), 30, 3) << skewed.dump();
  EXPECT_GT(skewed["nearest"]["ardupilot"]["angle_left_deg"].get<double>(), 10) << skewed.dump();
  const json& rolled = sensors["rolled"]["sessions"]["without_iron"]["mount"];
  EXPECT_LT(rolled["nearest"]["ardupilot"]["angle_left_deg"].get<double>(), 4) << rolled.dump();
  // The top level is the first sensor's.
  EXPECT_EQ(j["result"]["sessions"], sensors["board"]["sessions"]);
}

// A cable pulled on one of three sensors mid-job (its TCP link dropped, the instrument silent
// from then on), at real time scales: short read timeouts, and the job waited for several
// times their length. The other two finish; the job ends `done`, naming the sensor and the pose
// it failed at; its poses before the failure stay stored, the others have every pose.
TEST(Fixture, OneSensorUnpluggedMidJobTheOthersFinishAndTheJobNamesItAndItsPose) {
  TempDir dir;
  std::vector<std::string> args;
  for (const auto& f : {kFixture[0], kFixture[1], kFixture[2]})
    args.insert(args.end(), {"--instrument", f.sim});
  SimProcess sim(args);
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  for (const char* id : {"board", "flipped", "skewed"}) {
    json s = sensor_config(sim, id);
    s["read_timeout_ms"] = 400;
    s["retry_backoff_ms"] = 50;
    s["retry_backoff_max_ms"] = 100;
    s["pose_attempts"] = 2;
    config["magnetometers"].push_back(s);
  }
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = submit(*c, {{"schedule", "paper-18"},
                              {"sessions", {"without_iron"}},
                              {"method", "ellipsoid"},
                              {"operator_steps", "auto"},
                              {"settle_s", 0.2}});
  ASSERT_GT(id, 0);
  // Pull it once every sensor has stored six poses.
  json j = until(*c, id, [](const json& j) { return ended(j) || j["poses"].size() >= 18u; });
  ASSERT_FALSE(ended(j)) << j.dump();
  EXPECT_EQ(sim.ctl("mag:flipped silence on"), "OK");
  EXPECT_EQ(sim.ctl("mag:flipped drop"), "OK dropped 1");
  EXPECT_EQ(sim.ctl("mag:nobody silence on").rfind("ERR mag:nobody: no instrument nobody", 0), 0u);
  j = until(*c, id, ended, std::chrono::seconds(120));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  const std::string reason = j.value("reason", "");
  EXPECT_NE(reason.find("sensor flipped failed at without_iron calibration pose "),
            std::string::npos)
      << reason;
  std::map<std::string, int> stored;
  int last_flipped = -1;
  for (const auto& p : j["poses"]) {
    ++stored[p["sensor"]];
    if (p["sensor"] == "flipped") last_flipped = std::max(last_flipped, p["pose"].get<int>());
  }
  EXPECT_EQ(stored["board"], 18);
  EXPECT_EQ(stored["skewed"], 18);
  EXPECT_GE(stored["flipped"], 6);
  EXPECT_LT(stored["flipped"], 18);
  // The pose named is the first it lacks.
  EXPECT_NE(reason.find("pose " + std::to_string(last_flipped + 1) + ":"), std::string::npos)
      << reason << " (its last stored pose " << last_flipped << ")";
  const json& sensors = j["result"]["sensors"];
  EXPECT_TRUE(sensors["board"].contains("sessions")) << sensors.dump();
  EXPECT_TRUE(sensors["skewed"].contains("sessions")) << sensors.dump();
  EXPECT_FALSE(sensors["flipped"].contains("sessions")) << sensors.dump();
  EXPECT_NE(sensors["flipped"].value("failed", "").find("pose"), std::string::npos)
      << sensors.dump();
  // STATUS says which link is down; the others answer.
  const json st = status(*c);
  for (const auto& s : st["magnetometers"])
    EXPECT_EQ(s["connected"].get<bool>(), s["id"] != "flipped") << s.dump();
}

// Identity: an HMR2300 says its serial (`*dd#`), a fluxgate that cannot is named by the spec
// (`sensors.ID.serial`); results carry both, HISTORY and `magrigctl history SERIAL` find a unit's
// calibrations across jobs whichever sensor id it had, and a spec naming another unit than the
// one that answers fails the job before anything moves.
TEST(Fixture, SerialsFromTheInstrumentOrTheSpecFindAUnitsCalibrationsAcrossJobs) {
  TempDir dir;
  SimProcess sim({"--instrument", "id=board,protocol=hmr2300,serial=HX-0712345,pty=0",
                  "--instrument", "id=skewed,protocol=ascii-line,stream,rate-hz=100,pty=0"});
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  for (const char* id : {"board", "skewed"})
    config["magnetometers"].push_back(sensor_config(sim, id));
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  auto spec_for = [](const std::string& fluxgate_serial, const std::string& board_serial) {
    json spec = small_spec(false);
    spec["operator_steps"] = "auto";
    spec["sensors"]["skewed"]["serial"] = fluxgate_serial;
    if (!board_serial.empty()) spec["sensors"]["board"]["serial"] = board_serial;
    return spec;
  };
  std::vector<long> jobs;
  for (const char* fluxgate : {"FG-7", "FG-8"}) {
    const long id = submit(*c, spec_for(fluxgate, ""));
    ASSERT_GT(id, 0);
    const json j = until(*c, id, ended, std::chrono::seconds(180));
    ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
    EXPECT_EQ(j["result"]["sensors"]["board"]["serial"], "HX-0712345");
    EXPECT_EQ(j["result"]["sensors"]["board"]["serial_source"], "instrument");
    EXPECT_EQ(j["result"]["sensors"]["skewed"]["serial"], fluxgate);
    EXPECT_EQ(j["result"]["sensors"]["skewed"]["serial_source"], "spec");
    EXPECT_EQ(j["result"]["serials"], (json{{"board", "HX-0712345"}, {"skewed", fluxgate}}));
    jobs.push_back(id);
  }
  // The spec names another unit than the one answering: failed at once, nothing measured.
  const long wrong = submit(*c, spec_for("FG-7", "HX-9999999"));
  const json w = until(*c, wrong, ended, std::chrono::seconds(60));
  EXPECT_EQ(w["state"], "failed");
  EXPECT_NE(w.value("reason", "")
                .find("sensor board: the instrument answers serial HX-0712345, "
                      "the spec names HX-9999999"),
            std::string::npos)
      << w.dump();
  EXPECT_TRUE(w["poses"].empty());

  json h = call(*c, {{"class", "HISTORY"}, {"serial", "HX-0712345"}});
  ASSERT_EQ(h["class"], "HISTORY") << h.dump();
  ASSERT_EQ(h["calibrations"].size(), 2u) << h.dump();
  for (size_t k = 0; k < 2; ++k) {
    EXPECT_EQ(h["calibrations"][k]["job"], jobs[k]);
    EXPECT_EQ(h["calibrations"][k]["sensor"], "board");
    EXPECT_EQ(h["calibrations"][k]["state"], "done");
    EXPECT_TRUE(h["calibrations"][k]["sessions"].contains("without_iron")) << h.dump();
  }
  h = call(*c, {{"class", "HISTORY"}, {"serial", "FG-8"}});
  ASSERT_EQ(h["calibrations"].size(), 1u) << h.dump();
  EXPECT_EQ(h["calibrations"][0]["job"], jobs[1]);
  EXPECT_EQ(h["calibrations"][0]["sensor"], "skewed");
  EXPECT_EQ(call(*c, {{"class", "HISTORY"}, {"serial", "FG"}})["calibrations"].size(), 0u)
      << "a part of a serial is not that serial";
  EXPECT_EQ(call(*c, {{"class", "HISTORY"}})["class"], "ERROR");
  // The report: a section per sensor, each with its serial and its own fits; the 3-D view holds
  // the lead sensor's readings alone (the first: board's).
  const json rep = call(*c, {{"class", "REPORT"}, {"job", jobs[0]}});
  ASSERT_EQ(rep["class"], "REPORT") << rep.dump().substr(0, 300);
  const std::string html = rep["html"];
  for (const char* part : {"<h2>Sensor board</h2><p>Serial HX-0712345 (from the instrument)</p>",
                           "<h2>Sensor skewed</h2><p>Serial FG-7 (from the spec)</p>"})
    EXPECT_NE(html.find(part), std::string::npos) << part;
  size_t sections = 0;
  for (size_t at = 0; (at = html.find("<h2>Session without_iron", at)) != std::string::npos; ++at)
    ++sections;
  EXPECT_EQ(sections, 2u) << "one without_iron fit per sensor";
  const auto view_at = html.find("var MAGRIG_VIEW = ");
  ASSERT_NE(view_at, std::string::npos);
  const json view =
      json::parse(html.substr(view_at + 18, html.find(";\n", view_at) - view_at - 18));
  const json raw =
      call(*c, {{"class", "EXPORT"}, {"job", jobs[0]}, {"raw", true}, {"format", "json"}});
  size_t board_kept = 0;
  for (const auto& x : raw["readings"])
    if (x["sensor"] == "board" && !x["rejected"].get<bool>()) ++board_kept;
  ASSERT_GT(board_kept, 0u);
  for (const auto& series : view)
    if (series["name"] == "without_iron raw")
      EXPECT_EQ(series["points"].size(), 3 * board_kept) << "board's readings, and only its";
  // The CLI: a line a calibration; a unit never calibrated says so, exit 0.
  const std::string ctl = std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
  FILE* p = ::popen((ctl + " history FG-7").c_str(), "r");
  std::string out;
  char b[512];
  while (p && std::fgets(b, sizeof b, p)) out += b;
  ASSERT_EQ(p ? ::pclose(p) : -1, 0) << out;
  EXPECT_EQ(out.rfind("job " + std::to_string(jobs[0]) + "  sensor skewed  done  ", 0), 0u) << out;
  EXPECT_NE(out.find("without_iron: offset "), std::string::npos) << out;
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << out;
  // A sensor's calibration exported names the unit it is for.
  p = ::popen((ctl + " calibration " + std::to_string(jobs[0]) + " --sensor board").c_str(), "r");
  out.clear();
  while (p && std::fgets(b, sizeof b, p)) out += b;
  ASSERT_EQ(p ? ::pclose(p) : -1, 0) << out;
  EXPECT_EQ(json::parse(out)["source"],
            "magrigd job " + std::to_string(jobs[0]) +
                ", sensor board, serial HX-0712345, session without_iron")
      << out;
}

// Two of three sensors fall silent at once mid-job, each read timing out for seconds, at a table
// whose watchdog lapses after 400 ms: the sensors' waits overlap on their own threads, and the
// table is fed throughout — it never halts on a lost heartbeat — while the third sensor finishes
// the job, which names both.
TEST(Fixture, TwoSensorsTimingOutAtOnceNeverStarveTheTablesWatchdog) {
  TempDir dir;
  SimProcess sim({"--instrument", "id=a,protocol=hmr2300,pty=0", "--instrument",
                  "id=b,protocol=hmr2300,pty=0", "--instrument",
                  "id=c,protocol=ascii-line,stream,rate-hz=100,pty=0"});
  json config = sim_daemon_config(sim, dir.path);
  config.erase("magnetometer");
  config["turntable"]["heartbeat_timeout_ms"] = 400;
  for (const auto& e : sim.info()["instruments"]) {
    json s = e["id"] == "c" ? json{{"driver", "ascii-line"}, {"sample_rate_hz", 100}}
                            : json{{"driver", "hmr2300"}, {"rate_sps", 154}};
    s.update({{"id", e["id"]},
              {"transport", "tcp"},
              {"port", e["tcp_port"]},
              {"samples_per_pose", 8},
              {"discard_per_pose", 2},
              {"read_timeout_ms", 1500},  // each failing read: 1.5 s, ≈ 4 watchdog periods
              {"retry_backoff_ms", 300},
              {"pose_attempts", 2}});
    config["magnetometers"].push_back(s);
  }
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = submit(*c, {{"schedule", "paper-18"},
                              {"sessions", {"without_iron"}},
                              {"operator_steps", "auto"},
                              {"settle_s", 0.2}});
  ASSERT_GT(id, 0);
  json j = until(*c, id, [](const json& j) { return ended(j) || j["poses"].size() >= 12u; });
  ASSERT_FALSE(ended(j)) << j.dump();
  EXPECT_EQ(sim.ctl("mag:a silence on"), "OK");
  EXPECT_EQ(sim.ctl("mag:b silence on"), "OK");
  j = until(*c, id, ended, std::chrono::seconds(120));
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  const std::string reason = j.value("reason", "");
  for (const char* sensor : {"sensor a failed at without_iron calibration pose ",
                             "sensor b failed at without_iron calibration pose "})
    EXPECT_NE(reason.find(sensor), std::string::npos) << reason;
  int c_poses = 0;
  for (const auto& p : j["poses"]) c_poses += p["sensor"] == "c";
  EXPECT_EQ(c_poses, 18);
  const std::string state = sim.ctl("state");
  ASSERT_EQ(state.rfind("OK ", 0), 0u) << state;
  const json s = json::parse(state.substr(3));
  EXPECT_FALSE(s["heartbeat_lost"].get<bool>()) << s.dump();
  EXPECT_FALSE(s["estop"].get<bool>()) << s.dump();
  EXPECT_EQ(d.log().find("heartbeat"), std::string::npos) << d.log();
}
