#pragma once
// A byte stream to an instrument: a serial port (also a pty) or a TCP connection (serial device
// servers such as ser2net), with a timeout on every operation. Boost.Asio underneath; one owner,
// one thread.
#include <chrono>
#include <memory>
#include <string>

#include "drivers/device.hpp"
#include "protocol/json_reader.hpp"

namespace magrig::drivers {

struct LinkConfig {
  enum class Transport { serial, tcp };
  Transport transport = Transport::serial;
  std::string device;  // serial
  int baud = 9600;
  std::string host = "127.0.0.1";  // tcp
  int port = 0;
  std::string describe() const;
};

// transport (serial | tcp), device, baud, host, port of a configuration section.
void read_link_config(protocol::Reader& section, LinkConfig& link);

class ByteLink {
 public:
  explicit ByteLink(LinkConfig config);
  ~ByteLink();
  ByteLink(const ByteLink&) = delete;
  ByteLink& operator=(const ByteLink&) = delete;

  Status open(std::chrono::milliseconds timeout);
  void close();
  bool is_open() const;
  Status write(const std::string& bytes, std::chrono::milliseconds timeout);
  // Whatever arrives within the timeout (at least one byte), or "" when nothing did.
  DeviceResult<std::string> read_some(std::chrono::milliseconds timeout);
  // Drops what has already arrived (the kernel's queue), without waiting for more; returns the
  // number of bytes dropped. A streaming instrument's backlog is from before we asked.
  DeviceResult<std::size_t> discard_pending();
  const LinkConfig& config() const { return config_; }

 private:
  Status open_impl(std::chrono::milliseconds timeout);
  Status write_impl(const std::string& bytes, std::chrono::milliseconds timeout);
  DeviceResult<std::string> read_some_impl(std::chrono::milliseconds timeout);
  template <typename F>
  auto guarded(const char* what, F f) -> decltype(f());
  struct Impl;
  LinkConfig config_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magrig::drivers
