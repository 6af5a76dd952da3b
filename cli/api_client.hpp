#pragma once
// magrigctl's side of the JSON socket API: connect, read HELLO, send requests with ids, read
// replies (events that arrive meanwhile are kept for watch).
#include <chrono>
#include <deque>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace magrig::cli {

class ApiClient {
 public:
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
  std::string token_;
  int fd_ = -1;
  std::string buffer_;
  std::deque<nlohmann::json> events_;
  nlohmann::json hello_;
  long next_id_ = 1;
};

}  // namespace magrig::cli
