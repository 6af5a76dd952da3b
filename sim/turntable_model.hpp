#pragma once
// The simulated three-axis turntable's mechanics, independent of any wire format: trapezoidal
// motion per axis (rate and acceleration limits), settling with a small decaying overshoot, a
// little positioning error, soft and hard limits, homing, halt, emergency stop, heartbeat
// watchdog and injectable faults (axis fault, stuck axis, limit switch).
#include <array>
#include <cstdint>
#include <random>

namespace magrig::sim {

struct SimAxis {
  double position_deg = 0;  // true mechanical position
  double velocity_deg_per_s = 0;
  double target_deg = 0;  // set-point register (latched by start)
  double goal_deg = 0;    // where the axis is heading (latched target + positioning error)
  double rate_deg_per_s = 10, acceleration_deg_per_s2 = 20;
  double soft_min_deg = -360, soft_max_deg = 360;
  double hard_min_deg = -370, hard_max_deg = 370;
  bool enabled = false, moving = false, in_position = true, homed = false, fault = false;
  bool following_error = false, stuck = false, halting = false, homing = false;
  int limit_switch = 0;  // +1 / −1: a limit switch tripped (ctl `axis limit`); the axis stops
  int error_code = 0;
  // Settling: after arrival the position rings as A·e^(−t/τ)·cos(2πft) around the goal.
  double settle_time_s = 10, settle_amplitude_deg = 0;
  double ideal_position_deg = 0;  // trajectory without the ringing
};

class TurntableModel {
 public:
  explicit TurntableModel(std::uint64_t seed);
  void step(double dt_s);  // advance the mechanics
  void start();            // latch all set-points together (control bit3)
  void start_axis(int n);  // latch one axis' set-point (a controller that moves axes singly)
  void set_enabled(bool on);
  void emergency_stop(bool on);
  void reset_faults();
  void halt(int axis);
  void home(int axis);
  void heartbeat(std::uint16_t counter);
  void set_heartbeat_timeout_ms(int ms);
  void inject_axis_fault(int axis, int code);
  void set_stuck(int axis, bool stuck);
  void trip_limit_switch(int axis, int direction);  // 0 clears

  SimAxis& axis(int n) { return axes_[static_cast<size_t>(n)]; }
  const SimAxis& axis(int n) const { return axes_[static_cast<size_t>(n)]; }
  bool estop() const { return estop_; }
  bool heartbeat_lost() const { return heartbeat_lost_; }
  bool any_fault() const;
  bool all_in_position() const;
  bool any_moving() const;

  static constexpr double kInPositionWindowDeg = 0.005;
  static constexpr double kPositioningErrorSdDeg = 0.0015;

 private:
  void move_axis(SimAxis& a, double dt);
  void start_axis(int n, std::normal_distribution<double>& error);
  std::array<SimAxis, 3> axes_;
  bool estop_ = false, heartbeat_lost_ = false;
  int heartbeat_timeout_ms_ = 0;
  double since_heartbeat_s_ = 0;
  std::uint16_t last_counter_ = 0;
  std::mt19937_64 rng_;
};

}  // namespace magrig::sim
