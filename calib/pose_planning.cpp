#include "calib/pose_planning.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "calib/attitude.hpp"

namespace magrig {

std::vector<Attitude> spread_attitudes(int n, const AttitudeLimits& limits, const Vec3& field_lab,
                                       std::uint64_t seed) {
  std::vector<Attitude> out;
  if (n <= 0) return out;
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> yaw(0, 360),
      pitch(-limits.max_abs_pitch_deg, limits.max_abs_pitch_deg),
      roll(-limits.max_abs_roll_deg, limits.max_abs_roll_deg);
  const int num_candidates = std::max(400, 40 * n);
  std::vector<Attitude> candidates;
  std::vector<Vec3> directions;
  const Vec3 m = field_lab.normalized();
  for (int i = 0; i < num_candidates; ++i) {
    // Whole tenths of a degree: schedules are written and read back as text.
    Attitude a{std::round(yaw(rng) * 10) / 10, std::round(pitch(rng) * 10) / 10,
               std::round(roll(rng) * 10) / 10};
    candidates.push_back(a);
    directions.push_back(sensor_from_lab(a) * m);
  }
  std::vector<double> nearest(candidates.size(), std::numeric_limits<double>::infinity());
  size_t pick = 0;
  for (int k = 0; k < n; ++k) {
    out.push_back(candidates[pick]);
    for (size_t i = 0; i < candidates.size(); ++i)
      nearest[i] = std::min(nearest[i], (directions[i] - directions[pick]).norm());
    pick = static_cast<size_t>(std::max_element(nearest.begin(), nearest.end()) - nearest.begin());
  }
  return out;
}

std::vector<Attitude> paper_18_attitudes() {
  const double table[18][2] = {{0, 0},    {45, 15},  {90, 0},   {135, 35}, {180, 0},  {225, 15},
                               {270, 35}, {315, 0},  {345, 25}, {0, 20},   {30, 45},  {60, 30},
                               {90, 40},  {120, 10}, {150, 35}, {180, 25}, {210, 15}, {230, 5}};
  std::vector<Attitude> out;
  for (const auto& r : table) out.push_back({r[0], r[1], 0});
  return out;
}

std::vector<Attitude> paper_validation_attitudes() {
  const double table[9][2] = {{15, 3},   {55, 15},  {95, 27},  {135, 39}, {175, 9},
                              {215, 51}, {255, 33}, {295, 45}, {335, 21}};
  std::vector<Attitude> out;
  for (const auto& r : table) out.push_back({r[0], r[1], 0});
  return out;
}

}  // namespace magrig
