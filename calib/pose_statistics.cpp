#include "calib/pose_statistics.hpp"

#include <algorithm>
#include <boost/math/distributions/students_t.hpp>
#include <cmath>
#include <cstdio>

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

BurstStationarity burst_stationarity(const std::vector<Vec3>& readings, double resolution_nT) {
  BurstStationarity out;
  const size_t n = readings.size();
  if (n < 4) return out;
  const double floor_sd = resolution_nT / std::sqrt(12.0);
  const double xm = (static_cast<double>(n) - 1) / 2;
  double sxx = 0;
  for (size_t i = 0; i < n; ++i)
    sxx += (static_cast<double>(i) - xm) * (static_cast<double>(i) - xm);
  // Student's t with n − 2 degrees of freedom, Bonferroni over the trend and the n − 3 splits
  // of each axis: at most kStationarityAlpha of clean Gaussian bursts are called not stationary.
  const double tests = 3.0 * static_cast<double>(n - 2);
  const double limit = boost::math::quantile(boost::math::complement(
      boost::math::students_t(static_cast<double>(n - 2)), kStationarityAlpha / (2 * tests)));
  auto consider = [&](const char* kind, int axis, double change, double se) {
    const double t = std::abs(change) / se;
    if (t > limit && std::abs(change) > 3 * resolution_nT && t > out.t) {
      out = {false, kind, axis, change, t};
    }
  };
  for (int k = 0; k < 3; ++k) {
    double ym = 0;
    for (const auto& r : readings) ym += r[k] / static_cast<double>(n);
    double sxy = 0;
    for (size_t i = 0; i < n; ++i) sxy += (static_cast<double>(i) - xm) * (readings[i][k] - ym);
    const double slope = sxy / sxx;
    double rss = 0;
    for (size_t i = 0; i < n; ++i) {
      const double e = readings[i][k] - ym - slope * (static_cast<double>(i) - xm);
      rss += e * e;
    }
    const double sd = std::max(std::sqrt(rss / static_cast<double>(n - 2)), floor_sd);
    consider("trend", k, slope * static_cast<double>(n - 1),
             sd / std::sqrt(sxx) * static_cast<double>(n - 1));
    // Steps: prefix sums give each split's means and within-segment sums of squares.
    // Centred on the mean, so that sums of squares of a 50 000 nT field lose nothing.
    double sum_a = 0, sq_a = 0, total = 0, total_sq = 0;
    for (const auto& r : readings) {
      total += r[k] - ym;
      total_sq += (r[k] - ym) * (r[k] - ym);
    }
    for (size_t m = 1; m < n; ++m) {
      const double y = readings[m - 1][k] - ym;
      sum_a += y;
      sq_a += y * y;
      if (m < 2 || n - m < 2) continue;
      const double na = static_cast<double>(m), nb = static_cast<double>(n - m);
      const double mean_a = sum_a / na, mean_b = (total - sum_a) / nb;
      const double within = std::max(0.0, sq_a - na * mean_a * mean_a) +
                            std::max(0.0, (total_sq - sq_a) - nb * mean_b * mean_b);
      const double s = std::max(std::sqrt(within / static_cast<double>(n - 2)), floor_sd);
      consider("step", k, mean_b - mean_a, s * std::sqrt(1 / na + 1 / nb));
    }
  }
  return out;
}

std::string BurstStationarity::describe() const {
  if (stationary) return "stationary";
  char buf[160];
  std::snprintf(buf, sizeof buf, "%c %s of %.1f nT across the burst (%.0f standard errors)",
                "xyz"[axis < 0 ? 0 : axis], kind.c_str(), change_nT, t);
  return buf;
}

bool spread_far_above(double spread_nT, const std::vector<double>& other_spreads_nT,
                      double resolution_nT) {
  if (other_spreads_nT.size() < 3) return false;
  return spread_nT > 10 * resolution_nT && spread_nT > 10 * median(other_spreads_nT);
}

}  // namespace magrig
