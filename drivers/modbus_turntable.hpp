#pragma once
// The turntable over Modbus (libmodbus, TCP or RTU). The register map comes from configuration so
// a lab can point it at its own PLC or servo drives; the default map is docs/register-map.md.
// One instance owns one modbus_t. libmodbus contexts are not thread-safe, so every exchange holds
// the link mutex: the runner's thread moves the table while the keep-alive thread feeds the
// watchdog between the move's polls. A controller that comes back from a restart (a new
// connection, or its watchdog register no longer holding our value) gets its settings again
// (heartbeat timeout, rates, accelerations, soft limits) before anything moves.
#include <array>
#include <atomic>
#include <chrono>
#include <functional>
#include <mutex>
#include <optional>
#include <string>

#include "drivers/device.hpp"
#include "drivers/motion_supervisor.hpp"
#include "drivers/registry.hpp"

struct _modbus;  // libmodbus' modbus_t

namespace magrig::drivers {

struct RegisterMap {
  // Holding registers, 0-based.
  int global_control = 0;  // bit0 enable all, bit1 e-stop (latched), bit2 fault reset, bit3 start
  int global_status =
      1;  // bit0 e-stop, bit1 any fault, bit2 all in position, bit3 heartbeat lost, bit4 remote
  int heartbeat_counter = 2;     // incremented by the client
  int heartbeat_timeout_ms = 3;  // on expiry the table halts and sets status bit3
  int map_version = 4;
  int axis_base = 100;  // axis n block at axis_base + n·axis_stride
  int axis_stride = 20;
  // Offsets within an axis block.
  int axis_control = 0;  // bit0 enable, bit1 home, bit2 halt
  int axis_status = 1;  // bit0 enabled, bit1 moving, bit2 in position, bit3 homed, bit4 fault, bit5
                        // +limit, bit6 −limit, bit7 following error
  int axis_error = 2;
  int target = 4;  // int32, two registers
  int actual = 6;
  int velocity_limit = 8;
  int actual_velocity = 10;
  int acceleration = 12;
  int soft_min = 14;
  int soft_max = 16;
  bool high_word_first = true;  // order of the two registers of an int32
  double angle_lsb_deg = 1e-4;
  double velocity_lsb_deg_per_s = 1e-3;
  double acceleration_lsb_deg_per_s2 = 1e-2;
  int axis_block_registers() const { return soft_max + 2; }
};

struct ModbusTurntableConfig {
  enum class Transport { tcp, rtu };
  Transport transport = Transport::tcp;
  std::string host = "127.0.0.1";
  int port = 502;
  std::string device;  // RTU serial device
  int baud = 115200;
  char parity = 'N';
  int data_bits = 8, stop_bits = 1;
  int unit_id = 1;
  std::chrono::milliseconds response_timeout{500};
  std::chrono::milliseconds byte_timeout{100};
  // Reconnection: attempts per operation, with a backoff doubling from initial up to max.
  int max_attempts = 5;
  // A move that fails on the link (timeout, dropped connection, exception reply, framing) is
  // re-issued by the job runner up to this many times in all; then the job fails.
  int pose_attempts = 3;
  std::chrono::milliseconds backoff_initial{50};
  std::chrono::milliseconds backoff_max{2000};
  std::chrono::milliseconds poll_period{20};
  std::chrono::milliseconds heartbeat_timeout{
      2000};  // written to the table; 0 disables its watchdog
  double in_position_window_deg = 0.01;
  // A move may take margin × its trapezoidal time plus the settle allowance before the axis
  // counts as stuck.
  double move_time_margin = 1.5;
  std::chrono::milliseconds settle_allowance{3000};
  // turntable.in_position_time_ms: the controller's own settling between arriving and
  // reporting in position (its datasheet's in-position time). It does not drive the table; it
  // is the part of each move that session-time forecasts add to the trapezoid.
  std::chrono::milliseconds in_position_time{0};
  // turntable.expected_map_version: when set, a controller reporting another map_version is
  // refused at connect (bad_config), before anything is written.
  std::optional<int> expected_map_version;
  RegisterMap map;
  std::array<AxisLimits, 3> axes = {AxisLimits{-360, 360, 20, 40}, AxisLimits{-60, 60, 10, 20},
                                    AxisLimits{-60, 60, 10, 20}};
  std::optional<std::string> validate() const;
};

// The `turntable` section for this driver (registry name "modbus"; modbus_turntable_config.cpp).
// Absent keys keep their defaults; errors name the key and the rule.
Result<ModbusTurntableConfig, std::string> parse_modbus_turntable(
    const nlohmann::json& section, const std::string& path = "turntable");
Result<std::shared_ptr<const TurntableDriver>, std::string> configure_modbus_turntable(
    protocol::Reader& section);

struct LinkStats {
  long reconnects = 0;
  long retries = 0;
  long exceptions = 0;
  long timeouts = 0;
  long reconfigurations = 0;  // settings re-applied after a reconnect or a controller restart
};

// The runner's Turntable; its moves and homing are the MotionSupervisor's, over this class' own
// Modbus I/O as the TablePort (read_state and halt serve both).
class ModbusTurntable final : public Turntable, private TablePort {
 public:
  explicit ModbusTurntable(ModbusTurntableConfig config);
  ~ModbusTurntable() override;

