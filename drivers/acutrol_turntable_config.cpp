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
  auto axes = r.objects("axes", 3);
  for (size_t n = 0; n < axes.size(); ++n) {
    auto& a = c.axes[n];
    const double tilt_max = n == 0 ? 720 : 90;  // yaw may turn twice around; pitch and roll tilt
    axes[n].number("min_deg", a.min_deg, -tilt_max, tilt_max);
    axes[n].number("max_deg", a.max_deg, -tilt_max, tilt_max);
    axes[n].number("rate_deg_per_s", a.rate_deg_per_s, 1e-3, 1000);
    axes[n].number("acceleration_deg_per_s2", a.acceleration_deg_per_s2, 1e-3, 10000);
  }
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

class AcutrolTurntableDriver final : public TurntableDriver {
 public:
  explicit AcutrolTurntableDriver(AcutrolTurntableConfig c) : config_(std::move(c)) {
    rig_.axes = config_.axes;
    rig_.in_position_time = config_.in_position_time;
    rig_.pose_attempts = config_.pose_attempts;
    rig_.heartbeat_timeout = std::chrono::milliseconds(0);  // no watchdog to feed
    // Every attempt's reply timeout and backoff, two exchanges per setting, and a second more.
    rig_.call_bound = 2 * config_.max_attempts * (config_.reply_timeout + config_.backoff_max) +
                      std::chrono::seconds(1);
  }
  const RigDescription& rig() const override { return rig_; }
  std::unique_ptr<Turntable> make() const override {
    return std::make_unique<AcutrolTurntable>(config_);
  }

 private:
  AcutrolTurntableConfig config_;
  RigDescription rig_;
};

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
  return std::shared_ptr<const TurntableDriver>(std::make_shared<AcutrolTurntableDriver>(*c));
}

}  // namespace magrig::drivers
