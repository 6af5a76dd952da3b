#include "daemon/keepalive.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>

namespace magrig::daemon {

std::chrono::milliseconds keepalive_period(std::chrono::milliseconds heartbeat_timeout) {
  // Four feeds per timeout, so one late feed or a slow exchange does not trip it; never slower
  // than 4 Hz, since a controller restarted with its own default watchdog may be short.
  const auto quarter =
      heartbeat_timeout.count() > 0 ? heartbeat_timeout / 4 : std::chrono::milliseconds(250);
  return std::clamp(quarter, std::chrono::milliseconds(10), std::chrono::milliseconds(250));
}

Keepalive::Keepalive(drivers::Turntable& table, std::chrono::milliseconds period, AliveCheck alive)
    : table_(table), period_(period), alive_(std::move(alive)) {
  thread_ = std::thread([this] { loop(); });
}

Keepalive::~Keepalive() {
  {
    std::lock_guard lock(m_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void Keepalive::loop() {
  std::string stalled, feed_error;  // logged once per change, not per period
  std::unique_lock lock(m_);
  while (!cv_.wait_for(lock, period_, [&] { return stop_; })) {
    lock.unlock();
    const std::string why = alive_();
    if (why != stalled) {
      if (!why.empty())
        spdlog::error("not feeding the turntable's watchdog: {}; the table will halt", why);
      else
        spdlog::info("feeding the turntable's watchdog again");
      stalled = why;
    }
    if (why.empty() && table_.connected()) {
      auto fed = table_.heartbeat();
      const std::string failure = fed ? "" : fed.error().message;
      if (failure != feed_error) {  // once per change
        if (!failure.empty()) spdlog::warn("could not feed the turntable's watchdog: {}", failure);
        feed_error = failure;
      }
      if (fed) ++feeds_;
    }
    lock.lock();
  }
}

}  // namespace magrig::daemon
