// The `turntable` section for an ACUTROL-style SCPI table (docs/configuration.md,
// docs/drivers.md#acutrol), and the driver the registry makes of it.
#include "drivers/acutrol_turntable.hpp"

namespace magrig::drivers {
namespace {

using protocol::Reader;

// Every key but `driver`; finishes the nested objects and `r`, then checks what combines keys.
Result<AcutrolTurntableConfig, std::string> read_acutrol_turntable(Reader& r) {
  AcutrolTurntableConfig c;
  read_link_config(r, c.link);
  r.millis("reply_timeout_ms", c.reply_timeout, 1, 60000);
  r.integer("max_attempts", c.max_attempts, 1, 100);
  r.millis("backoff_initial_ms", c.backoff_initial, 1, 60000);
  r.millis("backoff_max_ms", c.backoff_max, 1, 600000);
  r.integer("pose_attempts", c.pose_attempts, 1, 100);
  r.number("in_position_tolerance_deg", c.in_position_tolerance_deg, 1e-6, 10);
  r.number("in_position_rate_deg_per_s", c.in_position_rate_deg_per_s, 1e-6, 100);
  r.millis("in_position_time_ms", c.in_position_time, 0, 600000);
  r.number("move_time_margin", c.move_time_margin, 1, 100);
  r.millis("settle_allowance_ms", c.settle_allowance, 0, 600000);
  r.millis("poll_period_ms", c.poll_period, 1, 10000);
  auto axes = read_axis_limits(r, c.axes);
  std::optional<Reader> commands = r.object("commands");
  if (commands) {
    auto& k = c.commands;
    for (auto [key, field] :
         {std::pair{"interlock_close", &k.interlock_close},
          std::pair{"interlock_open", &k.interlock_open},
          std::pair{"interlock_reset", &k.interlock_reset},
          std::pair{"mode_position", &k.mode_position}, std::pair{"mode_off", &k.mode_off},
          std::pair{"demand_position", &k.demand_position}, std::pair{"limit_rate", &k.limit_rate},
          std::pair{"limit_acceleration", &k.limit_acceleration},
          std::pair{"read_position", &k.read_position}, std::pair{"read_rate", &k.read_rate},
          std::pair{"query_error", &k.query_error}, std::pair{"identify", &k.identify},
          std::pair{"clear_status", &k.clear_status}}) {
      commands->text(key, *field);
      if (field->empty() || field->find_first_of("\r\n") != std::string::npos)
        commands->fail(key, "must be one line of text");
    }
  }
  std::optional<std::string> error;
  for (auto& a : axes)
    if (!error) error = a.finish();
  if (!error && commands) error = commands->finish();
  if (!error) error = r.finish();
  if (!error) error = c.validate();
  if (error) return *error;
  return c;
}

// What planning, forecasts and the runner know of this table.
RigDescription rig_of(const AcutrolTurntableConfig& c) {
  RigDescription rig;
  rig.axes = c.axes;
  rig.in_position_time = c.in_position_time;
  rig.pose_attempts = c.pose_attempts;
  rig.heartbeat_timeout = std::chrono::milliseconds(0);  // no watchdog to feed
  // Every attempt's reply timeout and backoff, two exchanges per setting, and a second more.
  rig.call_bound = 2 * c.max_attempts * (c.reply_timeout + c.backoff_max) + std::chrono::seconds(1);
  return rig;
}

}  // namespace

Result<AcutrolTurntableConfig, std::string> parse_acutrol_turntable(const nlohmann::json& section,
                                                                    const std::string& path) {
  Reader r(section, path);
  r.known("driver");
  return read_acutrol_turntable(r);
}

Result<std::shared_ptr<const TurntableDriver>, std::string> configure_acutrol_turntable(
    Reader& section) {
  auto c = read_acutrol_turntable(section);
  if (!c) return c.error();
  return std::shared_ptr<const TurntableDriver>(
      std::make_shared<ConfiguredTurntable<AcutrolTurntable, AcutrolTurntableConfig>>(*c,
                                                                                      rig_of(*c)));
}

}  // namespace magrig::drivers
