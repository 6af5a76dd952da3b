#include "cli/api_client.hpp"

#include <netdb.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

namespace magrig::cli {

ApiClient::~ApiClient() {
  if (fd_ >= 0) ::close(fd_);
}

std::optional<std::string> ApiClient::connect(const std::string& path,
                                              std::chrono::milliseconds timeout) {
  fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  if (path.size() >= sizeof a.sun_path) return "socket path too long: " + path;
  std::strcpy(a.sun_path, path.c_str());
  if (::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0)
    return "cannot connect to " + path + ": " + std::strerror(errno) +
           " (is magrigd running? --socket or MAGRIG_SOCKET)";
  return read_hello(path, timeout);
}

std::optional<std::string> ApiClient::connect_tcp(const std::string& host_port,
                                                  std::chrono::milliseconds timeout) {
  const auto colon = host_port.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == host_port.size())
    return "--tcp " + host_port + ": give HOST:PORT";
  const std::string host = host_port.substr(0, colon), port = host_port.substr(colon + 1);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (const int rc = ::getaddrinfo(host.c_str(), port.c_str(), &hints, &found); rc != 0)
    return "--tcp " + host_port + ": " + ::gai_strerror(rc);
  std::string why = "no address";
  for (addrinfo* ai = found; ai; ai = ai->ai_next) {
    fd_ = ::socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC, ai->ai_protocol);
    if (fd_ >= 0 && ::connect(fd_, ai->ai_addr, ai->ai_addrlen) == 0) break;
    why = std::strerror(errno);
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  ::freeaddrinfo(found);
  if (fd_ < 0)
    return "cannot connect to " + host_port + ": " + why +
           " (is magrigd's TCP listener on? api.tcp.enabled)";
  return read_hello(host_port, timeout);
}

std::optional<std::string> ApiClient::read_hello(const std::string& where,
                                                 std::chrono::milliseconds timeout) {
  std::string err;
  auto h = read_message(timeout, &err);
  if (!h || h->value("class", "") != "HELLO")
    return "no HELLO from " + where + (err.empty() ? "" : ": " + err);
  hello_ = *h;
  return std::nullopt;
}

std::optional<nlohmann::json> ApiClient::read_message(std::chrono::milliseconds timeout,
                                                      std::string* io_error) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto nl = buffer_.find('\n');
    if (nl != std::string::npos) {
      auto j = nlohmann::json::parse(buffer_.substr(0, nl), nullptr, false);
      buffer_.erase(0, nl + 1);
      if (j.is_discarded()) continue;
      return j;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return std::nullopt;
    pollfd p{fd_, POLLIN, 0};
    const int rc = ::poll(&p, 1, static_cast<int>(left.count()));
    if (rc < 0 && errno == EINTR) continue;
    if (rc <= 0) return std::nullopt;
    char b[65536];
    const ssize_t n = ::read(fd_, b, sizeof b);
    if (n <= 0) {
      if (io_error) *io_error = "magrigd closed the connection";
      return std::nullopt;
    }
    buffer_.append(b, static_cast<size_t>(n));
  }
}

nlohmann::json ApiClient::request(nlohmann::json m, std::chrono::milliseconds timeout,
                                  std::string* io_error) {
  const long id = next_id_++;
  m["id"] = id;
  if (!token_.empty()) m["token"] = token_;
  const std::string line = m.dump() + "\n";
  size_t sent = 0;
  while (sent < line.size()) {
    const ssize_t n = ::send(fd_, line.data() + sent, line.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) {
      if (io_error) *io_error = std::string("sending to magrigd: ") + std::strerror(errno);
      return nullptr;
    }
    sent += static_cast<size_t>(n);
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    auto msg = read_message(left, io_error);
    if (!msg) {
      if (io_error && io_error->empty())
        *io_error = "no reply from magrigd within " + std::to_string(timeout.count()) + " ms";
      return nullptr;
    }
    if (msg->value("class", "") == "EVENT") {
      events_.push_back(*msg);
      continue;
    }
    if (msg->contains("id") && (*msg)["id"] == id) return *msg;
    if (msg->value("class", "") == "ERROR" && !msg->contains("id")) return *msg;
  }
}

std::optional<nlohmann::json> ApiClient::next_event(std::chrono::milliseconds timeout,
                                                    std::string* io_error) {
  if (!events_.empty()) {
    auto e = events_.front();
    events_.pop_front();
    return e;
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    auto msg = read_message(left, io_error);
    if (!msg) return std::nullopt;
    if (msg->value("class", "") == "EVENT") return msg;
  }
}

}  // namespace magrig::cli
