// `magrigctl fit` as a script sees it: the real binary, data from `magrig-sim generate`, the
// truth it writes, exit statuses, stdout and stderr.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include <Eigen/Geometry>

#include "calib/types.hpp"

namespace fs = std::filesystem;
using magrig::Mat3;
using magrig::Vec3;

namespace {

struct ProcessRun {
  int status;
  std::string out, err;
};

std::string read(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

class CliFit : public ::testing::Test {
 protected:
  void SetUp() override {
    bin_ = MAGRIG_BIN_DIR;
    dir_ = fs::temp_directory_path() /
           ("magrig-cli-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  ProcessRun run(const std::string& args) {
    const std::string cmd = args + " >" + (dir_ / "out").string() + " 2>" + (dir_ / "err").string();
    const int rc = std::system(cmd.c_str());
    return {WIFEXITED(rc) ? WEXITSTATUS(rc) : -1, read(dir_ / "out"), read(dir_ / "err")};
  }
  std::string ctl() const { return (bin_ / "magrigctl").string(); }
  std::string sim() const { return (bin_ / "magrig-sim").string(); }
  fs::path file(const std::string& name, const std::string& text) {
    std::ofstream(dir_ / name) << text;
    return dir_ / name;
  }

  fs::path bin_, dir_;
};

}  // namespace

TEST_F(CliFit, JsonMatchesSimulatorTruth) {
  const auto csv = dir_ / "data.csv", truth = dir_ / "truth.json";
  ASSERT_EQ(std::system((sim() + " generate --seed 5 --readings 4 --truth " + truth.string() +
                         " > " + csv.string())
                            .c_str()),
            0);
  const auto t = nlohmann::json::parse(read(truth));
  for (const std::string method : {"ellipsoid", "vector"}) {
    const ProcessRun r =
        run(ctl() + " fit --method " + method + " --json --session without_iron " + csv.string());
    ASSERT_EQ(r.status, 0) << r.err;
    EXPECT_TRUE(r.err.empty()) << r.err;
    const auto j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j["method"], method);
    EXPECT_EQ(j["poses"], 18);
    EXPECT_EQ(j["samples"], 72);
    EXPECT_EQ(j["field_convention"], "det1");
    for (const char* key : {"offset_nT", "matrix", "field_nT", "residual_rms_nT", "residual_max_nT",
                            "sd", "warnings"})
      EXPECT_TRUE(j.contains(key)) << key;
    for (int k = 0; k < 3; ++k) {
      const double sd = j["sd"]["offset_nT"][k];
      EXPECT_NEAR(double(j["offset_nT"][k]), double(t["without_iron"]["offset_nT"][k]),
                  5 * sd + 0.01)
          << method << k;
    }
    EXPECT_NEAR(double(j["field_nT"]), double(t["without_iron"]["field_det1_nT"]),
                5 * double(j["sd"]["field_nT"]) + 0.01);
    if (method == "vector") {
      EXPECT_NEAR(double(j["inclination_deg"]), 57.4,
                  5 * double(j["sd"]["inclination_deg"]) + 1e-4);
      EXPECT_TRUE(j.contains("misalignment_deg"));
      EXPECT_TRUE(j.contains("field_vector_nT"));
      // The mounting: the rotation of the simulator's own sensor matrix (A = P·Q, Q from
      // A·(AᵀA)^−½), within 5 sd about each axis; and the preset nearest it with what is left.
      Mat3 a, q;
      for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 3; ++col) {
          a(r, col) = t["without_iron"]["sensor_matrix"][r][col];
          q(r, col) = j["mount"]["matrix"][r][col];
        }
      const Eigen::SelfAdjointEigenSolver<Mat3> eig(a.transpose() * a);
      const Mat3 q_true = a * eig.operatorInverseSqrt();
      const Eigen::AngleAxisd e(Mat3(q_true.transpose() * q));
      const Vec3 err_deg = e.angle() * e.axis() * 180 / M_PI;
      for (int k = 0; k < 3; ++k)
        EXPECT_LT(std::abs(err_deg[k]), 5 * double(j["mount"]["sd_deg"][k]) + 1e-6) << k;
      EXPECT_EQ(j["mount"]["nearest"]["ardupilot"]["name"], "ROTATION_NONE");
      EXPECT_NEAR(double(j["mount"]["nearest"]["px4"]["angle_left_deg"]),
                  Eigen::AngleAxisd(q).angle() * 180 / M_PI, 1e-9);
    }
  }
  const ProcessRun ref =
      run(ctl() + " fit --json --reference-field-nT 46520 --session with_iron " + csv.string());
  ASSERT_EQ(ref.status, 0) << ref.err;
  EXPECT_EQ(nlohmann::json::parse(ref.out)["field_convention"], "reference");
  const ProcessRun table = run(ctl() + " fit --session without_iron " + csv.string());
  ASSERT_EQ(table.status, 0);
  EXPECT_NE(table.out.find("det1"), std::string::npos);
}

