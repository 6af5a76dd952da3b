#pragma once
// The motion policy every table shares, over a small port that a protocol implements: limits
// checked before anything is written, a move's time budget from its trapezoid, the poll loop that
// watches for cancellation, faults, a controller that restarted under the move, arrival in
// position and a stuck axis — and halts the table on each of them. A protocol driver (Modbus,
// SCPI) supplies only the I/O; the behaviour the runner relies on is written once, here.
#include <array>
#include <atomic>
#include <chrono>
#include <functional>
#include <optional>

#include "drivers/device.hpp"

namespace magrig::drivers {

struct MotionSettings {
  std::array<AxisLimits, 3> axes;
  double in_position_window_deg = 0.01;  // |position − target| that counts as there
  // A move may take margin × its trapezoidal time plus the settle allowance before the axis
  // counts as stuck.
  double move_time_margin = 1.5;
  std::chrono::milliseconds settle_allowance{3000};
  std::chrono::milliseconds poll_period{20};
};

// One protocol's side of a table: I/O, no policy. Each call is one exchange (or a few) with the
// controller and returns what it said or a named DeviceError.
class TablePort {
 public:
  virtual ~TablePort() = default;
  // Positions, rates and status. A protocol without an in-position flag sets in_position (and
  // all_in_position) from its own rule.
  virtual DeviceResult<TurntableState> read_state() = 0;
  // Before a move, after a read_state (which reconnects if it must): restores whatever a
  // reconnect or a controller restart has undone (settings, drives enabled where they stand).
  // True when it wrote something, so that the state is read again.
  virtual DeviceResult<bool> prepare_move() = 0;
  // The three set-points, started together.
  virtual Status write_targets(const Attitude& target) = 0;
  virtual Status start_homing() = 0;
  virtual Status halt() = 0;
  // Polled during a move: an error when the controller lost the move (a new connection, or its
  // settings back at their power-on values).
  virtual std::optional<DeviceError> move_lost() = 0;
};

class MotionSupervisor {
 public:
  MotionSupervisor(MotionSettings settings, TablePort& port)
      : settings_(std::move(settings)), port_(port) {}

  // Every axis in position at `target`, or the error that stopped it; the table is halted on
  // every error after the set-points were written.
  DeviceResult<TurntableState> move_to(const Attitude& target, const std::atomic<bool>* cancel,
                                       const std::function<void()>& poll_hook);
  Status home(const std::function<void()>& poll_hook);

  // out_of_range naming the axis when `target` is outside the limits (or not finite).
  Status check_limits(const Attitude& target) const;
  // Time a move from `from` to `to` may take before it counts as stuck, per axis.
  std::array<double, 3> move_budget_s(const Attitude& from, const Attitude& to) const;
  // The latched condition that forbids moving, named (e-stop, heartbeat lapse, axis fault,
  // limit switch), if any.
  static std::optional<DeviceError> state_error(const TurntableState& s);

 private:
  MotionSettings settings_;
  TablePort& port_;
};

}  // namespace magrig::drivers
