#pragma once
// What every device driver shares: named errors and the two device interfaces the job runner sees.
// A Turntable commands; a Magnetometer only reads (ros2_control's actuator / sensor split).
// Hardware objects are neither copyable nor movable: one owner per physical device.
#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig::drivers {

enum class DeviceErrc {
  not_connected,     // no link (yet, or given up after the configured attempts)
  timeout,           // the device did not answer in time
  connection_lost,   // the link broke (EPIPE, ECONNRESET, ...) and could not be restored
  modbus_exception,  // the device answered with a Modbus exception
  framing,           // bytes that are not a valid record
  out_of_range,      // a command beyond a configured limit; nothing was sent
  axis_fault,        // an axis reports a fault
  limit_switch,      // an axis is on a hardware limit switch
  stuck_axis,        // an axis did not reach its target in the time its motion needs
  emergency_stop,    // the emergency stop is active
  heartbeat_lost,    // the table stopped because our heartbeat lapsed
  bad_config,        // a configuration value cannot work
  io_error,          // any other operating-system error
  cancelled,         // the caller cancelled the operation (abort, emergency stop)
  controller_reset,  // the controller came back with its power-on settings (restarted)
  command_refused,   // the controller refused a command; its error queue said why
};

// Worth issuing the same command again: the link or the controller's state was lost, not the
// table faulted. The driver has already reconnected (with backoff) and re-applies its settings.
constexpr bool is_retryable(DeviceErrc c) {
  return c == DeviceErrc::timeout || c == DeviceErrc::connection_lost ||
         c == DeviceErrc::not_connected || c == DeviceErrc::modbus_exception ||
         c == DeviceErrc::framing || c == DeviceErrc::io_error || c == DeviceErrc::controller_reset;
}

constexpr std::string_view to_string(DeviceErrc c) {
  switch (c) {
    case DeviceErrc::not_connected:
      return "not_connected";
    case DeviceErrc::timeout:
      return "timeout";
    case DeviceErrc::connection_lost:
      return "connection_lost";
    case DeviceErrc::modbus_exception:
      return "modbus_exception";
    case DeviceErrc::framing:
      return "framing";
    case DeviceErrc::out_of_range:
      return "out_of_range";
    case DeviceErrc::axis_fault:
      return "axis_fault";
    case DeviceErrc::limit_switch:
      return "limit_switch";
    case DeviceErrc::stuck_axis:
      return "stuck_axis";
    case DeviceErrc::emergency_stop:
      return "emergency_stop";
    case DeviceErrc::heartbeat_lost:
      return "heartbeat_lost";
    case DeviceErrc::bad_config:
      return "bad_config";
    case DeviceErrc::io_error:
      return "io_error";
    case DeviceErrc::cancelled:
      return "cancelled";
    case DeviceErrc::controller_reset:
      return "controller_reset";
    case DeviceErrc::command_refused:
      return "command_refused";
  }
  return "?";
}

struct DeviceError {
  DeviceErrc code;
  std::string message;
};

template <typename T>
using DeviceResult = Result<T, DeviceError>;
using Status = DeviceResult<std::monostate>;
inline Status ok() {
  return std::monostate{};
}
inline DeviceError device_error(DeviceErrc code, std::string message) {
  return {code, std::move(message)};
}

inline constexpr std::array<const char*, 3> kAxisNames = {"yaw", "pitch", "roll"};

struct AxisState {
  double position_deg = 0;
  double velocity_deg_per_s = 0;
  bool enabled = false, moving = false, in_position = false, homed = false, fault = false;
  bool plus_limit = false, minus_limit = false, following_error = false;
  int error_code = 0;
};

struct TurntableState {
  std::array<AxisState, 3> axes;  // yaw (outer), pitch (middle), roll (inner)
  bool emergency_stop = false, any_fault = false, all_in_position = false, heartbeat_lost = false,
       remote = false;
  Attitude attitude() const {
    return {axes[0].position_deg, axes[1].position_deg, axes[2].position_deg};
  }
  // The latched faults by stable name ("emergency_stop", "heartbeat_lost", "pitch.axis_fault",
  // "roll.limit_switch", "yaw.following_error"); empty when none.
  std::vector<std::string> latched_faults() const {
    std::vector<std::string> out;
    if (emergency_stop) out.emplace_back("emergency_stop");
    if (heartbeat_lost) out.emplace_back("heartbeat_lost");
    for (size_t n = 0; n < 3; ++n) {
      const std::string axis = kAxisNames[n];
      if (axes[n].fault) out.push_back(axis + ".axis_fault");
      if (axes[n].following_error) out.push_back(axis + ".following_error");
      if (axes[n].plus_limit || axes[n].minus_limit) out.push_back(axis + ".limit_switch");
    }
    return out;
  }
};

