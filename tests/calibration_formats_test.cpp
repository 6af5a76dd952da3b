// Each export applied the way its consumer applies it, with the consumer's formula written here
// from the consumer's own source (ArduPilot's AP_Compass_Backend::correct_field, PX4's
// calibration::Magnetometer::Correct, MATLAB magcal's C = (D − b)·A, a C compiler, PyYAML), not
// from ours: on readings the calibration never saw, the corrected field agrees with magrig's
// corrected = W·(raw − b).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <regex>
#include <sstream>

#include "calib/polar.hpp"
#include "protocol/calibration_formats.hpp"
#include "protocol/fit_json.hpp"
#include "sim/physics.hpp"

namespace fs = std::filesystem;
using magrig::Mat3;
using magrig::Vec3;
using namespace magrig::protocol;

namespace {

// An ellipsoid fit's W (symmetric, scale errors of a few %, cross terms) and a vector fit's
// (the same turned 2° about a tilted axis: the sensor's misalignment).
Mat3 symmetric_w() {
  Mat3 w;
  w << 1.031, 0.012, -0.021, 0.012, 0.962, 0.008, -0.021, 0.008, 1.004;
  return w;
}
Mat3 rotation_2deg() {
  return Eigen::AngleAxisd(2.0 * M_PI / 180, Vec3(0.3, -0.5, 0.8).normalized()).toRotationMatrix();
}

CalibrationForExport calibration(const Mat3& w) {
  CalibrationForExport c;
  c.offset_nT = Vec3(-264.7, 1322.5, -894.1);
  c.matrix = w;
  c.field_nT = 47245.99;
  c.field_convention = "det1";
  c.method = "ellipsoid";
  c.offset_sd_nT = Vec3(0.22, 0.23, 0.64);
  c.residual_rms_nT = 0.33;
  c.source = "test";
  return c;
}

// Raw readings as a sensor with this calibration's inverse gives them: a 47 000 nT field in
// random directions, distorted and offset.
std::vector<Vec3> raw_readings(const CalibrationForExport& c, int n = 40) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> g;
  std::vector<Vec3> out;
  for (int i = 0; i < n; ++i) {
    const Vec3 truth = magrig::sim::draw_xyz([&] { return g(rng); }).normalized() * 47000;
    out.push_back(c.matrix.inverse() * truth + c.offset_nT);
  }
  return out;
}

std::string exported(const CalibrationForExport& c, CalibrationFormat f,
                     std::optional<FieldUnit> unit = std::nullopt,
                     std::vector<std::string>* notes = nullptr) {
  ExportOptions o;
  o.format = f;
  o.unit = unit;
  auto e = export_calibration(c, o);
  EXPECT_TRUE(e.ok()) << (e.ok() ? "" : e.error().message);
  if (!e.ok()) return {};
  if (notes) *notes = e->notes;
  return e->text;
}

// ArduPilot's parameter file: NAME VALUE lines, # comments.
std::map<std::string, double> parameters(const std::string& text, bool qgc) {
  std::map<std::string, double> p;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream f(line);
    std::string name;
    double value;
    int vehicle, component, type;
    if (qgc) {
      f >> vehicle >> component >> name >> value >> type;
      // MAV_PARAM_TYPE_REAL32 (9): the calibration's floats; INT32 (6): the rotation preset.
      EXPECT_EQ(type, name.ends_with("_ROT") ? 6 : 9) << line;
    } else {
      f >> name >> value;
    }
    EXPECT_FALSE(f.fail()) << line;
    p[name] = value;
  }
  return p;
}

