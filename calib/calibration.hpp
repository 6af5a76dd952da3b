#pragma once
// Fitting a calibration to the poses of one session: the public entry point of the calibration
// core. Pure functions on plain data; method and conventions in docs/method.md.
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "calib/pose_planning.hpp"
#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig {

enum class Method {
  paper,      // the seed's 9-term algebraic fit of eq. (4), as written, for comparison
  sphere,     // offset and one scale: hard iron only (4 parameters)
  diagonal,   // offset and a scale per axis, no cross terms (6)
  ellipsoid,  // Li–Griffiths direct fit, then robust maximum-likelihood refinement (default; 9)
  vector,     // uses encoder attitudes: full A, offset and the lab-frame field vector (14)
  automatic,  // "auto": the smallest of sphere, diagonal, ellipsoid that the data do not reject
};
// Inline, so that code that only names methods (job specs) needs no Ceres.
constexpr std::string_view to_string(Method m) {
  switch (m) {
    case Method::paper:
      return "paper";
    case Method::sphere:
      return "sphere";
    case Method::diagonal:
      return "diagonal";
    case Method::ellipsoid:
      return "ellipsoid";
    case Method::vector:
      return "vector";
    case Method::automatic:
      return "auto";
  }
  return "?";
}
constexpr std::optional<Method> parse_method(std::string_view s) {
  for (Method m : {Method::paper, Method::sphere, Method::diagonal, Method::ellipsoid,
                   Method::vector, Method::automatic})
    if (s == to_string(m)) return m;
  return std::nullopt;
}
// Poses a method needs at the least (as many observations as it has parameters; `vector` has
// three residuals per pose; `auto` can fall back to the sphere).
constexpr int min_poses(Method m) {
  switch (m) {
    case Method::sphere:
    case Method::automatic:
      return 4;
    case Method::diagonal:
    case Method::vector:
      return 6;
    case Method::paper:
    case Method::ellipsoid:
      return 9;
  }
  return 9;
}

// How the field magnitude (not observable from an ellipsoid alone) was fixed.
enum class FieldConvention {
  reference,  // a known magnitude was supplied (without-iron session, or the site's known field)
  det1,       // det W = 1: R is the geometric mean of the ellipsoid's semi-axes
};
std::string_view to_string(FieldConvention c);

struct FitOptions {
  Method method = Method::ellipsoid;
  // Known total field; when set, field_convention is `reference` and W is scaled so that corrected
  // vectors have this magnitude.
  std::optional<double> reference_field_nT;
  // Outliers (`ellipsoid`, `vector`): candidates from the robust fit's residuals and robust
  // scale, each then tested against a plain fit on the others (a deletion or prediction
  // residual, F-distributed with the fit's degrees of freedom) at a Bonferroni-corrected level:
  // a clean set loses a pose in at most this fraction of fits. Rejected poses are named with
  // their residual; none are tested when the degrees of freedom are too few (a warning says so).
  double outlier_alpha = 0.005;
  // A parameter is reported as poorly determined when its sd exceeds this multiple of the sd that
  // the same number of poses spread over the whole sphere would give (pitch and roll within ±60°
  // give up to about 4× on the vertical offset; the seed's 18 attitudes about 150×).
  double poorly_determined_ratio = 5.0;
  // What the rig can reach (pitch and roll limits, yaw all round) and the site's inclination:
  // when given, "poorly determined" is judged against the same number of poses spread evenly over
  // those attitudes, rather than over the whole sphere that no such rig reaches.
  std::optional<AttitudeLimits> reachable;
  double site_inclination_deg = 57.4;
  int max_iterations = 200;
  // The instrument's resolution (one count), when known: readings that do not dither carry
  // resolution/√12 of quantisation noise that averaging cannot remove, and a residual noise of
  // that size is then named as quantisation rather than a disturbance.
  std::optional<double> resolution_nT;
  // Before any fit, the Fisher information of the poses' field directions for the ellipsoid's
  // nine parameters (an ideal sensor seeing those directions): a set in which the offset or an
  // element of W would have an sd above this many times the reading noise (nT per nT, one
  // reading) is refused as `degenerate`, naming the parameter and the direction the attitudes
  // do not reach. The seed's 18 attitudes give about 66 (offset z); a yaw sweep with pitch
  // within ±5° gives 10⁵ and more.
  double max_sd_per_noise = 300;
  // `auto`: a larger model is chosen only when it reduces the residuals more than chance would
  // at this level (an F test of the nested models on the same poses; docs/method.md).
  double model_alpha = 0.01;
  // Sanity bounds (as ArduPilot's compass calibrator has them): a result outside any of them is
  // reported not usable. Scale factors are the singular values of the matrix; a cross-axis
  // term is an off-diagonal element over the smaller of its two diagonal ones.
  double min_scale = 0.2, max_scale = 5.0;
  double max_cross_axis = 1.0;
  // The site's total field, when known: a fitted magnitude (det1) further from it than
  // field_tolerance (a fraction) is not usable; it is also the reference for the raw
  // readings' magnitude under the reference convention.
  std::optional<double> expected_field_nT;
  double field_tolerance = 0.2;

