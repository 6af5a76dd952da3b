// magrigctl's reading of an untrusted server: the first byte picks a command, the rest is what
// the "server" sends on the socket (HELLO, replies, events), then it closes. run_daemon_command
// must return one of the documented exit statuses, never crash, throw or hang: everything
// malformed is exit 4 (docs/api.md, Clients).
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <sstream>
#include <string>
#include <thread>

#include "cli/daemon_commands.hpp"

namespace {

struct Listener {
  std::string path;
  int fd = -1;
  Listener() {
    char dir[] = "/tmp/magrig-fuzz-client-XXXXXX";
    if (!::mkdtemp(dir)) std::abort();
    path = std::string(dir) + "/s.sock";
    fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strncpy(a.sun_path, path.c_str(), sizeof a.sun_path - 1);
    if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd, 4) != 0)
      std::abort();
  }
};

struct Pick {
  const char* command;
  bool raw, json;
};
constexpr Pick kPicks[] = {
    {"status", false, false}, {"jobs", false, false},   {"job", false, false},
    {"job", false, true},     {"result", false, false}, {"result", false, true},
    {"export", false, false}, {"export", true, false},  {"export", true, true},
    {"watch", false, false},  {"watch", false, true},   {"wait", false, false},
    {"reset", false, false},  {"submit", false, false}, {"calibration", false, false},
    {"report", false, false}, {"abort", false, false},  {"plan", false, false},
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static Listener listener;
  if (size < 1) return 0;
  const Pick& pick = kPicks[data[0] % (sizeof kPicks / sizeof kPicks[0])];
  const std::string sent(reinterpret_cast<const char*>(data) + 1, size - 1);
  std::thread server([&] {
    const int fd = ::accept4(listener.fd, nullptr, nullptr, SOCK_CLOEXEC);
    if (fd < 0) return;
    std::size_t done = 0;
    while (done < sent.size()) {
      const ssize_t n = ::send(fd, sent.data() + done, sent.size() - done, MSG_NOSIGNAL);
      if (n <= 0) break;
      done += static_cast<std::size_t>(n);
    }
    ::shutdown(fd, SHUT_WR);
    char b[4096];
    while (::read(fd, b, sizeof b) > 0) {
    }
    ::close(fd);
  });
  magrig::cli::DaemonArgs a;
  a.socket = listener.path;
  a.job = 1;
  a.raw = pick.raw;
  a.json = pick.json;
  a.submit.count = 18;
  a.plan.count = 9;
  std::ostringstream out, err;
  const int rc = magrig::cli::run_daemon_command(pick.command, a, out, err);
  server.join();
  if (rc < 0 || rc > 5) std::abort();
  if (rc != 0 && err.str().empty()) std::abort();  // every failure says why
  return 0;
}