// AP_Compass_Backend::correct_field, milligauss: mag += offsets; mag *= scale_factor (when
// valid); mag = mat · mag with mat symmetric from diagonals and offdiagonals.
Vec3 ardupilot_correct(std::map<std::string, double> p, const Vec3& raw_mG) {
  Vec3 mag = raw_mG + Vec3(p.at("COMPASS_OFS_X"), p.at("COMPASS_OFS_Y"), p.at("COMPASS_OFS_Z"));
  mag *= p.at("COMPASS_SCALE");
  Mat3 mat;
  mat << p.at("COMPASS_DIA_X"), p.at("COMPASS_ODI_X"), p.at("COMPASS_ODI_Y"),  //
      p.at("COMPASS_ODI_X"), p.at("COMPASS_DIA_Y"), p.at("COMPASS_ODI_Z"),     //
      p.at("COMPASS_ODI_Y"), p.at("COMPASS_ODI_Z"), p.at("COMPASS_DIA_Z");
  return mat * mag;
}

// calibration::Magnetometer::Correct, gauss: _scale · (data − _offset), _scale symmetric from
// SCALE (diagonal) and ODIAG (01, 02, 12).
Vec3 px4_correct(std::map<std::string, double> p, const Vec3& raw_G) {
  const Vec3 off(p.at("CAL_MAG0_XOFF"), p.at("CAL_MAG0_YOFF"), p.at("CAL_MAG0_ZOFF"));
  Mat3 s;
  s << p.at("CAL_MAG0_XSCALE"), p.at("CAL_MAG0_XODIAG"), p.at("CAL_MAG0_YODIAG"),  //
      p.at("CAL_MAG0_XODIAG"), p.at("CAL_MAG0_YSCALE"), p.at("CAL_MAG0_ZODIAG"),   //
      p.at("CAL_MAG0_YODIAG"), p.at("CAL_MAG0_ZODIAG"), p.at("CAL_MAG0_ZSCALE");
  return s * (raw_G - off);
}

// A float holds 7 significant digits: the exports that firmware reads as floats agree to that.
constexpr double kFloatRel = 3e-7;

double angle_deg(const Vec3& a, const Vec3& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) * 180 / M_PI;
}

struct Run {
  int status;
  std::string out;
};
Run run(const std::string& command) {
  std::string out;
  FILE* p = ::popen(command.c_str(), "r");
  if (!p) return {-1, ""};
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  const int rc = ::pclose(p);
  return {WIFEXITED(rc) ? WEXITSTATUS(rc) : -1, out};
}

class ExportDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("magrig-export-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path write(const std::string& name, const std::string& text) {
    std::ofstream(dir_ / name) << text;
    return dir_ / name;
  }
  fs::path dir_;
};

}  // namespace

TEST(CalibrationExport, ArduPilotAddsItsOffsetsInMilligaussAndRecoversTheCorrectedField) {
  const auto c = calibration(symmetric_w());
  const auto text = exported(c, CalibrationFormat::ardupilot);
  const auto p = parameters(text, false);
  EXPECT_EQ(p.size(), 10u) << text;
  // ArduPilot adds COMPASS_OFS: the sign is magrig's turned, in mG (100 nT).
  EXPECT_NEAR(p.at("COMPASS_OFS_Y"), -13.225, 1e-6);
  for (const Vec3& raw : raw_readings(c)) {
    const Vec3 want_mG = c.matrix * (raw - c.offset_nT) / 100;
    const Vec3 got = ardupilot_correct(p, raw / 100);
    EXPECT_LT((got - want_mG).norm(), kFloatRel * want_mG.norm()) << got.transpose();
  }
}

TEST(CalibrationExport, Px4SubtractsItsOffsetsInGaussAndRecoversTheCorrectedField) {
  const auto c = calibration(symmetric_w());
  const auto p = parameters(exported(c, CalibrationFormat::px4), true);
  EXPECT_EQ(p.size(), 9u);
  EXPECT_NEAR(p.at("CAL_MAG0_YOFF"), 0.013225, 1e-9);  // subtracted: magrig's sign, in gauss
  for (const Vec3& raw : raw_readings(c)) {
    const Vec3 want_G = c.matrix * (raw - c.offset_nT) / 1e5;
    const Vec3 got = px4_correct(p, raw / 1e5);
    EXPECT_LT((got - want_G).norm(), kFloatRel * want_G.norm());
  }
}