  // Empty when valid, else what is wrong ("FitOptions::max_iterations = 0, must be ≥ 1").
  std::optional<std::string> validate() const;
};

// A warning: a stable code for scripts, a message for people (docs/method.md lists the codes).
struct FitWarning {
  std::string code;  // e.g. "outliers_rejected", "poorly_determined", "scale_out_of_range"
  std::string message;
  bool operator==(const FitWarning&) const = default;
};

// How the fit went (after Ceres' Solver::Summary): what a script checks before it trusts the
// numbers, and what a person reads first.
struct FitSummary {
  std::string termination = "not run";  // "converged", or why not
  int iterations = 0;                   // solver iterations over all passes
  double initial_rms_nT = 0;            // residual RMS (one reading) at the direct fit's start
  double final_rms_nT = 0;              // and at the result, over the inliers
  double time_s = 0;
  int num_inliers = 0, num_outliers = 0;  // observations
  // False when a sanity bound failed (scale factors, cross-axis terms, field): `reasons` says
  // which. Other warnings leave a result usable.
  bool usable = false;
  std::vector<std::string> reasons;

  std::string brief() const;  // one line
};

struct ParameterSd {
  bool available = false;  // false when the covariance could not be computed (see warnings)
  Vec3 offset_nT = Vec3::Zero();
  Mat3 matrix = Mat3::Zero();
  double field_nT = 0;  // 0 under the reference convention: the magnitude was given
  double inclination_deg = 0;
};

struct VectorSolution {
  Vec3 field_vector_nT = Vec3::Zero();  // lab frame (x north = yaw zero, y east, z down)
  double inclination_deg = 0;
  double declination_deg = 0;             // east of the turntable's yaw zero
  Vec3 misalignment_deg = Vec3::Zero();   // rotations about sensor x, y, z (polar factor of A)
  Mat3 sensor_matrix = Mat3::Identity();  // A = W⁻¹: h = A·R(attitude)·m + b
  // The sensor's mounting on the table: the rotation Q of A = P·Q (P symmetric: its scale and
  // non-orthogonality), v_sensor = Q · v_table; and the sd of Q as a small rotation about the
  // table's x, y, z (from the fit's covariance; 0 when none could be given).
  Mat3 mount_rotation = Mat3::Identity();
  Vec3 mount_sd_deg = Vec3::Zero();
};

struct Calibration {
  Method method = Method::ellipsoid;
  int num_poses = 0;    // observations used (after rejection)
  int num_samples = 0;  // readings behind them
  Vec3 offset_nT = Vec3::Zero();
  Mat3 matrix = Mat3::Identity();  // corrected = matrix · (raw − offset)
  double field_nT = 0;
  FieldConvention field_convention = FieldConvention::det1;
  double residual_rms_nT =
      0;  // total-field residual (paper, ellipsoid) or vector residual (vector)
  double residual_max_nT = 0;
  std::vector<double> residuals_nT;   // per input observation, rejected ones included
  double noise_nT = 0;                // per-axis noise of one reading, as used for the sd
  std::string noise_source = "none";  // "residuals", "pose_spread" or "none"
  ParameterSd sd;
  std::vector<int> rejected;  // indices into the input of rejected observations
  std::vector<FitWarning> warnings;
  // `auto`: which model was chosen and why (the F tests against the smaller ones); else empty.
  std::string model_choice;
  std::optional<VectorSolution> vector;
  FitSummary summary;

  Vec3 apply(const Vec3& raw_nT) const { return matrix * (raw_nT - offset_nT); }
};

// Fits one session. Errors: bad_input (NaN/inf, invalid options), too_few_poses, degenerate
// (level, coplanar, narrow cone), unsupported (vector without attitudes), not_ellipsoid,
// not_converged — each with a message naming the reason.
Result<Calibration> fit(std::span<const Observation> observations, const FitOptions& options);

// The geometry checks fit() runs first; std::nullopt when the poses can determine the model.
std::optional<Error> check_pose_geometry(std::span<const Observation> observations, Method method);
// The information gate (FitOptions::max_sd_per_noise) fit() runs after them.
std::optional<Error> check_pose_information(std::span<const Observation> observations,
                                            const FitOptions& options);

}  // namespace magrig
