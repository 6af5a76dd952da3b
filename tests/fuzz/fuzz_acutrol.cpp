// The ACUTROL driver against a controller that answers anything: each line the driver sends
// with a query in it gets the next line of the input as its reply (settings get none, as the
// manual says), and the connection closes when the input runs out. Through configure, activate,
// a move, read_state, halt, e-stop and reset, the driver must return a result or a named error
// for each — never crash, hang or read outside what it was sent — and every state it returns
// must hold finite positions.
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include "drivers/acutrol_turntable.hpp"

using namespace magrig::drivers;

namespace {

int listen_any(int* port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd, 4) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0)
    std::abort();
  *port = ntohs(a.sin_port);
  return fd;
}

void check(const magrig::drivers::DeviceResult<TurntableState>& st) {
  if (!st) {
    if (st.error().message.empty()) std::abort();  // every error says what
    return;
  }
  for (const auto& a : st->axes)
    if (!std::isfinite(a.position_deg) || !std::isfinite(a.velocity_deg_per_s)) std::abort();
}

void check(const Status& s) {
  if (!s && s.error().message.empty()) std::abort();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<std::string> replies(1);
  for (std::size_t i = 0; i < size; ++i) {
    if (data[i] == '\n')
      replies.emplace_back();
    else
      replies.back() += static_cast<char>(data[i]);
  }
  int port = 0;
  const int listener = listen_any(&port);
  std::thread server([&] {
    timeval tv{0, 30000};  // a driver that sends nothing more: stop waiting for it
    const int fd = ::accept4(listener, nullptr, nullptr, SOCK_CLOEXEC);
    ::close(listener);  // one connection; a reconnect is refused at once
    if (fd < 0) return;
    ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    std::string in;
    std::size_t next = 0;
    char b[1024];
    while (next < replies.size()) {
      const ssize_t n = ::read(fd, b, sizeof b);
      if (n <= 0) break;
      in.append(b, static_cast<std::size_t>(n));
      for (auto nl = in.find('\n'); nl != std::string::npos && next < replies.size();
           nl = in.find('\n')) {
        const bool query = in.substr(0, nl).find('?') != std::string::npos;
        in.erase(0, nl + 1);
        if (!query) continue;
        const std::string r = replies[next++] + "\n";
        if (::send(fd, r.data(), r.size(), MSG_NOSIGNAL) < 0) break;
      }
    }
    ::close(fd);
  });
  AcutrolTurntableConfig c;
  c.link.port = port;
  c.reply_timeout = std::chrono::milliseconds(20);
  c.max_attempts = 1;
  c.backoff_initial = c.backoff_max = std::chrono::milliseconds(1);
  c.poll_period = std::chrono::milliseconds(1);
  c.settle_allowance = std::chrono::milliseconds(0);
  c.move_time_margin = 1;
  c.axes = {AxisLimits{-360, 360, 1000, 10000}, AxisLimits{-60, 60, 1000, 10000},
            AxisLimits{-60, 60, 1000, 10000}};
  {
    AcutrolTurntable table(c);
    check(table.configure());
    check(table.activate());
    check(table.move_to({0.5, -0.5, 0.25}));
    check(table.read_state());
    check(table.halt());
    check(table.emergency_stop());
    check(table.reset_faults());
  }
  server.join();
  return 0;
}
