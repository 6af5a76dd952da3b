#pragma once
// Pose-set quality before anything is measured: the Cramér–Rao bound (inverse Fisher information)
// on the calibration parameters for given attitudes, field vector, sensor and noise.
#include <optional>
#include <span>

#include "calib/calibration.hpp"
#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig {

struct PoseSetTruth {
  Vec3 field_lab_nT = Vec3::Zero();       // lab-frame field vector m
  Mat3 sensor_matrix = Mat3::Identity();  // A in h = A·R(attitude)·m + b
  Vec3 offset_nT = Vec3::Zero();          // b
  double noise_nT = 1.0;                  // per-axis sd of one reading
  int readings_per_pose = 1;
};

struct PredictedUncertainty {
  Vec3 offset_nT = Vec3::Zero();  // sd per axis
  Mat3 matrix = Mat3::Zero();     // sd of each element of W
  double field_nT = 0;            // sd of the magnitude under det1 (0 when a reference is given)
  double inclination_deg = 0;     // vector model only
};

// Predicted sd of offset, matrix and field for the `ellipsoid` (attitudes unknown to the fit) or
// `vector` (attitudes known) model. Errors: unsupported for `paper`; degenerate when the Fisher
// information is singular (the attitudes cannot determine the parameters).
Result<PredictedUncertainty> predict_uncertainty(std::span<const Attitude> attitudes,
                                                 const PoseSetTruth& truth, Method method,
                                                 std::optional<double> reference_field_nT = {});

}  // namespace magrig
