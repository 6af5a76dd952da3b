#pragma once
// Fakes for testing the job runner in-process: a clock the test controls, a turntable and a
// magnetometer that keep the contracts of drivers/device.hpp strictly (a move needs an active
// table; latched faults refuse moves until a fault reset; a restarted controller loses its
// settings and says so once) and can be scripted to fail, and a recorder of the runner's events.
// The magnetometer reads the rig's physics (sim/physics) at the table's attitude, so the fits of
// a job run here are fits of real-looking data; each reading is stamped with the clock when it
// is taken, so a test can say when it had to be taken.
#include <gtest/gtest.h>
#include <stdlib.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "daemon/clock.hpp"
#include "drivers/device.hpp"
#include "sim/physics.hpp"

namespace magrig::testing {

// Virtual time: a wait costs the waiter well under a millisecond of real time and moves the
// clock on by what it asked for, so a settle of seconds or an operator who takes an hour runs
// in milliseconds, and what happened when is exact.
class TestClock final : public daemon::Clock {
 public:
  double now_s() const override { return now_s_.load(); }
  double monotonic_s() const override { return now_s_.load(); }  // virtual time never steps
  void wait(std::unique_lock<std::mutex>& lock, std::condition_variable& cv,
            double seconds) const override {
    cv.wait_for(lock, std::chrono::microseconds(200));
    advance(seconds);
  }
  void advance(double seconds) const {
    double t = now_s_.load();
    while (!now_s_.compare_exchange_weak(t, t + seconds)) {
    }
  }

 private:
  mutable std::atomic<double> now_s_{1.8e9};
};

using drivers::DeviceErrc;

class FakeTable final : public drivers::Turntable {
 public:
  struct Move {
    Attitude target;
    double started_s = 0, ended_s = 0;
    bool ok = false;
  };
  explicit FakeTable(const TestClock& clock, double rate_deg_per_s = 20)
      : clock_(clock), rate_deg_per_s_(rate_deg_per_s) {}

  // --- scripting ---
  // The next moves end with these errors, in order (the table does not move for them); or the
  // moves from the n-th on (0-based, counting every move_to call).
  void fail_next_moves(std::vector<DeviceErrc> errors) {
    std::lock_guard lock(m_);
    for (auto e : errors) failures_.push_back(e);
  }
  void fail_moves_from(size_t n, std::vector<DeviceErrc> errors) {
    std::lock_guard lock(m_);
    fail_from_move_ = n;
    later_failures_ = std::move(errors);
  }
  // The controller restarts with its power-on defaults (drives off, settings lost). The next
  // command is told `controller_reset`, once: by the driver contract (drivers/device.hpp) the
  // driver has then restored its settings and engaged the drives again where they were.
  void power_cycle() {
    std::lock_guard lock(m_);
    power_cycle_locked();
  }
  // The same, just before the n-th move (0-based, counting every move_to call) begins.
  void power_cycle_before_move(size_t n) {
    std::lock_guard lock(m_);
    cycle_before_move_ = n;
  }
  // An axis faults and latches; `cause_remains` keeps it latched through a fault reset.
  void latch_fault(int axis, bool cause_remains = false) {
    std::lock_guard lock(m_);
    state_.axes[axis].fault = true;
    state_.any_fault = true;
    fault_cause_remains_ = cause_remains;
    active_ = false;
  }
  // The table's own watchdog tripped (magrigd was silent longer than its timeout).
  void latch_heartbeat_lost() {
    std::lock_guard lock(m_);
    state_.heartbeat_lost = true;
    active_ = false;
  }
  int fault_resets() const {
    std::lock_guard lock(m_);
    return fault_resets_;
  }
  void remove_fault_cause() {
    std::lock_guard lock(m_);
    fault_cause_remains_ = false;
  }
  // Moves from the n-th on block (the table creeps) until released or cancelled.
  void hold_from_move(size_t n) {
    std::lock_guard lock(m_);
    hold_from_move_ = n;
  }
  // Moves block (the table creeps) until released or cancelled.
  void hold_moves(bool hold) {
    {
      std::lock_guard lock(m_);
      hold_ = hold;
    }
    cv_.notify_all();
  }
  void set_reachable(bool reachable) {
    std::lock_guard lock(m_);
    reachable_ = reachable;
    if (!reachable) connected_ = false;
  }

  // --- observation ---
  Attitude attitude() const {
    std::lock_guard lock(m_);
    return state_.attitude();
  }
  std::vector<Move> moves() const {
    std::lock_guard lock(m_);
    return moves_;
  }
  int halts() const {
    std::lock_guard lock(m_);
    return halts_;
  }
  int moves_in_progress() const { return in_move_.load(); }