// One axis' reach and motion as the table is configured to move it.
struct AxisLimits {
  double min_deg = -60, max_deg = 60;
  double rate_deg_per_s = 10;
  double acceleration_deg_per_s2 = 20;
};

// What magrigd knows of a table whatever its protocol.
struct RigDescription {
  std::array<AxisLimits, 3> axes;  // yaw (outer), pitch, roll (inner)
  // The controller's own settling between arriving and reporting in position: the part of each
  // move that session-time forecasts add to the trapezoid.
  std::chrono::milliseconds in_position_time{0};
  // A move that fails on the link is issued up to this many times in all; then the job fails.
  int pose_attempts = 3;
  // The table's watchdog, fed by the keep-alive thread; zero when it has none (nothing is fed).
  std::chrono::milliseconds heartbeat_timeout{0};
  // The longest one call may take while it reconnects (every attempt's timeout and backoff): how
  // long the runner may be silent in one before the daemon counts it as wedged.
  std::chrono::milliseconds call_bound{10000};
};

// Lifecycle: configure() opens the link and reads state but moves nothing; activate() copies the
// actual positions into the set-points and enables the drives, so enabling never jumps;
// deactivate() disables them. move_to() needs an active table.
class Turntable {
 public:
  Turntable() = default;
  Turntable(const Turntable&) = delete;
  Turntable& operator=(const Turntable&) = delete;
  virtual ~Turntable() = default;

  virtual Status configure() = 0;
  virtual Status activate() = 0;
  virtual Status deactivate() = 0;
  virtual Status home() = 0;
  // Synchronised move of all three axes; returns once every axis is in position, or an error
  // (limits are checked before anything is written; a stuck axis halts the table).
  virtual DeviceResult<TurntableState> move_to(const Attitude& target) = 0;
  virtual DeviceResult<TurntableState> read_state() = 0;
  virtual Status halt() = 0;
  virtual Status emergency_stop() = 0;
  // Clears the table's latched faults (the fault-reset command, e-stop bit released). A fault
  // whose cause remains (an axis still on its limit switch) stays latched.
  virtual Status reset_faults() = 0;
  // Feeds the table's watchdog. Never connects: a table we are not connected to is not fed.
  // Safe to call from another thread while a move runs (the keep-alive thread does).
  virtual Status heartbeat() = 0;
  // Whether the link is up now (no I/O).
  virtual bool connected() const = 0;
  // While *flag is true a running move_to() halts the table and returns `cancelled`.
  virtual void set_cancel_flag(const std::atomic<bool>* flag) = 0;
  // Called on every poll of a move or homing, on the caller's thread (its sign of life).
  virtual void set_poll_hook(std::function<void()> hook) = 0;
};

struct FieldSample {
  std::chrono::system_clock::time_point time;
  Vec3 field_nT;
};

class Magnetometer {
 public:
  Magnetometer() = default;
  Magnetometer(const Magnetometer&) = delete;
  Magnetometer& operator=(const Magnetometer&) = delete;
  virtual ~Magnetometer() = default;

  virtual Status open() = 0;
  virtual Status configure() = 0;
  // The smallest step between two readings (the instrument's quantum): a spread of one step is
  // noise, not a spike.
  virtual double resolution_nT() const = 0;
  // n readings, the first `discard` of them dropped (settling after set/reset), within timeout.
  virtual DeviceResult<std::vector<FieldSample>> read(int n, int discard,
                                                      std::chrono::milliseconds timeout) = 0;
  // The instrument's own serial number, after configure(); nullopt for an instrument that has
  // no way to say it (the job spec's `sensors.ID.serial` then names it).
  virtual DeviceResult<std::optional<std::string>> serial_number() {
    return std::optional<std::string>{};
  }
  virtual void close() = 0;
};

}  // namespace magrig::drivers
