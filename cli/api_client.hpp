#pragma once
// magrigctl's side of the JSON socket API: connect, read HELLO, send requests with ids, read
// replies (events that arrive meanwhile are kept for watch). The server is not trusted: every
// message must be one line of at most kMaxLineBytes holding a JSON object with a string `class`,
// the HELLO must speak our protocol major, and events kept unread are capped in count and bytes.
// Anything else makes the connection unusable, with the reason as the I/O error (exit 4).
#include <chrono>
#include <cstddef>
#include <deque>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace magrig::cli {

class ApiClient {
 public:
  // Far above any reply magrigd sends at its defaults (its own limit per client is
  // api.max_queued_bytes, 8 MiB), far below what would hurt the machine.
  static constexpr std::size_t kMaxLineBytes = 16u << 20;
  // What one message may cost once parsed (protocol::json_parse_cost_bytes, an estimate above the
  // real cost: 64–66 MiB peak measured at the limit): a JOB of 20 000 poses (a 5 MB reply) is
  // estimated at about 60 MiB, a full EXPORT page of readings as JSON at about 40 MiB.
  static constexpr std::size_t kMaxParseCostBytes = 80u << 20;
  // Events kept while a reply is awaited: magrigd sends a few per pose.
  static constexpr std::size_t kMaxQueuedEvents = 4096;
  static constexpr std::size_t kMaxQueuedEventBytes = 8u << 20;

  ~ApiClient();
  // Connects to a Unix socket; the error says which path and why.
  std::optional<std::string> connect(const std::string& socket_path,
                                     std::chrono::milliseconds timeout);
  // Connects to magrigd's TCP listener ("HOST:PORT").
  std::optional<std::string> connect_tcp(const std::string& host_port,
                                         std::chrono::milliseconds timeout);
  // Sent with every request from now on: control over TCP needs it (api.tcp.token_file).
  void set_token(std::string token) { token_ = std::move(token); }
  const nlohmann::json& hello() const { return hello_; }
  // Sends a request and returns the reply with the same id (or an error text on I/O failure).
  nlohmann::json request(nlohmann::json message, std::chrono::milliseconds timeout,
                         std::string* io_error);
  // The next EVENT (queued or newly read); nullopt on timeout or a closed connection.
  std::optional<nlohmann::json> next_event(std::chrono::milliseconds timeout,
                                           std::string* io_error);

 private:
  std::optional<nlohmann::json> read_message(std::chrono::milliseconds timeout,
                                             std::string* io_error);
  std::optional<std::string> read_hello(const std::string& where,
                                        std::chrono::milliseconds timeout);
  std::optional<nlohmann::json> fail(std::string why, std::string* io_error);
  std::string token_;
  int fd_ = -1;
  std::string buffer_;
  std::size_t consumed_ = 0;  // bytes of buffer_ already framed (erased in bulk, not per line)
  std::deque<std::pair<nlohmann::json, std::size_t>> events_;  // with each one's line length
  std::size_t event_bytes_ = 0;
  std::string broken_;  // why the connection is unusable, once it is
  nlohmann::json hello_;
  long next_id_ = 1;
  std::size_t last_line_bytes_ = 0;
};

}  // namespace magrig::cli
