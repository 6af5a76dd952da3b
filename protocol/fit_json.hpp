#pragma once
// JSON forms of calibration results, shared by `magrigctl fit --json` and the daemon's API.
// Conventions (docs/api.md): units in key names, omit rather than send null.
#include <nlohmann/json.hpp>

#include "calib/calibration.hpp"
#include "calib/compensation.hpp"

namespace magrig::protocol {

nlohmann::json to_json(const Calibration& calibration);
nlohmann::json to_json(const SessionComparison& comparison);

}  // namespace magrig::protocol
