#pragma once
// Robust statistics of one pose's readings: spikes (a person walking past, a relay clicking) are
// rejected per axis against the median and a robust scale, the rest averaged. Pure math.
#include <string>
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

// Whether a burst looks like one attitude. Per axis, in reading order: a trend (the least-squares
// slope's change from the first reading to the last) and a step (the largest difference of the
// means before and after any split leaving two readings a side), each against its standard error
// from the residual sd, floored at the quantum's √(1/12). A burst is not stationary when one
// change is beyond Student's t at kStationarityAlpha, Bonferroni over every trend and split
// tested, and more than three quanta: one count of quantisation flipping mid-burst, a lone
// spike or the noise itself is not (false alarms at most 1 in 1 000 clean bursts).
struct BurstStationarity {
  bool stationary = true;
  std::string kind;  // "trend" or "step": the larger of the two, when not stationary
  int axis = -1;     // 0–2: x, y, z
  double change_nT = 0;
  double t = 0;                  // the change in standard errors
  std::string describe() const;  // "z trend of 1234.5 nT across the burst (87 standard errors)"
};
inline constexpr double kStationarityAlpha = 1e-3;
BurstStationarity burst_stationarity(const std::vector<Vec3>& readings, double resolution_nT);

// A pose's spread far above both the instrument's quantum and the session's other poses (ten
// times each; with fewer than three others only the trend and step tests speak).
bool spread_far_above(double spread_nT, const std::vector<double>& other_spreads_nT,
                      double resolution_nT);

}  // namespace magrig
