// The `turntable` section of magrigd.json for the Modbus table (docs/configuration.md,
// docs/register-map.md), and the driver the registry makes of it.
#include "drivers/modbus_turntable.hpp"

namespace magrig::drivers {
namespace {

using protocol::Reader;

// Reads every key of the Modbus table except `driver`; finishes the nested objects and `r`
// itself, then checks what combines keys.
Result<ModbusTurntableConfig, std::string> read_modbus_turntable(Reader& r) {
  ModbusTurntableConfig c;
  std::string transport = "tcp", parity = "N";
  r.choice("transport", transport, {"tcp", "rtu"});
  c.transport = transport == "tcp" ? ModbusTurntableConfig::Transport::tcp
                                   : ModbusTurntableConfig::Transport::rtu;
  r.text("host", c.host);
  r.integer("port", c.port, 1, 65535);
  r.text("device", c.device);
  r.integer("baud", c.baud, 1200, 4000000);
  r.choice("parity", parity, {"N", "E", "O"});
  c.parity = parity[0];
  r.integer("data_bits", c.data_bits, 5, 8);
  r.integer("stop_bits", c.stop_bits, 1, 2);
  r.integer("unit_id", c.unit_id, 0, 247);
  r.millis("response_timeout_ms", c.response_timeout, 1, 60000);
  r.millis("byte_timeout_ms", c.byte_timeout, 1, 60000);
  r.integer("max_attempts", c.max_attempts, 1, 100);
  r.integer("pose_attempts", c.pose_attempts, 1, 100);
  r.millis("backoff_initial_ms", c.backoff_initial, 1, 60000);
  r.millis("backoff_max_ms", c.backoff_max, 1, 600000);
  r.millis("poll_period_ms", c.poll_period, 1, 10000);
  r.millis("heartbeat_timeout_ms", c.heartbeat_timeout, 0, 65535);
  r.number("in_position_window_deg", c.in_position_window_deg, 1e-6, 10);
  r.number("move_time_margin", c.move_time_margin, 1, 100);
  r.millis("settle_allowance_ms", c.settle_allowance, 0, 600000);
  r.millis("in_position_time_ms", c.in_position_time, 0, 600000);
  int expected_version = 0;
  r.integer("expected_map_version", expected_version, 0, 65535);
  if (r.has("expected_map_version")) c.expected_map_version = expected_version;

  std::optional<Reader> map = r.object("register_map");
  std::optional<Reader> axis_offsets;
  if (map) {
    auto& m = c.map;
    map->integer("global_control", m.global_control, 0, 65535);
    map->integer("global_status", m.global_status, 0, 65535);
    map->integer("heartbeat_counter", m.heartbeat_counter, 0, 65535);
    map->integer("heartbeat_timeout_ms", m.heartbeat_timeout_ms, 0, 65535);
    map->integer("map_version", m.map_version, 0, 65535);
    map->integer("axis_base", m.axis_base, 0, 65535);
    map->integer("axis_stride", m.axis_stride, 1, 1000);
    std::string order = m.high_word_first ? "high_first" : "low_first";
    map->choice("word_order", order, {"high_first", "low_first"});
    m.high_word_first = order == "high_first";
    map->number("angle_lsb_deg", m.angle_lsb_deg, 1e-9, 1);
    map->number("velocity_lsb_deg_per_s", m.velocity_lsb_deg_per_s, 1e-9, 1);
    map->number("acceleration_lsb_deg_per_s2", m.acceleration_lsb_deg_per_s2, 1e-9, 1);
    if (auto o = map->object("axis")) axis_offsets.emplace(*o);
    if (axis_offsets) {
      for (auto [key, field] :
           {std::pair{"control", &m.axis_control}, std::pair{"status", &m.axis_status},
            std::pair{"error", &m.axis_error}, std::pair{"target", &m.target},
            std::pair{"actual", &m.actual}, std::pair{"velocity_limit", &m.velocity_limit},
            std::pair{"actual_velocity", &m.actual_velocity},
            std::pair{"acceleration", &m.acceleration}, std::pair{"soft_min", &m.soft_min},
            std::pair{"soft_max", &m.soft_max}})
        axis_offsets->integer(key, *field, 0, 999);
    }
  }
  auto axes = read_axis_limits(r, c.axes);
  std::vector<const Reader*> children;
  if (map) children.push_back(&*map);
  if (axis_offsets) children.push_back(&*axis_offsets);
  for (auto& a : axes) children.push_back(&a);
  std::optional<std::string> error;
  for (auto* child : children)
    if (!error) error = child->finish();
  if (!error) error = r.finish();
  if (!error) error = c.validate();
  if (error) return *error;
  return c;
}

// What planning, forecasts and the runner know of this table.
RigDescription rig_of(const ModbusTurntableConfig& c) {
  RigDescription rig;
  rig.axes = c.axes;
  rig.in_position_time = c.in_position_time;
  rig.pose_attempts = c.pose_attempts;
  rig.heartbeat_timeout = c.heartbeat_timeout;
  // Every attempt's response timeout and backoff, and a second for the rest.
  rig.call_bound = c.max_attempts * (c.response_timeout + c.backoff_max) + std::chrono::seconds(1);
  return rig;
}

}  // namespace

Result<ModbusTurntableConfig, std::string> parse_modbus_turntable(const nlohmann::json& section,
                                                                  const std::string& path) {
  Reader r(section, path);
  return read_modbus_turntable(r);
}

Result<std::shared_ptr<const TurntableDriver>, std::string> configure_modbus_turntable(
    Reader& section) {
  auto c = read_modbus_turntable(section);
  if (!c) return c.error();
  return std::shared_ptr<const TurntableDriver>(
      std::make_shared<ConfiguredTurntable<ModbusTurntable, ModbusTurntableConfig>>(*c,
                                                                                    rig_of(*c)));
}

}  // namespace magrig::drivers
