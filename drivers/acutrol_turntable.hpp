#pragma once
// A rate table commanded in ASCII/SCPI, as Acutronic's ACUTROL controllers are (the command
// subset of ACUTROL3000 TM-8004; docs/drivers.md#acutrol): over TCP (TM-9384C's port 9878) or a
// serial line, one LF-ended line per exchange, axes 1–3 = yaw, pitch, roll. Settings never
// reply, so after each the driver reads the controller's error queue and every non-zero entry is
// a named error. There is no status word: an axis is in position when it is within a tolerance
// of its demand and its rate is below a threshold, and the faults the controller queues are
// latched here until reset_faults(). No heartbeat exists (heartbeat() does nothing); the
// emergency stop opens every interlock. A controller that restarts drops the connection and
// comes back with its interlocks open: a move under way is lost (controller_reset), and the next
// one restores limits, interlocks and position mode first. Every command is a template of
// AcutrolCommands, so a firmware variant is a configuration, not a fork.
#include <array>
#include <atomic>
#include <chrono>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

#include "drivers/byte_link.hpp"
#include "drivers/device.hpp"
#include "drivers/motion_supervisor.hpp"
#include "drivers/registry.hpp"

namespace magrig::drivers {

// {axis} is replaced by 1–3, {value} by a number in degrees (per second, per second²).
struct AcutrolCommands {
  std::string interlock_close = ":Interlock:Close {axis}";
  std::string interlock_open = ":Interlock:Open {axis}";
  std::string interlock_reset = ":Interlock:Reset";
  std::string mode_position = ":Mode:Position {axis}";
  std::string mode_off = ":Mode:Off {axis}";
  std::string demand_position = ":Demand:Position {axis},{value}";
  std::string limit_rate = ":Limit:Rate P,{axis},{value}";
  std::string limit_acceleration = ":Limit:Acceleration P,{axis},{value}";
  std::string read_position = ":Read:Position? {axis}";
  std::string read_rate = ":Read:Rate? {axis}";
  std::string query_error = ":Query:Error?";
  std::string identify = "*IDN?";
  std::string clear_status = "*CLS";
};

struct AcutrolTurntableConfig {
  LinkConfig link{LinkConfig::Transport::tcp, "", 9600, "127.0.0.1", 9878};
  std::chrono::milliseconds reply_timeout{1000};
  // Reconnection: attempts per exchange, with a backoff doubling from initial up to max.
  int max_attempts = 3;
  std::chrono::milliseconds backoff_initial{100};
  std::chrono::milliseconds backoff_max{2000};
  int pose_attempts = 3;  // a move failing on the link is issued this many times in all
  // In position: |position − demand| ≤ tolerance and |rate| ≤ rate threshold.
  double in_position_tolerance_deg = 0.01;
  double in_position_rate_deg_per_s = 0.05;
  std::chrono::milliseconds in_position_time{0};  // the controller's settling, for forecasts
  double move_time_margin = 1.5;
  std::chrono::milliseconds settle_allowance{3000};
  std::chrono::milliseconds poll_period{20};
  std::array<AxisLimits, 3> axes = {AxisLimits{-360, 360, 20, 40}, AxisLimits{-60, 60, 10, 20},
                                    AxisLimits{-60, 60, 10, 20}};
  AcutrolCommands commands;
  std::optional<std::string> validate() const;
};

class AcutrolTurntable final : public Turntable, private TablePort {
 public:
  explicit AcutrolTurntable(AcutrolTurntableConfig config);
  ~AcutrolTurntable() override;

  Status configure() override;
  Status activate() override;
  Status deactivate() override;
  Status home() override;
  DeviceResult<TurntableState> move_to(const Attitude& target) override;
  DeviceResult<TurntableState> read_state() override;
  Status halt() override;
  Status emergency_stop() override;
  Status reset_faults() override;
  Status heartbeat() override { return ok(); }  // the controller has no watchdog to feed
  bool connected() const override { return connected_; }
  void set_cancel_flag(const std::atomic<bool>* flag) override { cancel_ = flag; }
  void set_poll_hook(std::function<void()> hook) override { poll_hook_ = std::move(hook); }

  long reconnects() const {
    std::lock_guard lock(mutex_);
    return generation_ > 0 ? generation_ - 1 : 0;
  }

 private:
  // TablePort
  DeviceResult<bool> prepare_move() override;
  Status write_targets(const Attitude& target) override;
  Status start_homing() override;
  std::optional<DeviceError> move_lost() override;

  std::string command(const std::string& tmpl, int axis, double value = 0) const;
  // One line out and, when replies > 0, one line back split at ';' into exactly that many
  // fields; reconnects (with backoff) and retries on link errors. With the mutex held.
  DeviceResult<std::vector<std::string>> exchange(const std::string& line, std::size_t replies);
  // A settings line, then the error queue read until empty: its first entry is the error.
  Status set(const std::string& line);
  std::optional<DeviceError> drain_errors(const std::string& after);
  void latch(int code, const std::string& text);
  Status apply_settings();  // with the mutex held: limits, after a new connection
  Status engage();          // with the mutex held: interlocks closed, position mode, hold here
  DeviceResult<TurntableState> read_state_locked();
  std::optional<DeviceError> move_lost_locked() const;

  AcutrolTurntableConfig config_;
  mutable std::mutex mutex_;  // the link and everything below: the e-stop may come from anywhere
  ByteLink link_;
  std::string pending_;  // bytes after the last line read
  std::atomic<bool> connected_{false};
  long generation_ = 0;           // +1 per connection made
  long applied_generation_ = -1;  // the connection our limits were written on
  long move_generation_ = 0;
  bool active_ = false;  // activate()d: a restored connection is engaged again
  std::array<double, 3> demand_deg_{0, 0, 0};
  bool homing_ = false;
  // Faults the controller queued (read once, so kept here) until reset_faults().
  std::array<AxisState, 3> latched_{};
  bool estop_latched_ = false;
  const std::atomic<bool>* cancel_ = nullptr;
  std::function<void()> poll_hook_;
  MotionSupervisor motion_;
};

// The `turntable` section for this driver (registry name "acutrol"; acutrol_turntable_config.cpp).
Result<AcutrolTurntableConfig, std::string> parse_acutrol_turntable(
    const nlohmann::json& section, const std::string& path = "turntable");
Result<std::shared_ptr<const TurntableDriver>, std::string> configure_acutrol_turntable(
    protocol::Reader& section);

}  // namespace magrig::drivers