TEST(CalibrationExport, TheFirmwareFormsDropAVectorFitsRotationAndSaySo) {
  // A vector fit's W holds the misalignment; ArduPilot and PX4 hold a symmetric matrix. The
  // corrected magnitude is kept, the corrected vector turns by the misalignment, and a note
  // names the angle.
  const auto c = calibration(rotation_2deg() * symmetric_w());
  for (auto f : {CalibrationFormat::ardupilot, CalibrationFormat::px4}) {
    std::vector<std::string> notes;
    const auto text = exported(c, f, std::nullopt, &notes);
    ASSERT_EQ(notes.size(), 1u) << to_string(f);
    EXPECT_NE(notes[0].find("rotation of 2.00°"), std::string::npos) << notes[0];
    const auto p = parameters(text, f == CalibrationFormat::px4);
    double most_deg = 0;
    for (const Vec3& raw : raw_readings(c, 10)) {
      const Vec3 want = c.matrix * (raw - c.offset_nT);
      const Vec3 got = f == CalibrationFormat::px4 ? px4_correct(p, raw / 1e5) * 1e5
                                                   : ardupilot_correct(p, raw / 100) * 100;
      EXPECT_NEAR(got.norm(), want.norm(), kFloatRel * want.norm());
      EXPECT_LE(angle_deg(got, want), 2.0 + 1e-3);
      most_deg = std::max(most_deg, angle_deg(got, want));
    }
    EXPECT_GT(most_deg, 1.0);  // the vectors are turned: the rotation is gone
  }
  // The symmetric W of an ellipsoid fit loses nothing and gets no note.
  std::vector<std::string> notes;
  exported(calibration(symmetric_w()), CalibrationFormat::ardupilot, std::nullopt, &notes);
  EXPECT_TRUE(notes.empty());
}

TEST(CalibrationExport, PolarDecompositionRecoversTheRotationAndTheSymmetricFactor) {
  const Mat3 s = symmetric_w(), q = rotation_2deg();
  const auto p = magrig::polar_decomposition(q * s);
  ASSERT_TRUE(p);
  EXPECT_LT((p->symmetric - s).norm(), 1e-12);
  EXPECT_LT((p->rotation - q).norm(), 1e-12);
  EXPECT_NEAR(p->rotation_deg, 2.0, 1e-9);
  Mat3 reflect = Mat3::Identity();
  reflect(2, 2) = -1;
  EXPECT_FALSE(magrig::polar_decomposition(reflect * s));  // no rotation makes a reflection
  ExportOptions o;
  o.format = CalibrationFormat::ardupilot;
  auto e = export_calibration(calibration(reflect * s), o);
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.error().code, magrig::Errc::unsupported);
  EXPECT_NE(e.error().message.find("positive determinant"), std::string::npos);
}

