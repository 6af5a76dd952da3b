#pragma once
// The turntable's watchdog is fed from a thread of its own, whatever the runner is doing (idle,
// waiting hours for the operator, moving, settling, sampling, fitting), but only while magrigd
// is alive: each feed needs the io loop and the runner to have reported recently (Liveness). A
// stalled daemon stops feeding, and the table's watchdog trips, as it is there to do.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include "drivers/device.hpp"

namespace magrig::daemon {

// A thread's sign of life: beat() from its loops; before a call that blocks for a known bound
// (a magnetometer read, a fit), busy_for(bound). Alive while the last beat is younger than the
// staleness limit or the declared bound has not passed.
class Liveness {
 public:
  using Clock = std::chrono::steady_clock;
  void beat() { last_beat_ = Clock::now().time_since_epoch().count(); }
  void busy_for(Clock::duration bound) {
    busy_until_ = (Clock::now() + bound).time_since_epoch().count();
    beat();
  }
  // The same, but never shortening a bound already declared: several sensors read at once,
  // each declaring its own.
  void busy_at_least_for(Clock::duration bound) {
    const auto until = (Clock::now() + bound).time_since_epoch().count();
    auto current = busy_until_.load();
    while (current < until && !busy_until_.compare_exchange_weak(current, until)) {
    }
    beat();
  }
  bool alive(Clock::duration stale_after) const {
    const auto now = Clock::now().time_since_epoch().count();
    return now - last_beat_.load() < stale_after.count() || now < busy_until_.load();
  }
  // How long since the last beat (for the log).
  double silent_s() const {
    return std::chrono::duration<double>(Clock::now().time_since_epoch() -
                                         Clock::duration(last_beat_.load()))
        .count();
  }

 private:
  std::atomic<Clock::rep> last_beat_{Clock::now().time_since_epoch().count()};
  std::atomic<Clock::rep> busy_until_{0};
};

class Keepalive {
 public:
  // alive: whether every part that must be alive is (checked before each feed); it returns a
  // reason when not. period: between feeds (a quarter of the table's watchdog timeout or less).
  using AliveCheck = std::function<std::string()>;  // "" when alive
  Keepalive(drivers::Turntable& table, std::chrono::milliseconds period, AliveCheck alive);
  ~Keepalive();
  Keepalive(const Keepalive&) = delete;
  Keepalive& operator=(const Keepalive&) = delete;
  long feeds() const { return feeds_; }

 private:
  void loop();
  drivers::Turntable& table_;
  std::chrono::milliseconds period_;
  AliveCheck alive_;
  std::mutex m_;
  std::condition_variable cv_;
  bool stop_ = false;
  std::atomic<long> feeds_{0};
  std::thread thread_;
};

// The feed period for a table watchdog timeout (0: off; the controller may still have one).
std::chrono::milliseconds keepalive_period(std::chrono::milliseconds heartbeat_timeout);

}  // namespace magrig::daemon
