#pragma once
// Small helpers the fits, the robust solver and the pose checks share. Internal to calib/.
#include <algorithm>
#include <cmath>
#include <numbers>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Dense>

#include "calib/calibration.hpp"
#include "calib/types.hpp"

namespace magrig::detail {

inline constexpr double kRadToDeg = 180.0 / std::numbers::pi;

inline int count_poses(std::span<const Observation> obs) {
  std::set<int> ids;
  int unnamed = 0;
  for (const auto& o : obs) (o.pose >= 0 ? (void)ids.insert(o.pose) : (void)++unnamed);
  return static_cast<int>(ids.size()) + unnamed;
}

inline double median(std::vector<double> v) {
  if (v.empty()) return 0;
  const auto mid = v.begin() + static_cast<long>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  if (v.size() % 2) return *mid;
  return 0.5 * (*mid + *std::max_element(v.begin(), mid));
}

// Robust sd of residuals about zero (MAD scaled for a normal distribution). By value and in
// place: a fit of 10⁶ vector readings passes 3·10⁶ components, and two more copies of them were
// the peak of its memory.
inline double robust_sd(std::vector<double> r) {
  for (double& x : r) x = std::abs(x);
  return 1.4826 * median(std::move(r));
}

inline std::string fmt(double x, int precision = 1) {
  std::ostringstream os;
  os.setf(std::ios::fixed);
  os.precision(precision);
  os << x;
  return os.str();
}

// The offset's and the det1 field's sd per unit of reading noise (nT per nT, one reading per
// pose) that `count` poses
// spread evenly over the attitudes within `limits` (a grid: yaw all round, pitch and roll
// within their limits) would give an ideal sensor, for the ellipsoid model; pose_checks.cpp.
struct ReachableSd {
  Vec3 offset = Vec3::Zero();
  double field = 0;  // the det1 magnitude's
};
// Against `method`'s own information where it differs (vector: its offsets with the attitudes).
ReachableSd reachable_sd_per_noise(const AttitudeLimits& limits, double inclination_deg, int count,
                                   Method method = Method::ellipsoid);

// The `ellipsoid` fit's robust start (calibration.cpp): least median of squares over random
// 12-pose subsets of the direct fit, as θ of the readings divided by `scale` (centre first);
// none above 200 poses or below 14, or when no subset fits.
std::optional<Eigen::VectorXd> least_median_start(std::span<const Observation> obs, double scale);

// A pose's mean of n readings weighs √n against one reading.
inline double weight_of(const Observation& o) {
  return std::sqrt(double(std::max(1, o.num_samples)));
}

}  // namespace magrig::detail
