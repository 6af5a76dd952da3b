#pragma once
// systemd integration: READY=1 once the configuration is loaded and the sockets listen (not when
// the hardware answers: a missing rig must not block boot), STATUS= lines as the state changes,
// WATCHDOG=1 from the io loop itself (a hung loop stops the pings and systemd restarts the
// service), and sockets passed by socket activation. Without systemd every call does nothing.
#include <boost/asio.hpp>
#include <functional>
#include <memory>
#include <string>

namespace magrig::daemon {

class ServiceManager {
 public:
  explicit ServiceManager(boost::asio::io_context& io);
  void ready(const std::string& status);
  void status(const std::string& status);
  void stopping();
  // WATCHDOG=1 is sent only while this says the rest of the daemon is alive.
  void set_alive_check(std::function<bool()> alive) { alive_ = std::move(alive); }
  // The listening socket systemd passed under this FileDescriptorName, or -1.
  static int activated_socket(const std::string& name);

 private:
  void schedule_watchdog();
  boost::asio::steady_timer timer_;
  std::chrono::microseconds watchdog_period_{0};
  std::string last_status_;
  std::function<bool()> alive_;
};

}  // namespace magrig::daemon
