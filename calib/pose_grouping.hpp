#pragma once
// Readings grouped into poses: rows of one pose (same key) become one observation — the mean of
// their readings, the count, and the per-axis spread pooled from them — so that a file of many
// readings per pose takes memory in proportion to its poses, and a pose is tested and rejected
// as a whole. Pure; the caller chooses the key (session, phase, pose).
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "calib/types.hpp"

namespace magrig {

class PoseGrouper {
 public:
  // A row of `num_samples` readings (mean field_nT, spread_nT when known). Its attitude, if
  // any, must match that of the pose's first row within `attitude_tolerance_deg`; otherwise the
  // reason is returned and nothing is added.
  std::optional<std::string> add(const std::string& key, const Observation& row, int line);
  // In the order the poses first appeared.
  std::vector<Observation> poses() const;
  std::size_t size() const { return groups_.size(); }

  static constexpr double attitude_tolerance_deg = 0.01;

 private:
  struct Group {
    Observation first;  // pose, attitude, and the line it came from
    int first_line = 0;
    double count = 0;          // readings
    Vec3 mean = Vec3::Zero();  // running mean of the readings
    Vec3 m2 = Vec3::Zero();    // per-axis sum of squared deviations from it
    bool spread_known = true;  // false once a row of several readings came without a spread
  };
  std::vector<Group> groups_;
  std::unordered_map<std::string, std::size_t> index_;
};

}  // namespace magrig
