#include "sim/physics.hpp"

#include <cmath>

#include "calib/attitude.hpp"

namespace magrig::sim {

Vec3 SiteField::vector_lab_nT() const {
  return field_vector_lab(total_nT, inclination_deg, declination_deg);
}

SensorModel random_sensor(std::mt19937_64& rng, double scale_pct, double max_angle_deg,
                          double max_offset_nT) {
  std::uniform_real_distribution<double> scale(-scale_pct / 100, scale_pct / 100),
      angle(-max_angle_deg, max_angle_deg), offset(-max_offset_nT, max_offset_nT);
  constexpr double kDeg = 3.14159265358979323846 / 180;
  // Non-orthogonality: sensor y and z axes lean towards the axes before them (lower triangular).
  Mat3 non_orth = Mat3::Identity();
  non_orth(1, 0) = std::sin(angle(rng) * kDeg);
  non_orth(2, 0) = std::sin(angle(rng) * kDeg);
  non_orth(2, 1) = std::sin(angle(rng) * kDeg);
  const double about_z = angle(rng), about_y = angle(rng), about_x = angle(rng);  // see draw_xyz
  const Mat3 misalignment =
      frame_rotation_x(about_x) * frame_rotation_y(about_y) * frame_rotation_z(about_z);
  const Vec3 s = draw_xyz([&] { return 1 + scale(rng); });
  SensorModel m;
  m.sensor_matrix = s.asDiagonal() * non_orth * misalignment;
  m.offset_nT = draw_xyz([&] { return offset(rng); });
  return m;
}

IronBlock random_iron_block(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> soft(-0.008, 0.008), hard(-350, 350);
  IronBlock b;
  Mat3 e;
  e << soft(rng), soft(rng), soft(rng), 0, soft(rng), soft(rng), 0, 0, soft(rng);
  e(1, 0) = e(0, 1);
  e(2, 0) = e(0, 2);
  e(2, 1) = e(1, 2);
  b.soft_iron = Mat3::Identity() + e;
  b.hard_iron_nT = draw_xyz([&] { return hard(rng); });
  return b;
}

SensorModel with_iron(const SensorModel& sensor, const IronBlock& iron) {
  // h = A·(S·f + h_iron) + b = (A·S)·f + (A·h_iron + b), f the field in the sensor frame.
  return {sensor.sensor_matrix * iron.soft_iron,
          sensor.sensor_matrix * iron.hard_iron_nT + sensor.offset_nT};
}

Vec3 true_reading(const SensorModel& s, const Vec3& m, const Attitude& a) {
  return s.sensor_matrix * (sensor_from_lab(a) * m) + s.offset_nT;
}

Observation measure_pose(const SensorModel& s, const Vec3& m, const Attitude& a, double noise_nT,
                         int readings, std::mt19937_64& rng, int pose) {
  std::normal_distribution<double> noise(0, noise_nT);
  const Vec3 truth = true_reading(s, m, a);
  Vec3 sum = Vec3::Zero(), sum_sq = Vec3::Zero();
  for (int i = 0; i < readings; ++i) {
    const Vec3 r = truth + draw_xyz([&] { return noise(rng); });
    sum += r;
    sum_sq += r.cwiseProduct(r);
  }
  Observation o;
  o.field_nT = sum / readings;
  o.attitude = a;
  o.num_samples = readings;
  o.pose = pose;
  if (readings > 1) {
    const Vec3 var = ((sum_sq - sum.cwiseProduct(sum) / readings) / (readings - 1)).cwiseMax(0);
    o.spread_nT = std::sqrt(var.mean());
  }
  return o;
}

}  // namespace magrig::sim