  Status configure() override;
  Status activate() override;
  Status deactivate() override;
  Status home() override;
  DeviceResult<TurntableState> move_to(const Attitude& target) override;
  DeviceResult<TurntableState> read_state() override;
  Status halt() override;
  Status emergency_stop() override;
  Status reset_faults() override;
  Status heartbeat() override;
  bool connected() const override { return connected_; }
  void set_cancel_flag(const std::atomic<bool>* flag) override { cancel_ = flag; }
  void set_poll_hook(std::function<void()> hook) override { poll_hook_ = std::move(hook); }

  LinkStats link_stats() const {
    std::lock_guard lock(link_mutex_);
    return stats_;
  }
  // Time a move from `from` to `to` may take before it counts as stuck, per axis.
  std::array<double, 3> move_budget_s(const Attitude& from, const Attitude& to) const {
    return motion_.move_budget_s(from, to);
  }

 private:
  // TablePort
  DeviceResult<bool> prepare_move() override;
  Status write_targets(const Attitude& target) override;
  Status start_homing() override;
  std::optional<DeviceError> move_lost() override;

  Status connect();  // with the link mutex held
  void disconnect();
  // may_connect false: fail at once when there is no link (the heartbeat never reconnects).
  template <typename Op>
  Status with_link(const char* what, Op op, bool may_connect = true);
  Status apply_settings();  // map version check, watchdog, rates, accelerations, soft limits
  bool settings_stale() const;
  std::uint16_t watchdog_value() const;
  Status read_registers(int address, int count, std::uint16_t* out);
  Status write_register(int address, std::uint16_t value);
  Status write_int32(int address, std::int32_t value);
  std::int32_t int32_at(const std::uint16_t* regs) const;
  int axis_address(int axis, int offset) const {
    return config_.map.axis_base + axis * config_.map.axis_stride + offset;
  }

  ModbusTurntableConfig config_;
  mutable std::mutex link_mutex_;  // ctx_, stats_, heartbeat_, the generations
  _modbus* ctx_ = nullptr;
  std::atomic<bool> connected_{false};
  LinkStats stats_;
  std::uint16_t heartbeat_ = 0;
  std::uint16_t control_ = 0;     // last global control word written (enable bit kept)
  long link_generation_ = 0;      // +1 per connection made
  long applied_generation_ = -1;  // the connection our settings were written on
  int watchdog_register_ = -1;    // the heartbeat-timeout register as last read
  long move_generation_ = 0;      // the connection the current move was started on
  const std::atomic<bool>* cancel_ = nullptr;
  std::function<void()> poll_hook_;
  MotionSupervisor motion_;
};

}  // namespace magrig::drivers
