#include "calib/compensation.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace magrig {

std::vector<Vec3> compensate(const Calibration& cal, std::span<const Observation> raw) {
  std::vector<Vec3> out;
  out.reserve(raw.size());
  for (const auto& o : raw) out.push_back(cal.apply(o.field_nT));
  return out;
}

Result<SessionComparison> compare_sessions(const Calibration& without_iron,
                                           const Calibration& with_iron,
                                           std::span<const Observation> v0,
                                           std::span<const Observation> v1) {
  if (v0.size() != v1.size() || v0.empty())
    return make_error(Errc::bad_input,
                      "validation sets must pair up: " + std::to_string(v0.size()) +
                          " without iron, " + std::to_string(v1.size()) + " with iron");
  SessionComparison c;
  double ss_before = 0, ss_after = 0;
  for (size_t i = 0; i < v0.size(); ++i) {
    ValidationRow r;
    r.pose = v0[i].pose;
    r.attitude = v0[i].attitude;
    r.without_iron_total_nT = v0[i].field_nT.norm();
    r.with_iron_total_nT = v1[i].field_nT.norm();
    r.error_before_nT = r.with_iron_total_nT - r.without_iron_total_nT;
    r.without_iron_corrected_nT = without_iron.apply(v0[i].field_nT).norm();
    r.with_iron_corrected_nT = with_iron.apply(v1[i].field_nT).norm();
    r.error_after_nT = r.with_iron_corrected_nT - r.without_iron_corrected_nT;
    c.max_abs_error_before_nT = std::max(c.max_abs_error_before_nT, std::abs(r.error_before_nT));
    c.max_abs_error_after_nT = std::max(c.max_abs_error_after_nT, std::abs(r.error_after_nT));
    ss_before += r.error_before_nT * r.error_before_nT;
    ss_after += r.error_after_nT * r.error_after_nT;
    c.rows.push_back(r);
  }
  c.rms_error_before_nT = std::sqrt(ss_before / double(v0.size()));
  c.rms_error_after_nT = std::sqrt(ss_after / double(v0.size()));
  if (without_iron.field_convention == FieldConvention::det1 &&
      with_iron.field_convention == FieldConvention::det1)
    c.field_deviation_nT = with_iron.field_nT - without_iron.field_nT;
  return c;
}

}  // namespace magrig
