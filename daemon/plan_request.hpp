#pragma once
// PLAN: a plan for the rig of the configuration (its axes' reach, rates and accelerations, the
// site's field, the instrument's rate), beside today's generated set and paper-18, each ordered
// and timed. Read-only; computed on a worker (a vector plan of 100 poses takes seconds).
#include <nlohmann/json.hpp>
#include <string>

#include "calib/result.hpp"
#include "config/daemon_config.hpp"

namespace magrig::daemon {

struct PlanRefusal {
  std::string code;  // bad_request, or unplannable (the reach cannot determine the model)
  std::string message;
};

// body: {count, criterion, model, restarts, seed, settle_s, samples_per_pose,
// discard_per_pose}, each optional (18, d, ellipsoid, 8, 1, 0.5 s, the configuration's). The
// reply's body: {request, plan, compare} as `magrigctl plan --json` prints it.
// delivered_hz: the instrument's rate as measured (0: the configuration's).
Result<nlohmann::json, PlanRefusal> plan_reply(const nlohmann::json& body,
                                               const config::DaemonConfig& config,
                                               double delivered_hz = 0);

}  // namespace magrig::daemon