TEST_F(CliFit, InputErrorsExitTwoWithOneLineAndNoStdout) {
  const auto missing = file("missing.csv", "bx_nT,by_nT\n1,2\n");
  const auto bad_number = file("bad.csv", "bx_nT,by_nT,bz_nT\n1,2,3\n4,x5,6\n");
  struct Case {
    std::string args, expect;
  };
  for (const Case& c :
       {Case{"fit " + missing.string(), "missing column bz_nT"},
        Case{"fit " + bad_number.string(), "bad.csv:3: column by_nT: cannot read 'x5'"},
        Case{"fit --method magic " + bad_number.string(), "unknown"},
        Case{"fit /nonexistent/file.csv", "cannot open"}, Case{"fit", "FILE.csv"},
        Case{"fit --bogus x.csv", "bogus"}}) {
    const ProcessRun r = run(ctl() + " " + c.args);
    EXPECT_EQ(r.status, 2) << c.args << ": " << r.err;
    EXPECT_TRUE(r.out.empty()) << c.args;
    EXPECT_NE(r.err.find(c.expect), std::string::npos) << c.args << ": " << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  }
}

TEST_F(CliFit, BothSessionsWithoutSelectionIsAnInputError) {
  const auto csv = dir_ / "both.csv";
  ASSERT_EQ(std::system((sim() + " generate --seed 2 > " + csv.string()).c_str()), 0);
  const ProcessRun r = run(ctl() + " fit " + csv.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--session"), std::string::npos);
}

TEST_F(CliFit, UnfittableDataExitsThree) {
  std::string text = "yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n";
  for (int i = 0; i < 12; ++i) {  // level poses: a circle
    const double a = i * 30 * M_PI / 180;
    text += std::to_string(i * 30) + ",0,0," + std::to_string(25000 * std::cos(a)) + "," +
            std::to_string(-25000 * std::sin(a)) + ",39000\n";
  }
  const auto level = file("level.csv", text);
  const ProcessRun r = run(ctl() + " fit " + level.string());
  EXPECT_EQ(r.status, 3) << r.err;
  EXPECT_TRUE(r.out.empty());
  EXPECT_NE(r.err.find("level"), std::string::npos) << r.err;
  // A yaw sweep with pitch ±5°: past the planarity check, refused by the information gate of
  // every method that has only the field directions, with the direction to add (before: `paper`
  // exited 0, RMS error 428 874 nT). `vector` has the attitudes, which determine it: it fits,
  // saying how poorly.
  std::string sweep = "yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n";
  for (int i = 0; i < 18; ++i) {
    const double yaw = i * 20 * M_PI / 180, pitch = (i % 2 ? 5 : -5) * M_PI / 180;
    const double h = 25000, v = 39000;  // horizontal and vertical field, level sensor
    sweep += std::to_string(i * 20) + "," + std::to_string(i % 2 ? 5 : -5) + ",0," +
             std::to_string(h * std::cos(yaw) * std::cos(pitch) - v * std::sin(pitch)) + "," +
             std::to_string(-h * std::sin(yaw)) + "," +
             std::to_string(h * std::cos(yaw) * std::sin(pitch) + v * std::cos(pitch)) + "\n";
  }
  const auto planar = file("planar.csv", sweep);
  for (const char* method : {"paper", "ellipsoid"}) {
    const ProcessRun p = run(ctl() + " fit --method " + method + " " + planar.string());
    EXPECT_EQ(p.status, 3) << method << ": " << p.out.substr(0, 300) << p.err;
    EXPECT_NE(p.err.find("cannot determine"), std::string::npos) << method << ": " << p.err;
  }
  const ProcessRun vec = run(ctl() + " fit --method vector " + planar.string());
  EXPECT_EQ(vec.status, 0) << vec.err;
  EXPECT_NE(vec.out.find("poorly_determined"), std::string::npos) << vec.out;
  const auto few = file("few.csv", "bx_nT,by_nT,bz_nT\n1,2,3\n4,5,6\n");
  EXPECT_EQ(run(ctl() + " fit " + few.string()).status, 3);
  const auto scalar = file("scalar.csv", "phi_deg,theta_deg,total_nT\n0,0,46470\n");
  const ProcessRun v = run(ctl() + " fit --method vector " + scalar.string());
  EXPECT_EQ(v.status, 2);
  EXPECT_NE(v.err.find("total field only"), std::string::npos);
}

TEST_F(CliFit, SeedTableSelection) {
  const std::string seed = std::string(MAGRIG_SOURCE_DIR) + "/tests/data/paper-tables.csv";
  const ProcessRun r = run(ctl() + " fit --method paper --json --select table=1 " + seed);
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["poses"], 9);
  EXPECT_FALSE(j["sd"]["available"]);
  const ProcessRun bad = run(ctl() + " fit --select nosuch=1 " + seed);
  EXPECT_EQ(bad.status, 2);
  EXPECT_NE(bad.err.find("no such column"), std::string::npos);
}