TEST_F(ExportDir, TheCHeaderCompilesAsC99AndItsApplyRecoversTheCorrectedField) {
  const auto c = calibration(rotation_2deg() * symmetric_w());
  ExportOptions o;
  o.format = CalibrationFormat::c_header;
  o.unit = FieldUnit::uT;
  o.c_prefix = "probe7_cal";
  auto header = export_calibration(c, o);
  ASSERT_TRUE(header.ok());
  write("probe7_cal.h", header->text);
  const auto raw = raw_readings(c, 12);
  std::string main =
      "#include <stdio.h>\n#include \"probe7_cal.h\"\n#include \"probe7_cal.h\"\n"
      "int main(void) {\n  static const float raw[][3] = {\n";
  for (const Vec3& r : raw) {
    char b[160];
    std::snprintf(b, sizeof b, "    {%.9gf, %.9gf, %.9gf},\n", r[0] / 1e3, r[1] / 1e3, r[2] / 1e3);
    main += b;
  }
  main +=
      "  };\n  size_t i;\n  float out[3];\n  printf(\"%s\\n\", PROBE7_CAL_UNIT);\n"
      "  for (i = 0; i < sizeof raw / sizeof raw[0]; ++i) {\n"
      "    probe7_cal_apply(raw[i], out);\n"
      "    printf(\"%.9g %.9g %.9g\\n\", out[0], out[1], out[2]);\n  }\n  return 0;\n}\n";
  write("main.c", main);
  // Twice included, strict C99, every warning an error: the header as firmware builds it.
  const auto built =
      run(std::string(MAGRIG_CXX) + " -x c -std=c99 -pedantic -Wall -Wextra -Werror " +
          (dir_ / "main.c").string() + " -o " + (dir_ / "main").string() + " 2>&1");
  ASSERT_EQ(built.status, 0) << built.out;
  const auto ran = run((dir_ / "main").string());
  ASSERT_EQ(ran.status, 0);
  std::istringstream in(ran.out);
  std::string unit;
  in >> unit;
  EXPECT_EQ(unit, "uT");
  for (const Vec3& r : raw) {
    Vec3 got;
    in >> got[0] >> got[1] >> got[2];
    ASSERT_FALSE(in.fail());
    const Vec3 want = c.matrix * (r - c.offset_nT) / 1e3;
    EXPECT_LT((got - want).norm(), 1e-6 * want.norm()) << got.transpose();  // float arithmetic
  }
}

TEST(CalibrationExport, MatlabsMagcalConventionTakesReadingsAsRows) {
  const auto c = calibration(rotation_2deg() * symmetric_w());
  const auto text = exported(c, CalibrationFormat::matlab, FieldUnit::uT);
  // A = [a b c; d e f; g h i]; b = [x y z];  as MATLAB reads them.
  auto numbers = [&](const std::string& name) {
    std::smatch m;
    EXPECT_TRUE(std::regex_search(text, m, std::regex("\n" + name + " = \\[([^\\]]*)\\];")))
        << text;
    std::string body = m[1];
    for (auto& ch : body)
      if (ch == ';') ch = ' ';
    std::istringstream in(body);
    std::vector<double> v;
    double x;
    while (in >> x) v.push_back(x);
    return v;
  };
  const auto a = numbers("A"), b = numbers("b");
  ASSERT_EQ(a.size(), 9u);
  ASSERT_EQ(b.size(), 3u);
  Eigen::Matrix<double, 3, 3, Eigen::RowMajor> A(a.data());
  const Eigen::RowVector3d B(b[0], b[1], b[2]);
  for (const Vec3& r : raw_readings(c)) {
    const Eigen::RowVector3d D = r.transpose() / 1e3;
    const Eigen::RowVector3d C = (D - B) * A;  // magcal: C = (D - b) * A
    const Vec3 want = c.matrix * (r - c.offset_nT) / 1e3;
    EXPECT_LT((C.transpose() - want).norm(), 1e-12 * want.norm());
  }
}

TEST_F(ExportDir, YamlReadByPyYamlRecoversTheCorrectedFieldInItsUnit) {
  const auto c = calibration(rotation_2deg() * symmetric_w());
  const auto raw = raw_readings(c, 8);
  for (auto unit : {FieldUnit::nT, FieldUnit::uT, FieldUnit::mG, FieldUnit::G}) {
    const auto file = write("cal.yaml", exported(c, CalibrationFormat::yaml, unit));
    // PyYAML (YAML 1.1) reads "1e-05" as a string: the export writes every number with a point.
    std::string py =
        "import sys, yaml\n"
        "d = yaml.safe_load(open(sys.argv[1]))\n"
        "u = d['unit']; b = d['offset_' + u]; m = d['matrix']\n"
        "assert all(isinstance(x, float) for row in m for x in row), m\n"
        "for line in sys.stdin:\n"
        "    r = [float(x) for x in line.split()]\n"
        "    d3 = [r[k] - b[k] for k in range(3)]\n"
        "    print(u, *[repr(sum(m[i][j] * d3[j] for j in range(3))) for i in range(3)])\n";
    write("apply.py", py);
    std::string input;
    const double s = nT_per(unit);
    for (const Vec3& r : raw) {
      char line[160];
      std::snprintf(line, sizeof line, "%.17g %.17g %.17g\n", r[0] / s, r[1] / s, r[2] / s);
      input += line;
    }
    write("raw.txt", input);
    const auto ran = run("python3 " + (dir_ / "apply.py").string() + " " + file.string() + " < " +
                         (dir_ / "raw.txt").string() + " 2>&1");
    ASSERT_EQ(ran.status, 0) << ran.out;
    std::istringstream out(ran.out);
    for (const Vec3& r : raw) {
      std::string u;
      Vec3 got;
      out >> u >> got[0] >> got[1] >> got[2];
      ASSERT_FALSE(out.fail()) << ran.out;
      EXPECT_EQ(u, to_string(unit));
      const Vec3 want = c.matrix * (r - c.offset_nT) / s;
      EXPECT_LT((got - want).norm(), 1e-12 * want.norm()) << to_string(unit);
    }
  }
}

