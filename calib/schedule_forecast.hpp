#pragma once
// What a schedule promises on a rig before anything moves (issue 12): its attitudes in the
// order of least travel, the sd of every parameter per nT of noise, and the session's time. A
// plan is forecast beside the schedules it replaces (today's generated set, paper-18), on the
// same footing. Pure.
#include <string>
#include <vector>

#include "calib/pose_order.hpp"
#include "calib/pose_planner.hpp"
#include "calib/result.hpp"

namespace magrig {

struct ScheduleForecast {
  std::string name;                   // "plan 18 (d, ellipsoid)", "paper-18", "generated 18"
  std::vector<Attitude> attitudes;    // in visiting order
  PredictedUncertainty sd_per_noise;  // one reading per pose, per nT of noise
  double log_det = 0;
  double travel_as_given_s = 0;  // before ordering
  PoseOrder order;               // of the attitudes as given (order.order indexes them)
  SessionTime time;              // of the ordered attitudes
};

// An evaluated set of attitudes (plan_attitudes' or evaluate_attitudes' result) ordered and
// timed on the rig from `start`.
ScheduleForecast forecast_schedule(std::string name, const Plan& evaluated, const RigMotion& motion,
                                   const SessionTiming& timing, const Attitude& start = {0, 0, 0});

struct PlanComparison {
  ScheduleForecast plan;
  std::vector<ScheduleForecast> compare;  // generated N, paper-18 (when the reach holds them)
};

// The plan for `request`, and beside it today's generated set of the same count and paper-18,
// all with yaws turned into the yaw axis' range, ordered and timed. Errors as plan_attitudes'.
Result<PlanComparison> plan_and_compare(const PlanRequest& request, const RigMotion& motion,
                                        const SessionTiming& timing,
                                        const Attitude& start = {0, 0, 0});

}  // namespace magrig
