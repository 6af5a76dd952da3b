#pragma once
// Adaptive sessions (issue 12, item 5): after each pose, fit what is measured; stop when every
// axis' offset sd is at most the target (or the budget is spent), else measure next the attitude
// that most reduces the offset's variance given the attitudes measured so far. Pure: the daemon's
// runner and the Monte Carlo tests run the same decision.
#include <optional>
#include <span>
#include <string>

#include "calib/calibration.hpp"
#include "calib/pose_planner.hpp"

namespace magrig {

struct StopRule {
  double offset_sd_nT = 1;  // every axis' reported sd at most this
  int max_poses = 100;
};

struct AdaptiveDecision {
  std::optional<Attitude> next;  // empty: stop
  // "target_met", "max_poses", "no_attitude" (stopped) or "continuing".
  std::string reason;
  // The fit's sd with its noise taken as the larger of the residuals' and the readings' spread
  // within poses (per reading), when the fit has an sd.
  std::optional<Vec3> offset_sd_nT;
  double noise_nT = 0;
  std::string fit_note;  // why there is no sd (the fit's error), when there is none
};

// observations: the session's calibration poses so far, each with its encoder attitude.
// planning: the rig's reach and the site's field, and the model (ellipsoid or vector); the
// criterion used is the offset's (A-optimal on the three offsets).
AdaptiveDecision adaptive_decision(std::span<const Observation> observations,
                                   const FitOptions& fit_options, const PlanRequest& planning,
                                   const StopRule& stop);

}  // namespace magrig
