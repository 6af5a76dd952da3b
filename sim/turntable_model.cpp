#include "sim/turntable_model.hpp"

#include <algorithm>
#include <cmath>

namespace magrig::sim {
namespace {
constexpr double kSettleTau_s = 0.12, kSettleFreq_hz = 4.0;
constexpr double kSettleMinTime_s = 0.25;  // in position only after ringing has faded this long
}  // namespace

TurntableModel::TurntableModel(std::uint64_t seed) : rng_(seed) {
  axes_[0].soft_min_deg = -360, axes_[0].soft_max_deg = 360, axes_[0].hard_min_deg = -370,
  axes_[0].hard_max_deg = 370;
  for (int n : {1, 2}) {
    axes_[static_cast<size_t>(n)].soft_min_deg = -60,
    axes_[static_cast<size_t>(n)].soft_max_deg = 60;
    axes_[static_cast<size_t>(n)].hard_min_deg = -65,
    axes_[static_cast<size_t>(n)].hard_max_deg = 65;
  }
}

bool TurntableModel::any_fault() const {
  return std::any_of(axes_.begin(), axes_.end(), [](const SimAxis& a) { return a.fault; });
}
bool TurntableModel::all_in_position() const {
  return std::all_of(axes_.begin(), axes_.end(), [](const SimAxis& a) { return a.in_position; });
}
bool TurntableModel::any_moving() const {
  return std::any_of(axes_.begin(), axes_.end(), [](const SimAxis& a) { return a.moving; });
}

void TurntableModel::start() {
  // One distribution for the three axes, as always: the draws (and so every seeded run) stay.
  std::normal_distribution<double> error(0, kPositioningErrorSdDeg);
  for (int n = 0; n < 3; ++n) start_axis(n, error);
}

void TurntableModel::start_axis(int n) {
  std::normal_distribution<double> error(0, kPositioningErrorSdDeg);
  start_axis(n, error);
}

void TurntableModel::start_axis(int n, std::normal_distribution<double>& error) {
  if (estop_ || heartbeat_lost_) return;
  auto& a = axis(n);
  if (a.fault) return;
  if (a.target_deg < a.soft_min_deg || a.target_deg > a.soft_max_deg) {
    a.fault = true;
    a.error_code = 2;  // target beyond soft limit
    return;
  }
  a.halting = false;
  a.goal_deg = a.target_deg + std::clamp(error(rng_), -0.004, 0.004);
  if (std::abs(a.goal_deg - a.position_deg) > 1e-9) {
    a.moving = true;
    a.in_position = false;
  }
}

void TurntableModel::set_enabled(bool on) {
  for (auto& a : axes_) a.enabled = on;
}

void TurntableModel::emergency_stop(bool on) {
  if (!on) return;  // latched: only a fault reset clears it
  estop_ = true;
  for (auto& a : axes_) {
    a.velocity_deg_per_s = 0;
    a.ideal_position_deg = a.position_deg;
    a.settle_amplitude_deg = 0;
    a.moving = false;
    a.in_position = false;
  }
}

void TurntableModel::reset_faults() {
  estop_ = false;
  heartbeat_lost_ = false;
  since_heartbeat_s_ = 0;
  for (auto& a : axes_) {
    a.fault = false;
    a.following_error = false;
    a.error_code = 0;
    if (!a.moving) a.in_position = std::abs(a.position_deg - a.target_deg) < kInPositionWindowDeg;
  }
}

void TurntableModel::halt(int n) {
  auto& a = axis(n);
  if (a.moving) a.halting = true;
}

void TurntableModel::home(int n) {
  auto& a = axis(n);
  a.target_deg = 0;
  a.goal_deg = 0;
  a.homing = true;
  a.halting = false;
  if (std::abs(a.position_deg) > 1e-9) {
    a.moving = true;
    a.in_position = false;
  } else {
    a.homed = true;
  }
}

void TurntableModel::heartbeat(std::uint16_t counter) {
  if (counter != last_counter_) since_heartbeat_s_ = 0;
  last_counter_ = counter;
}

void TurntableModel::set_heartbeat_timeout_ms(int ms) {
  heartbeat_timeout_ms_ = ms;
  since_heartbeat_s_ = 0;
}

void TurntableModel::inject_axis_fault(int n, int code) {
  auto& a = axis(n);
  a.fault = true;
  a.error_code = code;
}

void TurntableModel::set_stuck(int n, bool stuck) {
  axis(n).stuck = stuck;
}

void TurntableModel::trip_limit_switch(int n, int direction) {
  auto& a = axis(n);
  a.limit_switch = direction;
  a.stuck = direction != 0;  // the switch cuts the drive: the axis stays where it is
}

void TurntableModel::move_axis(SimAxis& a, double dt) {
  const bool may_move = a.enabled && !a.fault && !estop_ && !heartbeat_lost_ && !a.stuck;
  double& p = a.ideal_position_deg;
  double& v = a.velocity_deg_per_s;
  if (a.moving) {
    const double amax = a.acceleration_deg_per_s2;
    if (!may_move || a.halting) {
      // Decelerate to rest where we are (a stuck axis simply does not move).
      if (a.stuck) v = 0;
      const double dv = std::min(std::abs(v), amax * dt);
      v -= std::copysign(dv, v);
      p += v * dt;
      if (std::abs(v) < 1e-9) {
        v = 0;
        if (a.halting || !a.enabled) {
          a.moving = false;
          a.halting = false;
          a.goal_deg = p;
        }
      }
    } else {
      const double d = a.goal_deg - p;
      const double stopping = v * v / (2 * amax);
      const double dir = d >= 0 ? 1.0 : -1.0;
      if (std::abs(d) <= stopping + std::abs(v) * dt && v * dir > 0)
        v -= dir * std::min(std::abs(v), amax * dt);  // braking
      else
        v = std::clamp(v + dir * amax * dt, -a.rate_deg_per_s, a.rate_deg_per_s);
      const double next = p + v * dt;
      if ((a.goal_deg - next) * dir <= 0 || (std::abs(d) < 1e-6 && std::abs(v) < amax * dt)) {
        // Arrived: ring about the goal with an amplitude growing with the arrival speed.
        a.settle_amplitude_deg = std::min(0.02, 0.004 + 0.002 * std::abs(v));
        p = a.goal_deg;
        v = 0;
        a.moving = false;
        a.settle_time_s = 0;
        if (a.homing) {
          a.homing = false;
          a.homed = true;
        }
      } else {
        p = next;
      }
    }
  }
  if (!a.moving) a.settle_time_s += dt;
  const double ring = a.moving
                          ? 0.0
                          : a.settle_amplitude_deg * std::exp(-a.settle_time_s / kSettleTau_s) *
                                std::cos(2 * 3.14159265358979 * kSettleFreq_hz * a.settle_time_s);
  a.position_deg = p + ring;
  a.in_position = !a.moving && !a.fault && !estop_ && a.settle_time_s >= kSettleMinTime_s &&
                  std::abs(a.position_deg - a.target_deg) < kInPositionWindowDeg;
  if (a.position_deg > a.hard_max_deg || a.position_deg < a.hard_min_deg) {
    a.fault = true;
    a.error_code = 3;  // hard limit
  }
}

void TurntableModel::step(double dt) {
  if (heartbeat_timeout_ms_ > 0) {
    since_heartbeat_s_ += dt;
    if (since_heartbeat_s_ * 1000 > heartbeat_timeout_ms_ && !heartbeat_lost_) {
      heartbeat_lost_ = true;
      for (auto& a : axes_) a.halting = a.moving;
    }
  }
  // Substeps keep the trapezoid exact enough whatever the caller's loop period.
  const int n = std::max(1, static_cast<int>(std::ceil(dt / 0.002)));
  for (int i = 0; i < n; ++i)
    for (auto& a : axes_) move_axis(a, dt / n);
}

}  // namespace magrig::sim
