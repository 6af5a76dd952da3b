// A sensor's mounting from the vector fit, against the truth the simulator measured it with: the
// rotation itself, and its sd against the scatter of the estimates over independent replicates
// of the same rig (the sd comes from the fit's covariance, the scatter from the data alone).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <random>

#include "calib/attitude.hpp"
#include "calib/calibration.hpp"
#include "calib/mount_presets.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

namespace {
// A sensor mounted 30° in yaw from the table's axes (and 2° and −1.5° about x and y), with 3 %
// scale errors and non-orthogonal axes: A = P·Q, v_sensor = Q·v_table.
sim::SensorModel mounted_sensor(Mat3* mount) {
  const Mat3 q = (Eigen::AngleAxisd(30 * M_PI / 180, Vec3::UnitZ()) *
                  Eigen::AngleAxisd(-1.5 * M_PI / 180, Vec3::UnitY()) *
                  Eigen::AngleAxisd(2 * M_PI / 180, Vec3::UnitX()))
                     .toRotationMatrix();
  Mat3 p;
  p << 1.03, 0.004, -0.002, 0.004, 0.98, 0.003, -0.002, 0.003, 1.01;
  *mount = q;
  sim::SensorModel s;
  s.sensor_matrix = p * q;
  s.offset_nT = Vec3(320, -150, 880);
  return s;
}
}  // namespace

TEST(MountEstimate, TheVectorFitsMountingIsTheTruthWithinItsSdAndTheSdIsTheScatter) {
  Mat3 truth;
  const auto sensor = mounted_sensor(&truth);
  const Vec3 m = seed_site().vector_lab_nT();
  std::mt19937_64 rng(2026);
  const int replicates = 150;
  Eigen::Matrix<double, 3, Eigen::Dynamic> errors(3, replicates);
  Vec3 sd_sum = Vec3::Zero();
  for (int i = 0; i < replicates; ++i) {
    auto cal =
        fit(observe(sensor, m, spread18(), 1.0, rng, 4), FitOptions{.method = Method::vector});
    ASSERT_TRUE(cal) << cal.error().message;
    ASSERT_TRUE(cal->vector);
    const Eigen::AngleAxisd e(Mat3(truth.transpose() * cal->vector->mount_rotation));
    errors.col(i) = e.angle() * e.axis() * 180 / M_PI;
    sd_sum += cal->vector->mount_sd_deg;
    EXPECT_GT(cal->vector->mount_sd_deg.minCoeff(), 0) << i;
  }
  const Vec3 mean = errors.rowwise().mean();
  const Vec3 scatter =
      ((errors.colwise() - mean).array().square().rowwise().sum() / (replicates - 1)).sqrt();
  const Vec3 reported = sd_sum / replicates;
  for (int a = 0; a < 3; ++a) {
    std::printf("axis %d: reported sd %.6f°, scatter %.6f° (ratio %.2f), mean error %.6f°\n", a,
                reported[a], scatter[a], reported[a] / scatter[a], mean[a]);
    // 150 replicates: the scatter's own sd is about 6 % of it.
    EXPECT_GT(reported[a] / scatter[a], 0.8) << a;
    EXPECT_LT(reported[a] / scatter[a], 1.25) << a;
    EXPECT_LT(std::abs(mean[a]), 4 * scatter[a] / std::sqrt(double(replicates))) << a;
  }
  // The firmware's view of the same mounting (v_body = Qᵀ·v_sensor, the table as the vehicle):
  // 30° in yaw, the nearest preset named with what is left, not taken for it.
  std::mt19937_64 one(7);
  auto cal = fit(observe(sensor, m, spread18(), 1.0, one, 4), FitOptions{.method = Method::vector});
  ASSERT_TRUE(cal);
  const Mat3 body_from_sensor = cal->vector->mount_rotation.transpose();
  EXPECT_NEAR(zyx_angles_deg(body_from_sensor).yaw_deg, 360 - 30, 0.5);
  const auto n = nearest_preset(body_from_sensor, Autopilot::ardupilot);
  ASSERT_TRUE(n);
  EXPECT_EQ(n->preset->name, "YAW_315");
  EXPECT_NEAR(n->angle_deg, rotation_angle_deg(body_from_sensor, preset_rotation(*n->preset)),
              1e-9);
  EXPECT_GT(n->angle_deg, 14);
}
