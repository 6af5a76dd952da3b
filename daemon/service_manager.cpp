#include "daemon/service_manager.hpp"

#include <systemd/sd-daemon.h>

#include <cstdlib>
#include <cstring>

namespace magrig::daemon {

ServiceManager::ServiceManager(boost::asio::io_context& io) : timer_(io) {
  uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) > 0 && usec > 0) {
    watchdog_period_ = std::chrono::microseconds(usec / 2);  // ping twice per period
    schedule_watchdog();
  }
}

void ServiceManager::schedule_watchdog() {
  timer_.expires_after(watchdog_period_);
  timer_.async_wait([this](const boost::system::error_code& ec) {
    if (ec) return;
    // From the io loop, and only while the runner's thread is alive too: a daemon with a hung
    // runner is restarted by systemd like one with a hung loop.
    if (!alive_ || alive_()) sd_notify(0, "WATCHDOG=1");
    schedule_watchdog();
  });
}

void ServiceManager::ready(const std::string& s) {
  last_status_ = s;
  sd_notify(0, ("READY=1\nSTATUS=" + s).c_str());
}

void ServiceManager::status(const std::string& s) {
  if (s == last_status_) return;
  last_status_ = s;
  sd_notify(0, ("STATUS=" + s).c_str());
}

void ServiceManager::stopping() {
  timer_.cancel();
  sd_notify(0, "STOPPING=1\nSTATUS=stopping");
}

int ServiceManager::activated_socket(const std::string& name) {
  char** names = nullptr;
  const int n = sd_listen_fds_with_names(0, &names);
  int fd = -1;
  for (int i = 0; i < n; ++i) {
    if (fd < 0 && names && names[i] && name == names[i]) fd = SD_LISTEN_FDS_START + i;
    if (names) std::free(names[i]);
  }
  std::free(names);
  return fd;
}

}  // namespace magrig::daemon
