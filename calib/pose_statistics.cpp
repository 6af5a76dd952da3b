#include "calib/pose_statistics.hpp"

#include <algorithm>
#include <cmath>

namespace magrig {
namespace {

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

PoseStatistics robust_pose_statistics(const std::vector<Vec3>& readings, double resolution_nT) {
  PoseStatistics s;
  s.rejected.assign(readings.size(), false);
  if (readings.empty()) return s;
  Vec3 med, scale;
  for (int k = 0; k < 3; ++k) {
    std::vector<double> x, dev;
    for (const auto& r : readings) x.push_back(r[k]);
    med[k] = median(x);
    for (double v : x) dev.push_back(std::abs(v - med[k]));
    // Floor: the instrument's quantum, since a quantised steady field has a MAD of zero and one
    // step must not count as a spike. (Not the smallest step seen: when most readings are equal
    // that step is the spike itself.)
    scale[k] = std::max(1.4826 * median(dev), resolution_nT);
  }
  Vec3 sum = Vec3::Zero(), sq = Vec3::Zero();
  for (size_t i = 0; i < readings.size(); ++i) {
    for (int k = 0; k < 3; ++k)
      if (std::abs(readings[i][k] - med[k]) > 5 * scale[k]) s.rejected[i] = true;
    if (s.rejected[i]) continue;
    sum += readings[i];
    ++s.kept;
  }
  if (s.kept == 0) return s;
  s.mean_nT = sum / s.kept;
  for (size_t i = 0; i < readings.size(); ++i)
    if (!s.rejected[i]) sq += (readings[i] - s.mean_nT).cwiseAbs2();
  s.spread_nT = s.kept > 1 ? std::sqrt((sq / (s.kept - 1)).mean()) : 0.0;
  return s;
}

}  // namespace magrig
