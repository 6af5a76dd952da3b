#pragma once
// Synthetic truth for calibration tests (the recipe): random A (scale ±5 %, angles up to
// 2°), offset up to ±1000 nT, 46 520 nT field at inclination 57.4°.
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "calib/calibration.hpp"
#include "calib/pose_planning.hpp"
#include "sim/physics.hpp"

namespace magrig::testing {

inline sim::SiteField seed_site() {
  return sim::SiteField{};
}

inline std::vector<Observation> observe(const sim::SensorModel& sensor, const Vec3& m,
                                        const std::vector<Attitude>& attitudes, double noise_nT,
                                        std::mt19937_64& rng, int readings = 1) {
  std::vector<Observation> out;
  for (size_t i = 0; i < attitudes.size(); ++i)
    out.push_back(
        sim::measure_pose(sensor, m, attitudes[i], noise_nT, readings, rng, static_cast<int>(i)));
  return out;
}

inline std::vector<Attitude> spread18() {
  return spread_attitudes(18, AttitudeLimits{60, 60}, seed_site().vector_lab_nT(), 7);
}

inline std::string source_dir() {
  return MAGRIG_SOURCE_DIR;
}
inline std::string bin_dir() {
  return MAGRIG_BIN_DIR;
}

}  // namespace magrig::testing