  // --- drivers::Turntable ---
  drivers::Status configure() override {
    std::lock_guard lock(m_);
    if (!reachable_) return drivers::device_error(DeviceErrc::not_connected, "fake: unreachable");
    connected_ = true;
    return drivers::ok();
  }
  drivers::Status activate() override {
    std::lock_guard lock(m_);
    if (auto s = usable_locked(); !s) return s;
    if (!state_.latched_faults().empty())
      return drivers::device_error(DeviceErrc::axis_fault, "fake: faults latched");
    active_ = true;
    for (auto& a : state_.axes) a.enabled = true;
    return drivers::ok();
  }
  drivers::Status deactivate() override {
    std::lock_guard lock(m_);
    active_ = false;
    return drivers::ok();
  }
  drivers::Status home() override { return drivers::ok(); }
  drivers::DeviceResult<drivers::TurntableState> move_to(const Attitude& target) override {
    std::unique_lock lock(m_);
    if (cycle_before_move_ == moves_.size()) power_cycle_locked();
    if (fail_from_move_ == moves_.size())
      for (auto e : later_failures_) failures_.push_back(e);
    if (hold_from_move_ == moves_.size()) hold_ = true;
    if (auto s = usable_locked(); !s) {
      moves_.push_back({target, clock_.now_s(), clock_.now_s(), false});
      return s.error();
    }
    Move move{target, clock_.now_s(), 0, false};
    if (!failures_.empty()) {
      const auto e = failures_.front();
      failures_.pop_front();
      move.ended_s = clock_.now_s();
      moves_.push_back(move);
      if (e == DeviceErrc::axis_fault) {
        state_.axes[1].fault = state_.any_fault = true;
        active_ = false;
      }
      return drivers::device_error(e, "fake: scripted " + std::string(drivers::to_string(e)));
    }
    if (!active_) return drivers::device_error(DeviceErrc::command_refused, "fake: not active");
    if (!state_.latched_faults().empty())
      return drivers::device_error(DeviceErrc::axis_fault, "fake: faults latched");
    ++in_move_;
    while (hold_ && !(cancel_ && *cancel_)) {
      cv_.wait_for(lock, std::chrono::milliseconds(1));
      if (poll_hook_) poll_hook_();
    }
    --in_move_;
    if (cancel_ && *cancel_) {
      ++halts_;
      move.ended_s = clock_.now_s();
      moves_.push_back(move);
      return drivers::device_error(DeviceErrc::cancelled, "fake: move cancelled");
    }
    const Attitude from = state_.attitude();
    const double travel = std::max({std::abs(target.yaw_deg - from.yaw_deg),
                                    std::abs(target.pitch_deg - from.pitch_deg),
                                    std::abs(target.roll_deg - from.roll_deg)});
    clock_.advance(travel / rate_deg_per_s_ + 0.2);
    state_.axes[0].position_deg = target.yaw_deg;
    state_.axes[1].position_deg = target.pitch_deg;
    state_.axes[2].position_deg = target.roll_deg;
    state_.all_in_position = true;
    move.ended_s = clock_.now_s();
    move.ok = true;
    moves_.push_back(move);
    return state_;
  }
  drivers::DeviceResult<drivers::TurntableState> read_state() override {
    std::lock_guard lock(m_);
    if (!connected_) return drivers::device_error(DeviceErrc::not_connected, "fake: no link");
    return state_;
  }
  drivers::Status halt() override {
    std::lock_guard lock(m_);
    ++halts_;
    return drivers::ok();
  }
  drivers::Status emergency_stop() override {
    {
      std::lock_guard lock(m_);
      state_.emergency_stop = true;
      active_ = false;
    }
    cv_.notify_all();
    return drivers::ok();
  }
  drivers::Status reset_faults() override {
    std::lock_guard lock(m_);
    if (auto s = usable_locked(); !s) return s;
    ++fault_resets_;
    state_.emergency_stop = state_.heartbeat_lost = false;
    if (!fault_cause_remains_)
      for (auto& a : state_.axes) a.fault = false;
    state_.any_fault = !state_.latched_faults().empty();
    return drivers::ok();
  }
  drivers::Status heartbeat() override { return drivers::ok(); }
  bool connected() const override {
    std::lock_guard lock(m_);
    return connected_;
  }
  void set_cancel_flag(const std::atomic<bool>* flag) override { cancel_ = flag; }
  void set_poll_hook(std::function<void()> hook) override { poll_hook_ = std::move(hook); }