// A file of raw readings, one row each with its pose, fits as the per-pose means computed here
// from the same readings: the rows of a pose are one observation (its mean, count and spread).
TEST_F(CliFit, RawReadingsGroupedByPoseFitAsTheirPoseMeans) {
  const auto raw = dir_ / "raw.csv";
  ASSERT_EQ(
      std::system((sim() + " generate --seed 9 --raw --readings 25 > " + raw.string()).c_str()), 0);
  // session,pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT,num_samples
  std::ifstream in(raw);
  std::string line;
  struct Sum {
    std::string attitude;
    double n = 0, s[3] = {0, 0, 0}, ss = 0;
    std::vector<std::array<double, 3>> readings;
  };
  std::map<std::pair<std::string, int>, Sum> sums;
  std::vector<std::pair<std::string, int>> order;
  int rows = 0;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#' || line.rfind("session", 0) == 0) continue;
    std::vector<std::string> c;
    std::stringstream ls(line);
    for (std::string cell; std::getline(ls, cell, ',');) c.push_back(cell);
    ASSERT_EQ(c.size(), 9u) << line;
    const auto key = std::make_pair(c[0], std::stoi(c[1]));
    if (!sums.count(key)) order.push_back(key);
    Sum& s = sums[key];
    s.attitude = c[2] + "," + c[3] + "," + c[4];
    s.readings.push_back({std::stod(c[5]), std::stod(c[6]), std::stod(c[7])});
    ++rows;
  }
  EXPECT_EQ(rows, 2 * 18 * 25);
  std::string means =
      "session,pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT,num_samples,spread_nT\n";
  for (const auto& key : order) {
    const Sum& s = sums[key];
    double mean[3] = {0, 0, 0};
    for (const auto& r : s.readings)
      for (int k = 0; k < 3; ++k) mean[k] += r[k] / double(s.readings.size());
    double ss = 0;
    for (const auto& r : s.readings)
      for (int k = 0; k < 3; ++k) ss += (r[k] - mean[k]) * (r[k] - mean[k]);
    char buf[256];
    std::snprintf(buf, sizeof buf, "%s,%d,%s,%.9f,%.9f,%.9f,%zu,%.9f\n", key.first.c_str(),
                  key.second, s.attitude.c_str(), mean[0], mean[1], mean[2], s.readings.size(),
                  std::sqrt(ss / (3.0 * double(s.readings.size() - 1))));
    means += buf;
  }
  const auto mean_csv = file("means.csv", means);
  for (const std::string method : {"ellipsoid", "vector"}) {
    const ProcessRun a =
        run(ctl() + " fit --json --method " + method + " --session with_iron " + raw.string());
    const ProcessRun b =
        run(ctl() + " fit --json --method " + method + " --session with_iron " + mean_csv.string());
    ASSERT_EQ(a.status, 0) << a.err;
    ASSERT_EQ(b.status, 0) << b.err;
    const auto ja = nlohmann::json::parse(a.out), jb = nlohmann::json::parse(b.out);
    EXPECT_EQ(ja["poses"], 18);
    EXPECT_EQ(ja["samples"], 18 * 25);
    EXPECT_EQ(ja["samples"], jb["samples"]);
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(double(ja["offset_nT"][k]), double(jb["offset_nT"][k]), 1e-5) << method;
      EXPECT_NEAR(double(ja["sd"]["offset_nT"][k]), double(jb["sd"]["offset_nT"][k]), 1e-6);
    }
    EXPECT_NEAR(double(ja["noise_nT"]), double(jb["noise_nT"]), 1e-6) << method;
  }
}