TEST(CalibrationExport, JsonRoundTripsInEveryUnitAndReadsTheApiCalibrationObject) {
  const auto c = calibration(rotation_2deg() * symmetric_w());
  for (auto unit : {FieldUnit::nT, FieldUnit::uT, FieldUnit::mG, FieldUnit::G}) {
    const auto j = nlohmann::json::parse(exported(c, CalibrationFormat::json, unit));
    EXPECT_EQ(j["unit"], to_string(unit));
    EXPECT_NEAR(double(j["offset_" + std::string(to_string(unit))][1]), 1322.5 / nT_per(unit),
                1e-12 * 1322.5 / nT_per(unit));
    auto back = calibration_from_json(j, "export.json");
    ASSERT_TRUE(back.ok()) << back.error().message;
    EXPECT_LT((back->offset_nT - c.offset_nT).norm(), 1e-9);
    EXPECT_EQ(back->matrix, c.matrix);
    EXPECT_NEAR(back->field_nT, c.field_nT, 1e-9);
    ASSERT_TRUE(back->offset_sd_nT);
    EXPECT_LT((*back->offset_sd_nT - *c.offset_sd_nT).norm(), 1e-12);
  }
  // The calibration object of docs/api.md, as `magrigctl fit --json` prints it.
  const nlohmann::json api = {
      {"method", "ellipsoid"},
      {"offset_nT", {1, 2, 3}},
      {"matrix", {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}},
      {"field_nT", 47000},
      {"field_convention", "det1"},
      {"sd", {{"available", true}, {"offset_nT", {0.1, 0.2, 0.3}}}},
      {"warnings", {{{"code", "outliers_rejected"}, {"message", "…"}}, "an old plain string"}}};
  auto a = calibration_from_json(api, "fit.json");
  ASSERT_TRUE(a.ok()) << a.error().message;
  EXPECT_EQ(a->offset_nT, Vec3(1, 2, 3));
  EXPECT_EQ(a->warnings, (std::vector<std::string>{"outliers_rejected", "note"}));
}

