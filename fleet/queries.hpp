#pragma once
// What `magrigctl fleet` asks the fleet's PostgreSQL, through the documented views, on a
// read-only connection. Each answer is JSON, one object per row.
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "fleet/pg.hpp"

namespace magrig::fleet {

// Jobs of every rig (or one), updated at or after `since` (an ISO date or time PostgreSQL reads,
// e.g. 2026-12-01), oldest first.
PgResultOr<nlohmann::json> fleet_jobs(PgConnection& db, const std::optional<std::string>& rig,
                                      const std::optional<std::string>& since);

// Every calibration of the unit with this serial on any rig, oldest first: one object per job
// and sensor, its sessions' offsets with their sd, and its Table 5 rows.
PgResultOr<nlohmann::json> fleet_sensor(PgConnection& db, const std::string& serial);

}  // namespace magrig::fleet
