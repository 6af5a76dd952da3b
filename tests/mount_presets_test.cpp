// The autopilots' mounting presets and the nearest one to a measured mounting. The expected
// vectors are what the firmware's own rotation does to (1, 2, 3) — ArduPilot's Vector3::rotate()
// case by case, e.g. ROTATION_YAW_90 x' = −y, y' = x — not a product of our matrices.
#include "calib/mount_presets.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <set>

using namespace magrig;

namespace {
const MountPreset& preset(std::string_view name) {
  for (const auto& p : mount_presets())
    if (p.name == name) return p;
  ADD_FAILURE() << "no preset " << name;
  return mount_presets().front();
}
}  // namespace

TEST(MountPresets, EachRotatesAVectorAsTheFirmwareDoes) {
  const Vec3 v(1, 2, 3);
  const double h = std::sqrt(0.5);
  const std::vector<std::pair<std::string_view, Vec3>> expected = {
      {"NONE", {1, 2, 3}},           {"YAW_45", {h * (1 - 2), h * (1 + 2), 3}},
      {"YAW_90", {-2, 1, 3}},        {"YAW_180", {-1, -2, 3}},
      {"YAW_270", {2, -1, 3}},       {"ROLL_180", {1, -2, -3}},
      {"PITCH_180", {-1, 2, -3}},    {"ROLL_90", {1, -3, 2}},
      {"ROLL_270", {1, 3, -2}},      {"PITCH_90", {3, 2, -1}},
      {"PITCH_270", {-3, 2, 1}},     {"ROLL_180_YAW_90", {2, 1, -3}},
      {"ROLL_90_YAW_90", {3, 1, 2}}, {"PITCH_315", {h * (1 - 3), 2, h * (1 + 3)}},
  };
  for (const auto& [name, want] : expected)
    EXPECT_LT((preset_rotation(preset(name)) * v - want).norm(), 1e-12) << name;
}

// Some entries are the same rotation under two names: two pairs in both firmwares (ArduPilot's
// rotations.h says so of PITCH_180_YAW_90), three more in PX4's entries from 41. The nearest is
// then the lower number. No others coincide.
TEST(MountPresets, EachIsARotationFoundAtNoAngleAndOnlyTheKnownPairsCoincide) {
  using Pairs = std::set<std::pair<std::string_view, std::string_view>>;
  const Pairs both = {{"ROLL_180_YAW_90", "PITCH_180_YAW_270"},
                      {"ROLL_180_YAW_270", "PITCH_180_YAW_90"}};
  Pairs px4 = both;
  px4.insert({{"ROLL_90_PITCH_180", "ROLL_270_YAW_180"},
              {"ROLL_90_PITCH_180_YAW_90", "ROLL_270_YAW_270"},
              {"ROLL_180_PITCH_90", "PITCH_90_YAW_180"}});
  for (Autopilot fw : {Autopilot::ardupilot, Autopilot::px4}) {
    const Pairs& same = fw == Autopilot::ardupilot ? both : px4;
    std::vector<const MountPreset*> of_fw;
    for (const auto& p : mount_presets())
      if ((fw == Autopilot::ardupilot ? p.ardupilot : p.px4) >= 0) of_fw.push_back(&p);
    EXPECT_EQ(of_fw.size(), fw == Autopilot::ardupilot ? 41u : 47u);  // 0–41, 0–47 but 38
    std::set<std::pair<std::string_view, std::string_view>> coincide;
    for (const auto* p : of_fw) {
      const Mat3 r = preset_rotation(*p);
      EXPECT_LT((r.transpose() * r - Mat3::Identity()).norm(), 1e-12) << p->name;
      EXPECT_NEAR(r.determinant(), 1, 1e-12) << p->name;
      const auto n = nearest_preset(r, fw);
      ASSERT_TRUE(n);
      EXPECT_LT(n->angle_deg, 1e-6) << p->name;
      if (n->preset != p) EXPECT_TRUE(same.count({n->preset->name, p->name})) << p->name;
      for (const auto* q : of_fw)
        if (q < p && rotation_angle_deg(r, preset_rotation(*q)) < 1.0)
          coincide.insert({q->name, p->name});
    }
    EXPECT_EQ(coincide, same);
  }
}

// A mounting between presets is named by the nearest with the angle left, never taken as it.
TEST(MountPresets, AMountingBetweenPresetsKeepsItsAngleAndNamesTheNearestWithWhatIsLeft) {
  const Mat3 yaw30 = Eigen::AngleAxisd(30 * M_PI / 180, Vec3::UnitZ()).toRotationMatrix();
  for (Autopilot fw : {Autopilot::ardupilot, Autopilot::px4}) {
    const auto n = nearest_preset(yaw30, fw);
    ASSERT_TRUE(n);
    EXPECT_EQ(n->preset->name, "YAW_45");
    EXPECT_NEAR(n->angle_deg, 15, 1e-9);
  }
  EXPECT_NEAR(zyx_angles_deg(yaw30).yaw_deg, 30, 1e-9);
  // 5° of pitch: ArduPilot has PITCH_7 (2° left), PX4 does not (5° from NONE).
  const Mat3 pitch5 = Eigen::AngleAxisd(5 * M_PI / 180, Vec3::UnitY()).toRotationMatrix();
  EXPECT_EQ(nearest_preset(pitch5, Autopilot::ardupilot)->preset->name, "PITCH_7");
  EXPECT_NEAR(nearest_preset(pitch5, Autopilot::ardupilot)->angle_deg, 2, 1e-9);
  EXPECT_EQ(nearest_preset(pitch5, Autopilot::px4)->preset->name, "NONE");
  EXPECT_NEAR(nearest_preset(pitch5, Autopilot::px4)->angle_deg, 5, 1e-9);
  // A reflection is no mounting.
  EXPECT_FALSE(nearest_preset(Vec3(1, 1, -1).asDiagonal(), Autopilot::px4));
}

// The angles and the angle between two rotations against Eigen's own (axis–angle, quaternion).
TEST(MountPresets, AnglesAgreeWithEigensAxisAngle) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> yaw(0, 360), pitch(-89, 89), roll(-179, 179);
  for (int i = 0; i < 200; ++i) {
    const double y = yaw(rng), p = pitch(rng), r = roll(rng);
    const Mat3 m = (Eigen::AngleAxisd(y * M_PI / 180, Vec3::UnitZ()) *
                    Eigen::AngleAxisd(p * M_PI / 180, Vec3::UnitY()) *
                    Eigen::AngleAxisd(r * M_PI / 180, Vec3::UnitX()))
                       .toRotationMatrix();
    const auto a = zyx_angles_deg(m);
    EXPECT_NEAR(a.yaw_deg, y, 1e-9);
    EXPECT_NEAR(a.pitch_deg, p, 1e-9);
    EXPECT_NEAR(a.roll_deg, r, 1e-9);
    const Mat3 other = Eigen::Quaterniond::UnitRandom().toRotationMatrix();
    const double eigen_deg = Eigen::AngleAxisd(m.transpose() * other).angle() * 180 / M_PI;
    EXPECT_NEAR(rotation_angle_deg(m, other), eigen_deg, 1e-6);
  }
}