 private:
  void power_cycle_locked() {
    restarted_was_active_ = active_;
    active_ = false;
    restarted_ = true;
  }
  drivers::Status usable_locked() {
    if (!connected_) return drivers::device_error(DeviceErrc::not_connected, "fake: no link");
    if (restarted_) {  // told once, as a driver that notices the power-on defaults does
      restarted_ = false;
      active_ = restarted_was_active_;
      return drivers::device_error(DeviceErrc::controller_reset, "fake: controller restarted");
    }
    return drivers::ok();
  }

  const TestClock& clock_;
  const double rate_deg_per_s_;
  mutable std::mutex m_;
  std::condition_variable cv_;
  drivers::TurntableState state_;
  bool connected_ = false, active_ = false, restarted_ = false, hold_ = false;
  bool reachable_ = true, fault_cause_remains_ = false, restarted_was_active_ = false;
  size_t cycle_before_move_ = SIZE_MAX, fail_from_move_ = SIZE_MAX, hold_from_move_ = SIZE_MAX;
  std::vector<DeviceErrc> later_failures_;
  std::deque<DeviceErrc> failures_;
  std::vector<Move> moves_;
  int halts_ = 0, fault_resets_ = 0;
  std::atomic<int> in_move_{0};
  const std::atomic<bool>* cancel_ = nullptr;
  std::function<void()> poll_hook_;
};

// A three-axis magnetometer on the table: the sensor's own errors, and an iron block that the
// test (the operator) mounts and removes.
class FakeMagnetometer final : public drivers::Magnetometer {
 public:
  FakeMagnetometer(const TestClock& clock, const FakeTable& table, double rate_hz = 50,
                   std::uint64_t seed = 7)
      : clock_(clock), table_(table), rate_hz_(rate_hz), rng_(seed) {
    std::mt19937_64 r(seed);
    sensor_ = sim::random_sensor(r);
    iron_ = sim::with_iron(sensor_, sim::random_iron_block(r));
  }
  // What a read does next, in order: an error, or readings that drift `drift_nT` per reading,
  // or with `spikes` of them (every third from the second on) off by spike_nT on every axis.
  struct Next {
    std::optional<DeviceErrc> error;
    double drift_nT = 0;
    int spikes = 0;
    double spike_nT = 5000;
  };
  void script(std::vector<Next> next) {
    std::lock_guard lock(m_);
    for (auto& n : next) next_.push_back(n);
  }
  void mount_iron(bool on) {
    std::lock_guard lock(m_);
    iron_on_ = on;
  }
  void set_noise(double sigma_nT) {
    std::lock_guard lock(m_);
    noise_nT_ = sigma_nT;
  }
  // Every reading the same, whatever the attitude (a frozen instrument).
  void freeze(bool frozen) {
    std::lock_guard lock(m_);
    frozen_ = frozen;
  }
  void set_down(bool down) {  // the link is gone; open() fails until it is back
    std::lock_guard lock(m_);
    down_ = down;
  }
  // The cable pulled once `reads` reads have been answered: the next read loses the link, and
  // it stays down (the probe reading at connect is the first read).
  void unplug_after(int reads) {
    std::lock_guard lock(m_);
    unplug_after_ = reads;
  }
  // Every reading returned to the runner, as it was stamped.
  std::vector<double> stamps_s() const {
    std::lock_guard lock(m_);
    return stamps_s_;
  }
  int reads() const {
    std::lock_guard lock(m_);
    return reads_;
  }
  int opens() const {
    std::lock_guard lock(m_);
    return opens_;
  }
  const sim::SensorModel& sensor(bool with_iron) const { return with_iron ? iron_ : sensor_; }
  static constexpr double kNoise_nT = 1.0;  // per reading and axis, unless set_noise()

