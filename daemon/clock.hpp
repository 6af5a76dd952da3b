#pragma once
// Where the runner's time comes from: its stamps (events, poses, session clocks) and its waits
// (settling, back-off between samplings, polling for an operator or for work). magrigd uses the
// system's clock; the in-process tests give the runner one they control, so that a settle of
// seconds or an operator who takes an hour costs them milliseconds, and they can say exactly
// when a reading had to arrive.
#include <chrono>
#include <condition_variable>
#include <mutex>

namespace magrig::daemon {

class Clock {
 public:
  virtual ~Clock() = default;
  // Seconds since the Unix epoch (what the store and the events carry).
  virtual double now_s() const = 0;
  // Seconds on a clock that never steps (an NTP correction moves now_s, not this): what waits
  // and durations are measured on.
  virtual double monotonic_s() const = 0;
  // Waits on cv, with lock held, until notified or `seconds` of this clock have passed (either
  // may come first; callers re-check what they wait for).
  virtual void wait(std::unique_lock<std::mutex>& lock, std::condition_variable& cv,
                    double seconds) const = 0;
};

class SystemClock final : public Clock {
 public:
  double now_s() const override {
    return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch())
        .count();
  }
  double monotonic_s() const override {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch())
        .count();
  }
  void wait(std::unique_lock<std::mutex>& lock, std::condition_variable& cv,
            double seconds) const override {
    cv.wait_for(lock, std::chrono::duration<double>(seconds));  // on the steady clock
  }
};

inline const Clock& system_clock() {
  static const SystemClock clock;
  return clock;
}

}  // namespace magrig::daemon
