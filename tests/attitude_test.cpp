// Pins the attitude convention of docs/method.md: lab x north, y east, z down; the field in the
// sensor frame is R1(roll)·R2(pitch)·R3(yaw)·m. The expectations are physical: where a field
// along a lab axis must appear on the sensor's axes after a known turn.
#include <gtest/gtest.h>

#include "calib/attitude.hpp"

using namespace magrig;

namespace {
constexpr double kTol = 1e-12;
const Vec3 kNorth(1, 0, 0), kEast(0, 1, 0), kDown(0, 0, 1);
}  // namespace

TEST(AttitudeConvention, YawEastPutsNorthOnMinusY) {
  // Heading east: the sensor x axis points east, y (right) points south, so north reads on −y.
  const Vec3 h = sensor_from_lab({90, 0, 0}) * kNorth;
  EXPECT_NEAR(h.x(), 0, kTol);
  EXPECT_NEAR(h.y(), -1, kTol);
  EXPECT_NEAR(h.z(), 0, kTol);
  EXPECT_NEAR((sensor_from_lab({90, 0, 0}) * kEast).x(), 1, kTol);
}

TEST(AttitudeConvention, PitchNoseUpSeesDownFieldOnMinusX) {
  // Nose up 30°: the x axis points up out of the horizontal, a downward field reads −sin 30° on x.
  const Vec3 h = sensor_from_lab({0, 30, 0}) * kDown;
  EXPECT_NEAR(h.x(), -0.5, kTol);
  EXPECT_NEAR(h.y(), 0, kTol);
  EXPECT_NEAR(h.z(), std::sqrt(3.0) / 2, kTol);
}

TEST(AttitudeConvention, RollRightWingDownSeesDownFieldOnPlusY) {
  const Vec3 h = sensor_from_lab({0, 0, 30}) * kDown;
  EXPECT_NEAR(h.x(), 0, kTol);
  EXPECT_NEAR(h.y(), 0.5, kTol);
  EXPECT_NEAR(h.z(), std::sqrt(3.0) / 2, kTol);
}

TEST(AttitudeConvention, OrderIsYawThenPitchThenRoll) {
  const Attitude a{40, 25, -15};
  const Mat3 expected =
      frame_rotation_x(a.roll_deg) * frame_rotation_y(a.pitch_deg) * frame_rotation_z(a.yaw_deg);
  EXPECT_TRUE(sensor_from_lab(a).isApprox(expected, kTol));
  // The composition is not commutative: a different order gives a different matrix.
  EXPECT_FALSE(sensor_from_lab(a).isApprox(
      frame_rotation_z(a.yaw_deg) * frame_rotation_y(a.pitch_deg) * frame_rotation_x(a.roll_deg),
      1e-3));
  EXPECT_NEAR(sensor_from_lab(a).determinant(), 1, kTol);
  EXPECT_TRUE(
      (sensor_from_lab(a) * sensor_from_lab(a).transpose()).isApprox(Mat3::Identity(), kTol));
}

TEST(AttitudeConvention, AnglesRoundTrip) {
  for (const Attitude a : {Attitude{10, 20, 30}, Attitude{-170, -60, 45}, Attitude{359, 5, -80}}) {
    const Attitude b = attitude_from_rotation(sensor_from_lab(a));
    EXPECT_TRUE(sensor_from_lab(b).isApprox(sensor_from_lab(a), 1e-12));
  }
}

TEST(FieldVector, InclinationAndDeclination) {
  const Vec3 m = field_vector_lab(46520, 57.4, -6.5);
  EXPECT_NEAR(m.norm(), 46520, 1e-8);
  EXPECT_NEAR(m.z(), 46520 * std::sin(57.4 * M_PI / 180), 1e-8);  // positive down
  EXPECT_LT(m.y(), 0);                                            // declination west of north
  EXPECT_NEAR(inclination_deg(m), 57.4, 1e-12);
  EXPECT_NEAR(declination_deg(m), -6.5, 1e-12);
}

TEST(PaperEquation1, DecomposesTotalFieldAsWritten) {
  // F = a (cos θ sin φ, cos θ cos φ, sin θ)
  const Vec3 f = paper_eq1_vector(90, 0, 46500);
  EXPECT_NEAR(f.x(), 46500, 1e-9);
  EXPECT_NEAR(f.y(), 0, 1e-9);
  const Vec3 g = paper_eq1_vector(0, 30, 2);
  EXPECT_NEAR(g.y(), std::sqrt(3.0), 1e-12);
  EXPECT_NEAR(g.z(), 1, 1e-12);
  EXPECT_NEAR(paper_eq1_vector(123, 45, 46000).norm(), 46000, 1e-9);
}