TEST(CalibrationExport, BadInputSaysWhatAndWhere) {
  struct Case {
    nlohmann::json j;
    std::string expect;
  } cases[] = {
      {nlohmann::json::array(), "not a JSON object"},
      {{{"offset_nT", {1, 2, 3}}, {"field_nT", 1}}, "`matrix`"},
      {{{"offset_nT", {1, 2}}, {"matrix", {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}}, {"field_nT", 1}},
       "`offset_nT` must be an array of 3"},
      {{{"offset_nT", {1, 2, 3}}, {"matrix", {{1, 0, 0}, {0, "x", 0}, {0, 0, 1}}}, {"field_nT", 1}},
       "`matrix`[1][1] is not a number"},
      {{{"offset_nT", {1, 2, 3}}, {"matrix", {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}}},
       "no number `field_nT`"},
      {{{"format", "magrig-calibration"}, {"version", 2}}, "version 2"},
      {{{"format", "magrig-calibration"}, {"version", 1}, {"unit", "T"}}, "`unit` \"T\""},
      {{{"format", "something-else"}}, "not a magrig calibration"},
  };
  for (const auto& k : cases) {
    auto c = calibration_from_json(k.j, "cal.json");
    ASSERT_FALSE(c.ok()) << k.j.dump();
    EXPECT_EQ(c.error().code, magrig::Errc::bad_input);
    EXPECT_NE(c.error().message.find("cal.json"), std::string::npos) << c.error().message;
    EXPECT_NE(c.error().message.find(k.expect), std::string::npos) << c.error().message;
  }
  const auto c = calibration(symmetric_w());
  ExportOptions o;
  o.format = CalibrationFormat::ardupilot;
  o.unit = FieldUnit::nT;
  auto e = export_calibration(c, o);
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.error().message.find("ardupilot is in mG"), std::string::npos) << e.error().message;
  o.unit.reset();
  o.instance = 4;
  e = export_calibration(c, o);
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.error().message.find("compasses are 1–3"), std::string::npos);
  o = {};
  o.format = CalibrationFormat::c_header;
  o.c_prefix = "2bad-name";
  e = export_calibration(c, o);
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.error().message.find("not a C identifier"), std::string::npos);
}

TEST(CalibrationExport, SecondCompassInstancesNameTheirOwnParameters) {
  const auto c = calibration(symmetric_w());
  ExportOptions o;
  o.format = CalibrationFormat::ardupilot;
  o.instance = 2;
  auto e = export_calibration(c, o);
  ASSERT_TRUE(e.ok());
  const auto p = parameters(e->text, false);
  for (const char* name : {"COMPASS_OFS2_X", "COMPASS_DIA2_Z", "COMPASS_ODI2_Y", "COMPASS_SCALE2"})
    EXPECT_TRUE(p.count(name)) << name << "\n" << e->text;
  o.format = CalibrationFormat::px4;
  o.instance = 3;
  e = export_calibration(c, o);
  ASSERT_TRUE(e.ok());
  EXPECT_TRUE(parameters(e->text, true).count("CAL_MAG3_ZODIAG"));
}

