#pragma once
// Applying a calibration and comparing a without-iron with a with-iron session: the seed paper's
// Table 5 for any data.
#include <optional>
#include <span>
#include <vector>

#include "calib/calibration.hpp"

namespace magrig {

std::vector<Vec3> compensate(const Calibration& calibration, std::span<const Observation> raw);

struct ValidationRow {
  int pose = -1;
  std::optional<Attitude> attitude;
  double without_iron_total_nT = 0;      // raw
  double with_iron_total_nT = 0;         // raw
  double error_before_nT = 0;            // with − without, raw
  double without_iron_corrected_nT = 0;  // each corrected by its own session's calibration
  double with_iron_corrected_nT = 0;
  double error_after_nT = 0;  // with − without, corrected
};

struct SessionComparison {
  std::vector<ValidationRow> rows;
  double max_abs_error_before_nT = 0, rms_error_before_nT = 0;
  double max_abs_error_after_nT = 0, rms_error_after_nT = 0;
  // The paper's "deviation" (自差): fitted magnitude with iron minus without, when both magnitudes
  // were fitted under det1 (under `reference` the with-iron magnitude is not a measurement).
  std::optional<double> field_deviation_nT;
};

// Validation observations are paired by position: row k of each list is the same attitude.
Result<SessionComparison> compare_sessions(const Calibration& without_iron,
                                           const Calibration& with_iron,
                                           std::span<const Observation> validation_without_iron,
                                           std::span<const Observation> validation_with_iron);

}  // namespace magrig
