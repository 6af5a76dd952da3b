#pragma once
// Vectors and attitudes on the wire, and attitudes as input: the one encoding every message
// builder (protocol/messages.hpp, fit_json, plan_json) and the job spec use. Plain data only,
// so that the fuzz harnesses link it alone.
#include <nlohmann/json.hpp>
#include <string>

#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig::protocol {

// A vector on the wire: [x, y, z] (field_nT, offset_nT, …).
nlohmann::json vec_json(const Vec3& v);

// An attitude on the wire: [yaw, pitch, roll] in degrees, the one encoding of every reply and
// event (proto_major 2; before it STATUS and Table 5 sent {yaw, pitch, roll}).
nlohmann::json attitude_json(const Attitude& a);
// An attitude as input (job specs, schedule files, PLAN's attitudes): [yaw, pitch, roll], or
// the older {yaw_deg, pitch_deg, roll_deg} where an absent angle is 0. Finite numbers only; the
// error names `at` and what is wrong there.
Result<Attitude, std::string> parse_attitude(const nlohmann::json& j, const std::string& at);

}  // namespace magrig::protocol
