#pragma once
// Optimal attitudes within a rig's reach (issue 12): the attitudes whose Fisher information
// for the fitted model is best by a stated criterion, found by an exchange algorithm over a grid
// of the reachable attitudes, refined continuously, from several random starts. Pure and
// deterministic (seeded).
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include "calib/calibration.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig {

// One turntable axis' reach. A yaw axis of 360° or more is a full turn; min == max fixes it
// (a two-axis table: roll 0).
struct AxisReach {
  double min_deg = -60;
  double max_deg = 60;
};

struct RigReach {
  AxisReach yaw{0, 360};
  AxisReach pitch{-60, 60};
  AxisReach roll{-60, 60};
};

// What the attitudes are chosen to make small, for an ideal sensor (W = I, b = 0) and one
// reading per pose of unit noise:
//   d       the generalised variance of all parameters (maximise log det of the information)
//   a       the sum of all parameters' variances (normalised units: offset and W alike)
//   offset  the sum of the three offset variances
enum class PlanCriterion { d, a, offset };
std::string_view to_string(PlanCriterion c);
std::optional<PlanCriterion> parse_plan_criterion(std::string_view name);

struct PlanRequest {
  int count = 18;
  RigReach reach;
  double inclination_deg = 57.4;  // the site's field direction in the lab
  double declination_deg = 0;
  Method model = Method::ellipsoid;  // ellipsoid or vector
  PlanCriterion criterion = PlanCriterion::d;
  int restarts = 8;
  std::uint64_t seed = 1;
  double total_field_nT = 50000;  // only scales the reported sd of W
};

struct Plan {
  std::vector<Attitude> attitudes;  // in the order found (not travel order)
  double log_det = 0;               // of the information, normalised units, unit noise
  double criterion = 0;             // the criterion's value (log det for d; a variance sum else)
  int restarts = 0;
  // sd per nT of noise, one reading per pose (Cramér–Rao, the ideal sensor).
  PredictedUncertainty sd_per_noise;
};

// Errors: bad_input (count below the model's parameters, an empty or inverted axis range, a
// model other than ellipsoid or vector); degenerate when the reach cannot determine the model
// (every attitude level, e.g.).
Result<Plan> plan_attitudes(const PlanRequest& request);

// Yaws turned by whole turns into the axis' range (planned yaws lie in [0, 360)): the same
// headings, where the table can go.
void keep_yaw_within(std::vector<Attitude>& attitudes, const AxisReach& yaw);

// The information criterion of a given set (for comparing a plan with paper-18 or with
// today's spread_attitudes on the same footing).
Result<Plan> evaluate_attitudes(std::vector<Attitude> attitudes, const PlanRequest& request);

// A sequential design (adaptive sessions): the attitude within the reach that, measured next
// beside `measured`, most improves the criterion — the planning grid searched, then refined
// continuously. For the ideal sensor at the site's field, as plan_attitudes. Errors: bad_input as
// plan_attitudes' (the count is not used).
Result<Attitude> next_attitude(const std::vector<Attitude>& measured, const PlanRequest& request);

}  // namespace magrig
