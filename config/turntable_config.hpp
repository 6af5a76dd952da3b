#pragma once
// The `turntable` section of magrigd.json → ModbusTurntableConfig (docs/register-map.md).
#include <nlohmann/json.hpp>

#include "calib/result.hpp"
#include "drivers/modbus_turntable.hpp"

namespace magrig::config {

// Absent keys keep their defaults. Errors name the key and the rule.
Result<drivers::ModbusTurntableConfig, std::string> parse_turntable(
    const nlohmann::json& section, const std::string& path = "turntable");

}  // namespace magrig::config
