#include "calib/pose_grouping.hpp"

#include <cmath>
#include <sstream>

namespace magrig {
namespace {

double angle_difference_deg(double a, double b) {
  return std::abs(std::remainder(a - b, 360.0));
}

std::string describe(const Attitude& a) {
  std::ostringstream os;
  os << "yaw " << a.yaw_deg << "°, pitch " << a.pitch_deg << "°, roll " << a.roll_deg << "°";
  return os.str();
}

}  // namespace

std::optional<std::string> PoseGrouper::add(const std::string& key, const Observation& row,
                                            int line) {
  auto [it, inserted] = index_.try_emplace(key, groups_.size());
  if (inserted) {
    Group g;
    g.first = row;
    g.first_line = line;
    groups_.push_back(g);
  }
  Group& g = groups_[it->second];
  if (!inserted && (row.attitude.has_value() != g.first.attitude.has_value() ||
                    (row.attitude &&
                     (angle_difference_deg(row.attitude->yaw_deg, g.first.attitude->yaw_deg) >
                          attitude_tolerance_deg ||
                      angle_difference_deg(row.attitude->pitch_deg, g.first.attitude->pitch_deg) >
                          attitude_tolerance_deg ||
                      angle_difference_deg(row.attitude->roll_deg, g.first.attitude->roll_deg) >
                          attitude_tolerance_deg))))
    return "pose " + std::to_string(row.pose) + " is at " +
           (row.attitude ? describe(*row.attitude) : std::string("no attitude")) + " here but at " +
           (g.first.attitude ? describe(*g.first.attitude) : std::string("no attitude")) +
           " on line " + std::to_string(g.first_line) +
           ": the readings of one pose must share its attitude";
  if (g.count + std::max(1, row.num_samples) > 2e9)
    return "pose " + std::to_string(row.pose) + " has more than 2·10⁹ readings";
  // Chan et al.'s pairwise update: the pooled mean and sum of squares of two groups of readings.
  const double n_row = std::max(1, row.num_samples);
  const Vec3 m2_row =
      row.spread_nT ? Vec3::Constant(*row.spread_nT * *row.spread_nT * (n_row - 1)) : Vec3::Zero();
  if (n_row > 1 && !row.spread_nT) g.spread_known = false;
  const double n = g.count + n_row;
  const Vec3 delta = row.field_nT - g.mean;
  g.mean += delta * (n_row / n);
  g.m2 += m2_row + delta.cwiseProduct(delta) * (g.count * n_row / n);
  g.count = n;
  return std::nullopt;
}

std::vector<Observation> PoseGrouper::poses() const {
  std::vector<Observation> out;
  out.reserve(groups_.size());
  for (const auto& g : groups_) {
    Observation o = g.first;
    o.field_nT = g.mean;
    o.num_samples = static_cast<int>(g.count);
    if (g.count > 1 && g.spread_known)
      o.spread_nT = std::sqrt(g.m2.sum() / (3 * (g.count - 1)));
    else if (g.count == 1)
      o.spread_nT = g.first.spread_nT;
    else
      o.spread_nT.reset();
    out.push_back(o);
  }
  return out;
}

}  // namespace magrig
