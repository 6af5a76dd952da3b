#pragma once
// Robust statistics of one pose's readings: spikes (a person walking past, a relay clicking) are
// rejected per axis against the median and a robust scale, the rest averaged. Pure math.
#include <vector>

#include "calib/types.hpp"

namespace magrig {

struct PoseStatistics {
  Vec3 mean_nT = Vec3::Zero();
  double spread_nT = 0;  // per-axis sd of the kept readings, averaged over axes
  std::vector<bool> rejected;
  int kept = 0;
};
// Readings further than 5 robust sd (MAD, floored at the instrument's resolution) from the
// per-axis median are spikes.
PoseStatistics robust_pose_statistics(const std::vector<Vec3>& readings, double resolution_nT);

}  // namespace magrig