TEST_F(CliFit, MixedPhasesOrOnePoseAtTwoAttitudesAreInputErrorsThatSayWhich) {
  std::string text = "phase,pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n";
  for (int i = 0; i < 12; ++i)
    text += std::string(i < 9 ? "calibration," : "validation,") + std::to_string(i % 9) + "," +
            std::to_string(i * 30) + ",20,0,20000,1000,40000\n";
  const auto phases = file("phases.csv", text);
  ProcessRun r = run(ctl() + " fit " + phases.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("more than one phase"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--select phase=calibration"), std::string::npos) << r.err;
  const auto moved = file("moved.csv",
                          "pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT\n"
                          "3,10,20,0,20000,1000,40000\n"
                          "3,10,20,0,20001,1000,40000\n"
                          "3,40,20,0,20000,1000,40000\n");
  r = run(ctl() + " fit " + moved.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("moved.csv:4: pose 3"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("line 2"), std::string::npos) << r.err;
}

// A result outside the sanity bounds is printed, but a script sees exit 4 and the reason.
TEST_F(CliFit, AResultOutsideTheSanityBoundsExitsFourWithTheReason) {
  const auto csv = dir_ / "data.csv";
  ASSERT_EQ(std::system((sim() + " generate --seed 5 > " + csv.string()).c_str()), 0);
  ProcessRun r =
      run(ctl() + " fit --json --session without_iron --site-field-nT 46520 " + csv.string());
  ASSERT_EQ(r.status, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["summary"]["usable"], true);
  EXPECT_EQ(j["summary"]["termination"], "converged");
  // The same site named in µT by mistake: the fitted field is 1000× the site's.
  r = run(ctl() + " fit --json --session without_iron --site-field-nT 46.52 " + csv.string());
  EXPECT_EQ(r.status, 4) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["summary"]["usable"], false);
  bool coded = false;
  for (const auto& w : j["warnings"]) coded = coded || w["code"] == "field_out_of_range";
  EXPECT_TRUE(coded) << r.out;
  EXPECT_NE(r.err.find("not usable: the fitted total field"), std::string::npos) << r.err;
}

// `magrigctl plan` as a script sees it: the ordered plan beside paper-18 and the generated
// set, each with its predicted sd and session time, consistent with the options given.
TEST_F(CliFit, PlanBeatsPaper18AndAddsUpItsSessionTime) {
  const auto r =
      run(ctl() + " plan --json --settle-s 2 --samples 20 --discard 5 --sample-rate-hz 25");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  const auto& plan = j.at("plan");
  ASSERT_EQ(plan.at("attitudes").size(), 18u);
  nlohmann::json paper;
  for (const auto& c : j.at("compare"))
    if (c.at("name") == "paper-18") paper = c;
  ASSERT_FALSE(paper.is_null()) << r.out;
  const auto sd = plan.at("sd_per_nT_noise").at("offset_nT");
  const auto sd_paper = paper.at("sd_per_nT_noise").at("offset_nT");
  const double target[3] = {45, 22, 65};  // issue 12
  for (int k = 0; k < 3; ++k)
    EXPECT_GE(sd_paper[k].get<double>() / sd[k].get<double>(), target[k]) << "axis " << k;
  for (const nlohmann::json* s : {&plan, static_cast<const nlohmann::json*>(&paper)}) {
    const nlohmann::json& t = s->at("session_time_s");
    EXPECT_NEAR(t.at("settle").get<double>(), 18 * 2.0, 1e-9);
    EXPECT_NEAR(t.at("readings").get<double>(), 18 * 25 / 25.0, 1e-9);
    EXPECT_NEAR(t.at("total").get<double>(),
                t.at("moves").get<double>() + t.at("in_position").get<double>() +
                    t.at("settle").get<double>() + t.at("readings").get<double>(),
                1e-9);
    EXPECT_LE(s->at("travel_s").get<double>(), s->at("travel_as_given_s").get<double>());
    EXPECT_LE(s->at("travel_lower_bound_s").get<double>(), s->at("travel_s").get<double>());
    EXPECT_TRUE(s->at("order_exact").get<bool>());
  }
  // A two-axis table: roll stays at 0.
  const auto two = run(ctl() + " plan --json --roll 0:0 --count 12");
  ASSERT_EQ(two.status, 0) << two.err;
  const auto two_axis = nlohmann::json::parse(two.out);  // alive for the loop below
  for (const auto& a : two_axis.at("plan").at("attitudes"))
    EXPECT_EQ(a.at(2).get<double>(), 0.0);  // [yaw, pitch, roll]
  // And the table a person reads names the schedules.
  const auto text = run(ctl() + " plan");
  ASSERT_EQ(text.status, 0) << text.err;
  EXPECT_NE(text.out.find("paper-18"), std::string::npos);
  EXPECT_NE(text.out.find("generated 18"), std::string::npos);
}

TEST_F(CliFit, PlanRefusesWhatCannotBePlanned) {
  const auto level = run(ctl() + " plan --pitch 0:0 --roll 0:0");
  EXPECT_EQ(level.status, 3);
  EXPECT_TRUE(level.out.empty());
  EXPECT_NE(level.err.find("widen pitch or roll"), std::string::npos) << level.err;
  for (const char* bad : {"--pitch x", "--pitch 10:-10", "--count 5", "--model paper",
                          "--criterion e", "--rate-deg-s 0"}) {
    const auto r = run(ctl() + " plan " + bad);
    EXPECT_EQ(r.status, 2) << bad << ": " << r.err;
    EXPECT_TRUE(r.out.empty()) << bad;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << bad << ": " << r.err;
  }
}

// A user's round trip: fit offline, export the calibration, apply it to the readings. The
// corrected field is computed here again from the fit's own JSON (W·(raw − b)); with the
// truth's sensor the corrected readings lie on a sphere of the fitted radius.
TEST_F(CliFit, CalibrationExportedAndAppliedCorrectsTheReadingsItWasFittedOn) {
  const auto csv = dir_ / "data.csv";
  ASSERT_EQ(std::system((sim() + " generate --seed 5 --readings 4 > " + csv.string()).c_str()), 0);
  const ProcessRun fit =
      run(ctl() + " fit --json --method vector --session with_iron " + csv.string());
  ASSERT_EQ(fit.status, 0) << fit.err;
  const auto fit_json = file("fit.json", fit.out);
  const auto f = nlohmann::json::parse(fit.out);
  const auto cal = dir_ / "cal.json";
  const ProcessRun exp = run(ctl() + " calibration --fit " + fit_json.string() +
                             " --format json --units uT -o " + cal.string());
  ASSERT_EQ(exp.status, 0) << exp.err;
  EXPECT_TRUE(exp.out.empty());
  EXPECT_EQ(nlohmann::json::parse(read(cal))["unit"], "uT");
  // The firmware forms of a vector fit say what they drop.
  const ProcessRun ap =
      run(ctl() + " calibration --fit " + fit_json.string() + " --format ardupilot");
  ASSERT_EQ(ap.status, 0) << ap.err;
  EXPECT_NE(ap.out.find("COMPASS_OFS_X "), std::string::npos);
  EXPECT_NE(ap.err.find("note: ArduPilot holds a symmetric matrix"), std::string::npos) << ap.err;

  const ProcessRun applied = run(ctl() + " apply " + cal.string() + " " + csv.string());
  ASSERT_EQ(applied.status, 0) << applied.err;
  std::istringstream in(applied.out);
  std::string line;
  std::vector<std::string> header;
  int rows = 0;
  double worst_nT = 0;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> cells;
    std::stringstream ss(line);
    for (std::string c; std::getline(ss, c, ',');) cells.push_back(c);
    if (header.empty()) {
      header = cells;
      ASSERT_EQ(header.back(), "corrected_total_nT");
      continue;
    }
    auto col = [&](const std::string& name) {
      const auto at = std::find(header.begin(), header.end(), name) - header.begin();
      return std::stod(cells.at(at));
    };
    if (cells[0] != "with_iron") continue;
    ++rows;
    double d[3], want[3];
    const char* raw[3] = {"bx_nT", "by_nT", "bz_nT"};
    for (int k = 0; k < 3; ++k) d[k] = col(raw[k]) - double(f["offset_nT"][k]);
    double total = 0;
    for (int i = 0; i < 3; ++i) {
      want[i] = 0;
      for (int k = 0; k < 3; ++k) want[i] += double(f["matrix"][i][k]) * d[k];
      total += want[i] * want[i];
    }
    const char* corrected[3] = {"corrected_bx_nT", "corrected_by_nT", "corrected_bz_nT"};
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(col(corrected[i]), want[i], 2e-3);
    EXPECT_NEAR(col("corrected_total_nT"), std::sqrt(total), 2e-3);
    worst_nT = std::max(worst_nT, std::abs(col("corrected_total_nT") - double(f["field_nT"])));
  }
  EXPECT_EQ(rows, 18);
  EXPECT_LT(worst_nT, 5.0);  // 4 readings of 1 nT noise per pose: the sphere within a few nT
}

TEST_F(CliFit, CalibrationAndApplyRefuseBadInputAndLeaveAnEarlierOutputAlone) {
  const auto fit = file("fit.json", R"({"offset_nT":[1,2,3],"matrix":[[1,0,0],[0,1,0],[0,0,1]],)"
                                    R"("field_nT":47000,"field_convention":"det1"})");
  const auto kept = file("kept.h", "an earlier export\n");
  struct Case {
    std::string args, expect;
    int status;
  };
  for (const Case& c : {
           Case{"calibration --fit " + fit.string() + " --format firmware", "--format firmware", 2},
           Case{"calibration --fit " + fit.string() + " --format ardupilot --units nT -o " +
                    kept.string(),
                "ardupilot is in mG", 2},
           Case{"calibration --fit " + fit.string() + " --format c-header --name 1x -o " +
                    kept.string(),
                "not a C identifier", 2},
           Case{"calibration --fit " + fit.string() + " 4", "not both", 2},
           Case{"calibration", "give a JOB or --fit", 2},
           Case{"calibration --fit /nonexistent.json", "cannot open", 2},
           Case{"apply " + fit.string() + " /work/none.csv", "cannot open", 2},
           Case{"apply " + fit.string() + " " + std::string(MAGRIG_SOURCE_DIR) +
                    "/tests/data/paper-tables.csv -o " + kept.string(),
                "needs the readings as vectors", 2},
           Case{"apply " + kept.string() + " x.csv", "not JSON", 2},
       }) {
    const ProcessRun r = run(ctl() + " " + c.args);
    EXPECT_EQ(r.status, c.status) << c.args << ": " << r.err;
    EXPECT_NE(r.err.find(c.expect), std::string::npos) << c.args << ": " << r.err;
  }
  EXPECT_EQ(read(kept), "an earlier export\n");
  EXPECT_FALSE(fs::exists(kept.string() + ".partial"));
}

// EXPORT's CSV of a job of several sensors holds every sensor's rows under the same pose
// numbers: fitting them together would mix sensors with errors of their own, so it is refused
// naming them; `--sensor` fits one, exactly as its rows alone.
TEST_F(CliFit, RowsOfSeveralSensorsAreRefusedUntilOneIsChosenAndThenFitAsItsOwnRowsAlone) {
  auto sensor_rows = [&](int seed, const std::string& sensor, bool header) {
    const ProcessRun g = run(sim() + " generate --raw --readings 4 --schedule paper-18 --seed " +
                             std::to_string(seed));
    EXPECT_EQ(g.status, 0) << g.err;
    std::stringstream in(g.out);
    std::string line, out;
    bool seen_header = false;
    while (std::getline(in, line)) {
      if (line.empty() || line[0] == '#') continue;
      if (!seen_header) {
        seen_header = true;
        if (header) out += line + ",sensor\n";
        continue;
      }
      out += line + "," + sensor + "\n";
    }
    return out;
  };
  const std::string tail = sensor_rows(12, "tail", true);
  const auto both =
      file("both.csv", sensor_rows(11, "nose", true) + tail.substr(tail.find('\n') + 1));
  const auto alone = file("tail.csv", tail);
  ProcessRun r = run(ctl() + " fit --json --session without_iron " + both.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_TRUE(r.out.empty());
  EXPECT_NE(r.err.find("more than one sensor (at least nose and tail"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--sensor ID"), std::string::npos) << r.err;
  r = run(ctl() + " fit --json --session without_iron --sensor tail " + both.string());
  ASSERT_EQ(r.status, 0) << r.err;
  const ProcessRun own = run(ctl() + " fit --json --session without_iron " + alone.string());
  ASSERT_EQ(own.status, 0) << own.err;
  const auto chosen = nlohmann::json::parse(r.out), single = nlohmann::json::parse(own.out);
  EXPECT_EQ(chosen["poses"], 18);
  EXPECT_EQ(chosen["samples"], single["samples"]);
  for (int k = 0; k < 3; ++k)
    EXPECT_DOUBLE_EQ(chosen["offset_nT"][k].get<double>(), single["offset_nT"][k].get<double>());
  r = run(ctl() + " fit --sensor nobody --session without_iron " + both.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("no rows match the selection"), std::string::npos) << r.err;
  const ProcessRun g = run(sim() + " generate --seed 13 --schedule paper-18");
  const auto no_column = file("none.csv", g.out);
  r = run(ctl() + " fit --sensor tail --session without_iron " + no_column.string());
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--sensor: the file has no sensor column"), std::string::npos) << r.err;
}