// A vector fit's mounting goes out as the firmware's own rotation parameter for the instance
// named — the preset nearest the measured mounting — with the angle left stated, never a
// silent snap: a sensor turned 30° in yaw is COMPASS_ORIENT2 1 / CAL_MAG1_ROT 1 (YAW_45) with
// 15° left, noted; one turned 90° is YAW_90 with nothing to note; other fits write none.
TEST(CalibrationExport, AVectorFitsMountingIsTheNearestPresetsParameterWithTheAngleLeft) {
  for (const double yaw_deg : {30.0, 90.0}) {
    SCOPED_TRACE(yaw_deg);
    magrig::Calibration fit;
    fit.method = magrig::Method::vector;
    fit.matrix = symmetric_w();
    fit.offset_nT = Vec3(-264.7, 1322.5, -894.1);
    fit.field_nT = 47245.99;
    magrig::VectorSolution v;
    // v_sensor = Q·v_table for a sensor turned yaw_deg about z: Q = Rz(yaw)ᵀ.
    v.mount_rotation =
        Eigen::AngleAxisd(yaw_deg * M_PI / 180, Vec3::UnitZ()).toRotationMatrix().transpose();
    v.mount_sd_deg = Vec3(0.01, 0.01, 0.01);
    fit.vector = v;
    const auto c = calibration_from_json(to_json(fit), "job 7");
    ASSERT_TRUE(c.ok()) << c.error().message;
    ExportOptions o;
    o.format = CalibrationFormat::ardupilot;
    o.instance = 2;
    auto e = export_calibration(*c, o);
    ASSERT_TRUE(e.ok());
    const auto ap = parameters(e->text, false);
    const int preset = yaw_deg == 30 ? 1 : 2;  // ROTATION_YAW_45, ROTATION_YAW_90 in both
    EXPECT_EQ(ap.at("COMPASS_ORIENT2"), preset) << e->text;
    EXPECT_EQ(ap.count("COMPASS_ORIENT"), 0u);
    const std::string left =
        yaw_deg == 30 ? "15.00° from ROTATION_YAW_45" : "0.00° from ROTATION_YAW_90";
    EXPECT_NE(e->text.find(left), std::string::npos) << e->text;
    const bool noted = std::any_of(e->notes.begin(), e->notes.end(), [](const std::string& n) {
      return n.find("COMPASS_ORIENT2 1 (ROTATION_YAW_45) is 15.00°") != std::string::npos;
    });
    EXPECT_EQ(noted, yaw_deg == 30);
    o.format = CalibrationFormat::px4;
    o.instance = 1;
    e = export_calibration(*c, o);
    ASSERT_TRUE(e.ok());
    const auto px = parameters(e->text, true);
    EXPECT_EQ(px.at("CAL_MAG1_ROT"), preset) << e->text;
    EXPECT_NE(e->text.find("1\t1\tCAL_MAG1_ROT\t" + std::to_string(preset) + "\t6\n"),
              std::string::npos)
        << "an int32 parameter";
    EXPECT_EQ(e->text.find("Keep the vehicle's own CAL_MAG1_ID and"), std::string::npos);
  }
  // An ellipsoid fit knows no mounting: no rotation parameter, the vehicle's own kept.
  ExportOptions o;
  o.format = CalibrationFormat::px4;
  auto e = export_calibration(calibration(symmetric_w()), o);
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(parameters(e->text, true).count("CAL_MAG0_ROT"), 0u);
  EXPECT_NE(e->text.find("Keep the vehicle's own CAL_MAG0_ID and CAL_MAG0_ROT"), std::string::npos);
  o.format = CalibrationFormat::ardupilot;
  e = export_calibration(calibration(symmetric_w()), o);
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(parameters(e->text, false).count("COMPASS_ORIENT"), 0u);
}

// FIT's reply lists residuals up to kMaxResidualsInReply; beyond, a summary whose quantiles are
// those of a full sort of |residual| (the reply of a 330 000-sample FIT was 8 MB).
TEST(FitReply, ManyResidualsAreSummarisedAsTheirSortedQuantiles) {
  magrig::Calibration c;
  for (int i = 0; i < 10000; ++i) c.residuals_nT.push_back(std::sin(i * 0.37) * (i % 7));
  const auto listed = magrig::protocol::fit_reply_json(c);
  EXPECT_EQ(listed["residuals_nT"].size(), 10000u);
  EXPECT_FALSE(listed.contains("residuals_summary_nT"));
  for (int i = 10000; i < 25001; ++i) c.residuals_nT.push_back(std::sin(i * 0.37) * (i % 7));
  const auto summarised = magrig::protocol::fit_reply_json(c);
  EXPECT_FALSE(summarised.contains("residuals_nT"));
  const auto& s = summarised["residuals_summary_nT"];
  std::vector<double> sorted;
  double sum_sq = 0;
  for (double r : c.residuals_nT) {
    sorted.push_back(std::abs(r));
    sum_sq += r * r;
  }
  std::sort(sorted.begin(), sorted.end());
  const std::size_t n = sorted.size();
  EXPECT_EQ(s["count"], n);
  EXPECT_DOUBLE_EQ(s["rms"].get<double>(), std::sqrt(sum_sq / n));
  EXPECT_EQ(s["p50"].get<double>(), sorted[(n + 1) / 2 - 1]);  // ceil(0.5 n) - 1
  EXPECT_EQ(s["p90"].get<double>(), sorted[static_cast<std::size_t>(std::ceil(0.9 * n)) - 1]);
  EXPECT_EQ(s["p99"].get<double>(), sorted[static_cast<std::size_t>(std::ceil(0.99 * n)) - 1]);
  EXPECT_EQ(s["max"].get<double>(), sorted.back());
  EXPECT_LT(summarised.dump().size(), 4096u);
}
