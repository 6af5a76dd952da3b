#pragma once
// JSON form of a planned (or named) schedule: ordered attitudes, predicted sd per nT of noise,
// predicted session time. Shared by `magrigctl plan --json` and, later, the daemon's PLAN.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "calib/pose_order.hpp"
#include "calib/pose_planner.hpp"

namespace magrig::protocol {

// One schedule as planned for a rig: its attitudes in visiting order and what they promise.
struct ScheduleForecast {
  std::string name;                   // "plan 18 (d, ellipsoid)", "paper-18", "generated 18"
  std::vector<Attitude> attitudes;    // in visiting order
  PredictedUncertainty sd_per_noise;  // one reading per pose, per nT of noise
  double log_det = 0;
  double travel_as_given_s = 0;  // before ordering
  PoseOrder order;               // of the attitudes as given (order.order indexes them)
  SessionTime time;              // of the ordered attitudes
};

nlohmann::json to_json(const ScheduleForecast& forecast);

}  // namespace magrig::protocol
