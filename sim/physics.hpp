#pragma once
// The rig's physics, shared by magrig-sim and the tests' synthetic data: the Earth field in the lab
// frame, a sensor with scale, non-orthogonality, misalignment and offset, a removable iron block
// (hard and soft iron), white noise. Convention of docs/method.md.
#include <cstdint>
#include <random>
#include <vector>

#include "calib/types.hpp"

namespace magrig::sim {

struct SensorModel {
  Mat3 sensor_matrix = Mat3::Identity();  // A: h = A·R(attitude)·m + b
  Vec3 offset_nT = Vec3::Zero();          // b
};

struct IronBlock {
  Mat3 soft_iron = Mat3::Identity();  // multiplies the field at the probe
  Vec3 hard_iron_nT = Vec3::Zero();   // adds to it
};

struct SiteField {
  double total_nT = 46520;  // the seed's laboratory
  double inclination_deg = 57.4;
  double declination_deg = -6.5;
  Vec3 vector_lab_nT() const;
};

// Random sensor errors: scale ±scale_pct %, non-orthogonality and misalignment up to max_angle_deg,
// offset up to ±max_offset_nT per axis.
SensorModel random_sensor(std::mt19937_64& rng, double scale_pct = 5, double max_angle_deg = 2,
                          double max_offset_nT = 1000);

// An iron block giving total-field errors of several hundred nT (the paper's up to 520 nT).
IronBlock random_iron_block(std::mt19937_64& rng);

// The sensor as seen with the block mounted: iron errors act on the field before the sensor.
SensorModel with_iron(const SensorModel& sensor, const IronBlock& iron);

// The noise-free reading at an attitude.
// Three draws in a fixed order: z, y, then x. `Vec3(d(rng), d(rng), d(rng))` leaves the order to
// the compiler (GCC draws z first, clang x), so the same seed gave other data with clang; this
// is GCC's order, so every seeded figure measured so far stays as it was.
template <typename Draw>
Vec3 draw_xyz(Draw&& draw) {
  const double z = draw();
  const double y = draw();
  const double x = draw();
  return {x, y, z};
}

Vec3 true_reading(const SensorModel& sensor, const Vec3& field_lab_nT, const Attitude& attitude);

// The mean of `readings` noisy readings with their per-axis spread, as a pose observation.
Observation measure_pose(const SensorModel& sensor, const Vec3& field_lab_nT,
                         const Attitude& attitude, double noise_nT, int readings,
                         std::mt19937_64& rng, int pose = -1);

}  // namespace magrig::sim
