#include "cli/api_client.hpp"

#include <netdb.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <string_view>

#include "protocol/api.hpp"
#include "protocol/json_limits.hpp"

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

namespace {

// The start of an untrusted line, printable, for an error message.
std::string excerpt(std::string_view line) {
  std::string out;
  for (const char c : line.substr(0, 60)) out += (c >= 0x20 && c < 0x7f) ? c : '?';
  return line.size() > 60 ? out + "…" : out;
}

}  // namespace

std::optional<std::string> ApiClient::read_hello(const std::string& where,
                                                 std::chrono::milliseconds timeout) {
  std::string err;
  auto h = read_message(timeout, &err);
  if (!h)
    return "no HELLO from " + where + ": " + (err.empty() ? "nothing within the timeout" : err);
  if ((*h)["class"] != "HELLO") {
    broken_ = "the first message is " + (*h)["class"].get<std::string>() + ", not HELLO";
    return "no HELLO from " + where + ": " + broken_;
  }
  const auto major = h->find("proto_major");
  if (major == h->end() || !major->is_number_integer()) {
    broken_ = "its HELLO carries no integer proto_major";
    return where + ": " + broken_;
  }
  if (*major != protocol::kProtoMajor) {
    broken_ = "its HELLO says proto_major " + major->dump() + "; this magrigctl speaks " +
              std::to_string(protocol::kProtoMajor) + " (use the magrigctl of its release)";
    return where + ": " + broken_;
  }
  hello_ = *h;
  return std::nullopt;
}

std::optional<nlohmann::json> ApiClient::fail(std::string why, std::string* io_error) {
  if (broken_.empty()) broken_ = std::move(why);
  if (io_error) *io_error = broken_;
  return std::nullopt;
}

std::optional<nlohmann::json> ApiClient::read_message(std::chrono::milliseconds timeout,
                                                      std::string* io_error) {
  if (!broken_.empty()) return fail("", io_error);
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto nl = buffer_.find('\n', consumed_);
    if (nl != std::string::npos) {
      const std::string_view line(buffer_.data() + consumed_, nl - consumed_);
      consumed_ = nl + 1;
      last_line_bytes_ = line.size();
      if (line.find_first_not_of(" \t\r") == std::string_view::npos) continue;
      // Checked before parsing: what a line may cost in memory is bounded by its bytes only
      // through its nesting and its number of values.
      if (auto e = protocol::json_too_deep(line)) return fail("magrigd sent JSON " + *e, io_error);
      if (const auto cost = protocol::json_parse_cost_bytes(line); cost > kMaxParseCostBytes)
        return fail("magrigd sent a message that would take about " + std::to_string(cost >> 20) +
                        " MiB once parsed (the limit is " +
                        std::to_string(kMaxParseCostBytes >> 20) + " MiB)",
                    io_error);
      auto j = nlohmann::json::parse(line, nullptr, false);
      if (j.is_discarded())
        return fail("magrigd sent a line that is not JSON: " + excerpt(line), io_error);
      if (!j.is_object())
        return fail("magrigd sent JSON that is not an object: " + excerpt(line), io_error);
      const auto cls = j.find("class");
      if (cls == j.end() || !cls->is_string())
        return fail("magrigd sent an object without a string \"class\": " + excerpt(line),
                    io_error);
      return j;
    }
    buffer_.erase(0, consumed_);  // no newline left: what remains is the start of one line
    consumed_ = 0;
    // Once a line is long, room for the longest: a doubling string could take twice the limit.
    // Pages not touched cost nothing.
    if (buffer_.size() > 65536 && buffer_.capacity() <= kMaxLineBytes)
      buffer_.reserve(kMaxLineBytes + 1);
    if (buffer_.size() > kMaxLineBytes)
      return fail("magrigd sent a line longer than " + std::to_string(kMaxLineBytes >> 20) + " MiB",
                  io_error);
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return std::nullopt;
    pollfd p{fd_, POLLIN, 0};
    const int rc = ::poll(&p, 1, static_cast<int>(left.count()));
    if (rc < 0 && errno == EINTR) continue;
    if (rc <= 0) return std::nullopt;
    char b[65536];
    const std::size_t room = std::min(sizeof b, kMaxLineBytes + 1 - buffer_.size());
    const ssize_t n = ::read(fd_, b, room);
    if (n <= 0) return fail("magrigd closed the connection", io_error);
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
    if ((*msg)["class"] == "EVENT") {
      if (events_.size() >= kMaxQueuedEvents ||
          event_bytes_ + last_line_bytes_ > kMaxQueuedEventBytes) {
        fail("magrigd sent more than " + std::to_string(events_.size()) + " events (" +
                 std::to_string(event_bytes_ >> 10) + " KiB) without the reply awaited",
             io_error);
        return nullptr;
      }
      event_bytes_ += last_line_bytes_;
      events_.emplace_back(std::move(*msg), last_line_bytes_);
      continue;
    }
    if (msg->contains("id") && (*msg)["id"] == id) return std::move(*msg);
    if ((*msg)["class"] == "ERROR" && !msg->contains("id")) return std::move(*msg);
  }
}

std::optional<nlohmann::json> ApiClient::next_event(std::chrono::milliseconds timeout,
                                                    std::string* io_error) {
  if (!events_.empty()) {
    auto e = std::move(events_.front().first);
    event_bytes_ -= events_.front().second;
    events_.pop_front();
    return e;
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    auto msg = read_message(left, io_error);
    if (!msg) return std::nullopt;
    if ((*msg)["class"] == "EVENT") return msg;
  }
}

}  // namespace magrig::cli
