#pragma once
// A bare line client for the API, below ApiClient: it sends exactly the bytes a test chooses
// (malformed, binary, oversized) and reads raw reply lines; it can also do so as another user.
#include <arpa/inet.h>
#include <grp.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <string>
#include <vector>

namespace magrig::testing {

inline int connect_unix(const std::string& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, path.c_str(), sizeof a.sun_path - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

inline int connect_tcp(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

inline bool send_all(int fd, const std::string& bytes) {
  size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n = ::send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += static_cast<size_t>(n);
  }
  return true;
}

// Reads until `count` lines have arrived, the peer closes, or the timeout passes.
inline std::vector<std::string> read_lines(int fd, size_t count, std::chrono::milliseconds timeout,
                                           std::string* rest = nullptr) {
  std::vector<std::string> lines;
  std::string buf = rest ? *rest : "";
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    size_t nl;
    while (lines.size() < count && (nl = buf.find('\n')) != std::string::npos) {
      lines.push_back(buf.substr(0, nl));
      buf.erase(0, nl + 1);
    }
    if (lines.size() >= count) break;
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) break;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) break;
    char b[65536];
    const ssize_t n = ::read(fd, b, sizeof b);
    if (n <= 0) break;
    buf.append(b, static_cast<size_t>(n));
  }
  if (rest) *rest = buf;
  return lines;
}

// On a fresh connection (closed afterwards): reads HELLO, sends each request line, returns the
// reply lines (one per request; fewer if the daemon did not answer or HELLO never came).
inline std::vector<std::string> exchange(int fd, const std::vector<std::string>& requests) {
  std::vector<std::string> replies;
  std::string rest, payload;
  for (const auto& r : requests) payload += r + "\n";
  if (fd >= 0 && read_lines(fd, 1, std::chrono::seconds(10), &rest).size() == 1 &&
      send_all(fd, payload))
    replies = read_lines(fd, requests.size(), std::chrono::seconds(10), &rest);
  if (fd >= 0) ::close(fd);
  return replies;
}

// Drains a connection until the daemon closes or resets it; returns the bytes that came.
inline long drain(int fd) {
  char b[65536];
  long got = 0;
  ssize_t n;
  while ((n = ::recv(fd, b, sizeof b, 0)) > 0) got += n;
  return got;
}

// As exchange() on a Unix socket, in a child process running as `uid` (and gid = uid) with exactly
// the supplementary `groups` (the test must run as root). The kernel, not the test, then tells the
// daemon who is asking.
inline std::vector<std::string> exchange_as(uid_t uid, std::vector<gid_t> groups,
                                            const std::string& socket_path,
                                            const std::vector<std::string>& requests) {
  int out[2];
  if (::pipe(out) != 0) return {"pipe failed"};
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::close(out[0]);
    // What went wrong goes to the parent too, so that a failure says why.
    const auto fail = [&](const char* what, int code) {
      const std::string why = std::string(what) + ": " + std::strerror(errno);
      (void)!::write(out[1], why.data(), why.size());
      ::_exit(code);
    };
    if (::setgroups(groups.size(), groups.data()) != 0 || ::setgid(uid) != 0 || ::setuid(uid) != 0)
      fail("setuid", 2);
    const int fd = connect_unix(socket_path);
    if (fd < 0) fail(("connect " + socket_path).c_str(), 3);
    const auto lines = exchange(fd, requests);
    std::string all;
    for (const auto& l : lines) all += l + "\n";
    for (size_t done = 0; done < all.size();) {  // a pipe: write(), not send()
      const ssize_t n = ::write(out[1], all.data() + done, all.size() - done);
      if (n <= 0) ::_exit(5);
      done += static_cast<size_t>(n);
    }
    ::_exit(0);
  }
  ::close(out[1]);
  std::string all;
  char b[4096];
  ssize_t n;
  while ((n = ::read(out[0], b, sizeof b)) > 0) all.append(b, static_cast<size_t>(n));
  ::close(out[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    return {"child failed with status " + std::to_string(WEXITSTATUS(status)) + ": " + all};
  std::vector<std::string> lines;
  size_t start = 0, nl;
  while ((nl = all.find('\n', start)) != std::string::npos) {
    lines.push_back(all.substr(start, nl - start));
    start = nl + 1;
  }
  return lines;
}

}  // namespace magrig::testing
