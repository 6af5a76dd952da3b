#pragma once
// Choosing attitudes: well-spread schedules within the turntable's limits, and the seed paper's
// schedules. Pure and deterministic.
#include <cstdint>
#include <vector>

#include "calib/types.hpp"

namespace magrig {

struct AttitudeLimits {
  double max_abs_pitch_deg = 60;
  double max_abs_roll_deg = 60;
  // Yaw is free over a full turn.
};

// n attitudes whose field directions in the sensor frame are as evenly spread as the limits allow
// (greedy farthest-point choice among seeded random candidates), for the given lab field direction.
std::vector<Attitude> spread_attitudes(int n, const AttitudeLimits& limits, const Vec3& field_lab,
                                       std::uint64_t seed = 1);

// The seed paper's 18 attitudes of Tables 1–2 (φ → yaw, θ → pitch, roll 0), and the 9 validation
// attitudes of Table 5.
std::vector<Attitude> paper_18_attitudes();
std::vector<Attitude> paper_validation_attitudes();

}  // namespace magrig
