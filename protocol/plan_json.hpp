#pragma once
// JSON form of a planned (or named) schedule: ordered attitudes, predicted sd per nT of noise,
// predicted session time. Shared by `magrigctl plan --json` and the daemon's PLAN.
#include <nlohmann/json.hpp>

#include "calib/schedule_forecast.hpp"

namespace magrig::protocol {

nlohmann::json to_json(const SessionTime& time);  // {moves, settle, readings, total} in s
nlohmann::json to_json(const ScheduleForecast& forecast);
// {"plan": {...}, "compare": [{...}, ...]}
nlohmann::json to_json(const PlanComparison& comparison);
// What a plan was made for: {count, criterion, model, reach {yaw_deg, pitch_deg, roll_deg}
// as [min, max], site {inclination_deg, declination_deg}, timing {settle_s, discard, readings,
// sample_rate_hz}}.
nlohmann::json to_json(const PlanRequest& request, const SessionTiming& timing);

}  // namespace magrig::protocol
