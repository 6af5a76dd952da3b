#include "cli/fleet_command.hpp"

#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "fleet/queries.hpp"

namespace magrig::cli {
namespace {

std::string fixed(const nlohmann::json& v, int digits) {
  if (!v.is_number()) return "-";
  char b[40];
  std::snprintf(b, sizeof b, "%.*f", digits, v.get<double>());
  return b;
}

void print_jobs(const nlohmann::json& rows, std::ostream& out) {
  for (const auto& r : rows) {
    out << r.value("rig", "") << " job " << r.value("job", 0L) << "  " << r.value("state", "")
        << "  " << r.value("updated", "") << "  " << r.value("schedule_name", "") << "  "
        << r.value("poses", 0L) << " poses, " << r.value("readings", 0L) << " readings";
    const std::string reason = r.value("reason", "");
    if (!reason.empty()) out << "  (" << reason << ")";
    out << "\n";
  }
}

void print_sensor(const nlohmann::json& rows, std::ostream& out) {
  for (const auto& r : rows) {
    out << r.value("serial", "") << "  " << r.value("rig", "") << " job " << r.value("job", 0L)
        << " sensor " << r.value("sensor", "") << "  " << r.value("state", "") << "  "
        << r.value("updated", "") << "\n";
    const nlohmann::json sessions = r.value("sessions", nlohmann::json::object());
    for (auto it = sessions.begin(); it != sessions.end(); ++it) {
      const nlohmann::json& s = *it;
      const nlohmann::json off = s.value("offset_nT", nlohmann::json::array());
      const nlohmann::json sd = s.value("offset_sd_nT", nlohmann::json::array());
      out << "  " << it.key() << " " << s.value("method", "") << "  offset";
      for (size_t k = 0; k < 3; ++k)
        out << " " << fixed(k < off.size() ? off[k] : nlohmann::json(), 1) << "±"
            << fixed(k < sd.size() ? sd[k] : nlohmann::json(), 2);
      out << " nT  noise " << fixed(s.value("noise_nT", nlohmann::json()), 2) << " nT  residual "
          << fixed(s.value("residual_rms_nT", nlohmann::json()), 2) << " nT\n";
    }
    const nlohmann::json table5 = r.value("table5", nlohmann::json::array());
    if (!table5.empty()) out << "  Table 5: " << table5.size() << " validation rows\n";
  }
}

}  // namespace

int run_fleet(const FleetArgs& a, std::ostream& out, std::ostream& err) {
  if (auto why = fleet::check_conninfo(a.conninfo)) {
    err << "magrigctl fleet: --conninfo: " << *why << "\n";
    return 2;
  }
  auto db = fleet::PgConnection::open(
      {a.conninfo, a.password_file, "magrigctl fleet", /*read_only=*/true, 10, 60, {}});
  if (!db) {
    err << "magrigctl fleet: " << db.error() << "\n";
    return 4;
  }
  auto rows = a.what == "jobs" ? fleet::fleet_jobs(*db.value(), a.rig, a.since)
                               : fleet::fleet_sensor(*db.value(), a.serial);
  if (!rows) {
    err << "magrigctl fleet " << a.what << ": " << rows.error() << "\n";
    return 1;
  }
  if (a.json)
    out << rows.value().dump() << "\n";
  else if (a.what == "jobs")
    print_jobs(rows.value(), out);
  else
    print_sensor(rows.value(), out);
  return 0;
}

}  // namespace magrig::cli