  drivers::Status open() override {
    std::lock_guard lock(m_);
    if (down_) return drivers::device_error(DeviceErrc::not_connected, "fake: no such device");
    open_ = true;
    ++opens_;
    return drivers::ok();
  }
  drivers::Status configure() override { return drivers::ok(); }
  double resolution_nT() const override { return 0.1; }
  drivers::DeviceResult<std::vector<drivers::FieldSample>> read(
      int n, int discard, std::chrono::milliseconds timeout) override {
    std::lock_guard lock(m_);
    ++reads_;
    if (unplug_after_ && reads_ > *unplug_after_ && !down_) {
      down_ = true;
      open_ = false;
      return drivers::device_error(DeviceErrc::connection_lost, "fake: unplugged");
    }
    if (!open_ || down_) return drivers::device_error(DeviceErrc::not_connected, "fake: not open");
    Next next;
    if (!next_.empty()) {
      next = next_.front();
      next_.pop_front();
    }
    if (next.error) {
      if (*next.error == DeviceErrc::timeout)
        clock_.advance(std::chrono::duration<double>(timeout).count());
      if (*next.error == DeviceErrc::connection_lost) open_ = false;
      return drivers::device_error(
          *next.error, "fake: scripted " + std::string(drivers::to_string(*next.error)));
    }
    const Vec3 m = sim::SiteField{}.vector_lab_nT();
    const Vec3 truth = frozen_
                           ? Vec3(12000, -3000, 41000)
                           : sim::true_reading(iron_on_ ? iron_ : sensor_, m, table_.attitude());
    std::normal_distribution<double> noise(0, noise_nT_);
    std::vector<drivers::FieldSample> out;
    for (int i = 0; i < n + discard; ++i) {
      clock_.advance(1 / rate_hz_);
      if (i < discard) continue;
      const int kept = i - discard;
      Vec3 v = truth;
      if (!frozen_)
        v += magrig::sim::draw_xyz([&] { return noise(rng_); }) +
             Vec3::Constant(next.drift_nT * kept);
      if (kept % 3 == 1 && kept / 3 < next.spikes) v += Vec3::Constant(next.spike_nT);
      for (int a = 0; a < 3; ++a) v[a] = std::round(v[a] / 0.1) * 0.1;
      const auto t = std::chrono::system_clock::time_point(
          std::chrono::duration_cast<std::chrono::system_clock::duration>(
              std::chrono::duration<double>(clock_.now_s())));
      out.push_back({t, v});
      stamps_s_.push_back(clock_.now_s());
    }
    return out;
  }
  void close() override {
    std::lock_guard lock(m_);
    open_ = false;
  }
  // The serial it answers with (as an HMR2300 answers *dd#); none: it cannot say one.
  void set_serial(std::optional<std::string> serial) {
    std::lock_guard lock(m_);
    serial_ = std::move(serial);
  }
  drivers::DeviceResult<std::optional<std::string>> serial_number() override {
    std::lock_guard lock(m_);
    return serial_;
  }

 private:
  const TestClock& clock_;
  const FakeTable& table_;
  const double rate_hz_;
  std::optional<std::string> serial_;
  mutable std::mutex m_;
  std::mt19937_64 rng_;
  sim::SensorModel sensor_, iron_;
  bool iron_on_ = false, open_ = false, down_ = false, frozen_ = false;
  double noise_nT_ = kNoise_nT;
  std::deque<Next> next_;
  std::vector<double> stamps_s_;
  int reads_ = 0, opens_ = 0;
  std::optional<int> unplug_after_;
};

// The runner's events as they come, and a wait (in real time, bounded) for one that matches.
class EventLog {
 public:
  std::function<void(const nlohmann::json&)> sink() {
    return [this](const nlohmann::json& e) {
      {
        std::lock_guard lock(m_);
        events_.push_back(e);
      }
      cv_.notify_all();
    };
  }
  // The first event from index `from` on that matches; nullopt after `limit` of real time.
  std::optional<nlohmann::json> await(const std::function<bool(const nlohmann::json&)>& pred,
                                      std::chrono::seconds limit = std::chrono::seconds(15)) {
    std::unique_lock lock(m_);
    std::optional<nlohmann::json> found;
    cv_.wait_for(lock, limit, [&] {
      for (; seen_ < events_.size(); ++seen_)
        if (pred(events_[seen_])) {
          found = events_[seen_++];
          return true;
        }
      return false;
    });
    return found;
  }
  std::vector<nlohmann::json> all() const {
    std::lock_guard lock(m_);
    return events_;
  }

 private:
  mutable std::mutex m_;
  std::condition_variable cv_;
  std::vector<nlohmann::json> events_;
  size_t seen_ = 0;
};

// A fresh directory for one test, removed afterwards.
struct ScratchDir {
  std::string path;
  ScratchDir() {
    std::string t = (std::filesystem::temp_directory_path() / "magrig-runner-XXXXXX").string();
    path = ::mkdtemp(t.data()) ? t : "";
  }
  ~ScratchDir() {
    if (!path.empty()) std::filesystem::remove_all(path);
  }
};

}  // namespace magrig::testing
