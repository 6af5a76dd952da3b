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
  int fd_ = -1;
  std::string buffer_;
  std::deque<nlohmann::json> events_;
  nlohmann::json hello_;
  long next_id_ = 1;
};

}  // namespace magrig::cli
