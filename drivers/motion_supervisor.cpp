#include "drivers/motion_supervisor.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <thread>

namespace magrig::drivers {
namespace {

std::string fmt(double v, int precision = 3) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.*f", precision, v);
  return buf;
}

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

std::optional<DeviceError> MotionSupervisor::state_error(const TurntableState& s) {
  if (s.emergency_stop)
    return device_error(DeviceErrc::emergency_stop, "turntable: emergency stop is active");
  if (s.heartbeat_lost)
    return device_error(DeviceErrc::heartbeat_lost,
                        "turntable: the table halted because the heartbeat lapsed");
  for (size_t n = 0; n < 3; ++n) {
    const auto& a = s.axes[n];
    if (a.fault || a.following_error)
      return device_error(DeviceErrc::axis_fault,
                          std::string("turntable: ") + kAxisNames[n] + " axis fault, error code " +
                              std::to_string(a.error_code) +
                              (a.following_error ? " (following error)" : ""));
    if (a.plus_limit || a.minus_limit)
      return device_error(DeviceErrc::limit_switch,
                          std::string("turntable: ") + kAxisNames[n] + " axis on its " +
                              (a.plus_limit ? "+" : "−") + " limit switch at " +
                              fmt(a.position_deg) + "°");
  }
  return std::nullopt;
}

Status MotionSupervisor::check_limits(const Attitude& t) const {
  const double v[3] = {t.yaw_deg, t.pitch_deg, t.roll_deg};
  for (size_t n = 0; n < 3; ++n) {
    const auto& l = settings_.axes[n];
    if (!std::isfinite(v[n]) || v[n] < l.min_deg || v[n] > l.max_deg)
      return device_error(DeviceErrc::out_of_range,
                          std::string("turntable: ") + kAxisNames[n] + " " + fmt(v[n], 2) +
                              "° is outside its limits [" + fmt(l.min_deg, 1) + ", " +
                              fmt(l.max_deg, 1) + "]°; nothing was moved");
  }
  return ok();
}

std::array<double, 3> MotionSupervisor::move_budget_s(const Attitude& from,
                                                      const Attitude& to) const {
  const double d[3] = {std::abs(to.yaw_deg - from.yaw_deg), std::abs(to.pitch_deg - from.pitch_deg),
                       std::abs(to.roll_deg - from.roll_deg)};
  std::array<double, 3> out{};
  for (size_t n = 0; n < 3; ++n) {
    const auto& l = settings_.axes[n];
    const double v = l.rate_deg_per_s, a = l.acceleration_deg_per_s2;
    const double t =
        d[n] >= v * v / a ? d[n] / v + v / a : 2 * std::sqrt(d[n] / a);  // trapezoid or triangle
    out[n] = settings_.move_time_margin * t +
             std::chrono::duration<double>(settings_.settle_allowance).count();
  }
  return out;
}

Status MotionSupervisor::home(const std::function<void()>& poll_hook) {
  if (auto s = port_.start_homing(); !s) return s;
  auto first = port_.read_state();
  if (!first) return first.error();
  const auto budget = move_budget_s(first->attitude(), Attitude{});
  const auto start = std::chrono::steady_clock::now();
  while (true) {
    std::this_thread::sleep_for(settings_.poll_period);
    if (poll_hook) poll_hook();
    auto st = port_.read_state();
    if (!st) return st.error();
    if (auto e = state_error(*st)) return *e;
    if (std::all_of(st->axes.begin(), st->axes.end(),
                    [](const AxisState& a) { return a.homed && !a.moving; }))
      return ok();
    const double elapsed = seconds_since(start);
    if (elapsed > *std::max_element(budget.begin(), budget.end())) {
      (void)port_.halt();
      return device_error(DeviceErrc::stuck_axis,
                          "turntable: homing did not finish in " + fmt(elapsed, 1) + " s");
    }
  }
}

DeviceResult<TurntableState> MotionSupervisor::move_to(const Attitude& target,
                                                       const std::atomic<bool>* cancel,
                                                       const std::function<void()>& poll_hook) {
  if (auto s = check_limits(target); !s) return s.error();
  if (cancel && cancel->load())
    return device_error(DeviceErrc::cancelled, "turntable: move cancelled before it began");
  auto st = port_.read_state();
  if (!st) return st.error();
  auto restored = port_.prepare_move();
  if (!restored) return restored.error();
  if (*restored) {
    st = port_.read_state();
    if (!st) return st.error();
  }
  if (auto e = state_error(*st)) return *e;
  const Attitude from = st->attitude();
  // From here every way out but arrival halts the table: it must not go on moving unwatched
  // (also when only some set-points were taken: a table that moves each axis as its demand
  // arrives may be moving already).
  auto halted = [&](DeviceError e) -> DeviceResult<TurntableState> {
    (void)port_.halt();
    // An error that comes with a cancellation is the cancellation's doing: an e-stop on another
    // connection opens the interlocks, and the next command here is refused for it.
    if (cancel && cancel->load() && e.code != DeviceErrc::cancelled)
      return device_error(DeviceErrc::cancelled,
                          "turntable: move cancelled; table halted (" + e.message + ")");
    return e;
  };
  if (auto s = port_.write_targets(target); !s) return halted(s.error());
  const double goal[3] = {target.yaw_deg, target.pitch_deg, target.roll_deg};
  const auto budget = move_budget_s(from, target);
  const auto start = std::chrono::steady_clock::now();
  while (true) {
    std::this_thread::sleep_for(settings_.poll_period);
    if (poll_hook) poll_hook();
    if (cancel && cancel->load())
      return halted(device_error(DeviceErrc::cancelled, "turntable: move cancelled; table halted"));
    st = port_.read_state();
    if (!st) return halted(st.error());
    if (auto e = state_error(*st)) return halted(*e);
    if (auto e = port_.move_lost()) return halted(*e);
    bool all_there = st->all_in_position;
    for (size_t n = 0; n < 3; ++n)
      all_there = all_there &&
                  std::abs(st->axes[n].position_deg - goal[n]) <= settings_.in_position_window_deg;
    if (all_there) return st;
    const double elapsed = seconds_since(start);
    for (size_t n = 0; n < 3; ++n) {
      const auto& a = st->axes[n];
      const bool there = std::abs(a.position_deg - goal[n]) <= settings_.in_position_window_deg;
      if (!there && elapsed > budget[n])
        return halted(device_error(DeviceErrc::stuck_axis,
                                   std::string("turntable: ") + kAxisNames[n] + " did not reach " +
                                       fmt(goal[n], 2) + "° in " + fmt(elapsed, 1) + " s (at " +
                                       fmt(a.position_deg, 3) + "°); table halted"));
    }
    // Every axis at its target but the controller not in position: bounded too, else a
    // controller that never says so would hold the move for ever.
    if (elapsed > *std::max_element(budget.begin(), budget.end())) {
      std::string axes;
      for (size_t n = 0; n < 3; ++n)
        if (!st->axes[n].in_position)
          axes += (axes.empty() ? "" : ", ") + std::string(kAxisNames[n]);
      return halted(device_error(DeviceErrc::stuck_axis,
                                 "turntable: at the target, but the controller did not report " +
                                     (axes.empty() ? std::string("the table") : axes) +
                                     " in position in " + fmt(elapsed, 1) + " s; table halted"));
    }
  }
}

}  // namespace magrig::drivers
