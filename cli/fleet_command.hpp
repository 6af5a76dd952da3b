#pragma once
// magrigctl fleet: the lab's PostgreSQL, read-only (docs/fleet.md). Jobs of every rig, and every
// calibration of one unit on any rig.
#include <iosfwd>
#include <optional>
#include <string>

namespace magrig::cli {

struct FleetArgs {
  std::string what;  // jobs | sensor
  // libpq's connection string (the PG* environment fills what it leaves out); never a password.
  std::string conninfo;
  std::string password_file;  // the reader's password, chmod 600 (or ~/.pgpass, PGPASSFILE)
  std::optional<std::string> rig, since;
  std::string serial;
  bool json = false;
};

// 0 answered (also with no rows) · 2 usage · 4 PostgreSQL unreachable or refusing · 1 the query
// failed (a schema this magrigctl does not know, a missing view).
int run_fleet(const FleetArgs& args, std::ostream& out, std::ostream& err);

}  // namespace magrig::cli
