#include "drivers/byte_link.hpp"

#include <sys/ioctl.h>

#include <boost/asio.hpp>
#include <optional>

namespace magrig::drivers {

namespace asio = boost::asio;

std::string LinkConfig::describe() const {
  return transport == Transport::serial ? device : host + ":" + std::to_string(port);
}

void read_link_config(protocol::Reader& r, LinkConfig& link) {
  std::string transport = link.transport == LinkConfig::Transport::serial ? "serial" : "tcp";
  r.choice("transport", transport, {"serial", "tcp"});
  link.transport =
      transport == "serial" ? LinkConfig::Transport::serial : LinkConfig::Transport::tcp;
  r.text("device", link.device);
  r.integer("baud", link.baud, 300, 4000000);
  r.text("host", link.host);
  r.integer("port", link.port, 1, 65535);
}

struct ByteLink::Impl {
  asio::io_context io;
  std::optional<asio::serial_port> serial;
  std::optional<asio::ip::tcp::socket> tcp;

  // Runs the io_context until `done` or the timeout; on timeout cancels and drains the handler.
  template <typename Cancel>
  bool run(bool& done, std::chrono::milliseconds timeout, Cancel cancel) {
    io.restart();
    io.run_for(timeout);
    if (done) return true;
    cancel();
    io.restart();
    io.run();
    return false;
  }
  void cancel() {
    boost::system::error_code ignored;
    if (serial) serial->cancel(ignored);
    if (tcp) tcp->cancel(ignored);
  }
};

ByteLink::ByteLink(LinkConfig config)
    : config_(std::move(config)), impl_(std::make_unique<Impl>()) {}
ByteLink::~ByteLink() {
  close();
}

bool ByteLink::is_open() const {
  return (impl_->serial && impl_->serial->is_open()) || (impl_->tcp && impl_->tcp->is_open());
}

void ByteLink::close() {
  boost::system::error_code ignored;
  if (impl_->serial) impl_->serial->close(ignored);
  if (impl_->tcp) impl_->tcp->close(ignored);
  impl_->serial.reset();
  impl_->tcp.reset();
}

Status ByteLink::open_impl(std::chrono::milliseconds timeout) {
  close();
  boost::system::error_code ec;
  if (config_.transport == LinkConfig::Transport::serial) {
    impl_->serial.emplace(impl_->io);
    impl_->serial->open(config_.device, ec);
    if (ec)
      return device_error(DeviceErrc::not_connected,
                          "cannot open " + config_.device + ": " + ec.message());
    using sp = asio::serial_port_base;
    impl_->serial->set_option(sp::baud_rate(static_cast<unsigned>(config_.baud)), ec);
    if (!ec) impl_->serial->set_option(sp::character_size(8), ec);
    if (!ec) impl_->serial->set_option(sp::parity(sp::parity::none), ec);
    if (!ec) impl_->serial->set_option(sp::stop_bits(sp::stop_bits::one), ec);
    if (!ec) impl_->serial->set_option(sp::flow_control(sp::flow_control::none), ec);
    if (ec)
      return device_error(DeviceErrc::io_error,
                          "cannot configure " + config_.device + ": " + ec.message());
    return ok();
  }
  impl_->tcp.emplace(impl_->io);
  const auto address = asio::ip::make_address(config_.host, ec);
  if (ec)
    return device_error(DeviceErrc::bad_config,
                        "magnetometer host '" + config_.host + "': " + ec.message());
  bool done = false;
  impl_->tcp->async_connect({address, static_cast<unsigned short>(config_.port)},
                            [&](const boost::system::error_code& e) {
                              ec = e;
                              done = true;
                            });
  if (!impl_->run(done, timeout, [&] { impl_->cancel(); }))
    return device_error(DeviceErrc::timeout, "connecting to " + config_.describe() + " timed out");
  if (ec)
    return device_error(DeviceErrc::not_connected,
                        "cannot connect to " + config_.describe() + ": " + ec.message());
  return ok();
}

Status ByteLink::write_impl(const std::string& bytes, std::chrono::milliseconds timeout) {
  if (!is_open())
    return device_error(DeviceErrc::not_connected, config_.describe() + " is not open");
  boost::system::error_code ec;
  bool done = false;
  auto handler = [&](const boost::system::error_code& e, std::size_t) {
    ec = e;
    done = true;
  };
  if (impl_->serial)
    asio::async_write(*impl_->serial, asio::buffer(bytes), handler);
  else
    asio::async_write(*impl_->tcp, asio::buffer(bytes), handler);
  if (!impl_->run(done, timeout, [&] { impl_->cancel(); }))
    return device_error(DeviceErrc::timeout, "writing to " + config_.describe() + " timed out");
  if (ec)
    return device_error(DeviceErrc::connection_lost,
                        "writing to " + config_.describe() + ": " + ec.message());
  return ok();
}

DeviceResult<std::string> ByteLink::read_some_impl(std::chrono::milliseconds timeout) {
  if (!is_open())
    return device_error(DeviceErrc::not_connected, config_.describe() + " is not open");
  std::string buf(512, '\0');
  boost::system::error_code ec;
  std::size_t got = 0;
  bool done = false;
  auto handler = [&](const boost::system::error_code& e, std::size_t n) {
    ec = e;
    got = n;
    done = true;
  };
  if (impl_->serial)
    impl_->serial->async_read_some(asio::buffer(buf), handler);
  else
    impl_->tcp->async_read_some(asio::buffer(buf), handler);
  if (!impl_->run(done, timeout, [&] { impl_->cancel(); })) return std::string();
  if (ec == asio::error::eof)
    return device_error(DeviceErrc::connection_lost, config_.describe() + " closed the connection");
  if (ec)
    return device_error(DeviceErrc::connection_lost,
                        "reading " + config_.describe() + ": " + ec.message());
  buf.resize(got);
  return buf;
}

DeviceResult<std::size_t> ByteLink::discard_pending() {
  if (!is_open())
    return device_error(DeviceErrc::not_connected, config_.describe() + " is not open");
  std::size_t total = 0;
  // Bounded: a device streaming faster than we drain cannot keep us here.
  for (int i = 0; i < 256; ++i) {
    int queued = 0;
    const int fd = impl_->serial ? impl_->serial->native_handle() : impl_->tcp->native_handle();
    if (::ioctl(fd, FIONREAD, &queued) != 0 || queued <= 0) break;
    auto bytes = read_some(std::chrono::milliseconds(50));
    if (!bytes) return bytes.error();
    total += bytes->size();
  }
  return total;
}

// Asio reports some failures only as exceptions (no descriptor left for its reactor, EMFILE);
// a device link returns them as named errors like every other.
template <typename F>
auto ByteLink::guarded(const char* what, F f) -> decltype(f()) {
  try {
    return f();
  } catch (const std::exception& e) {
    // The io_context may be half set up (its reactor failed to start): a fresh one next time.
    close();
    impl_ = std::make_unique<Impl>();
    return device_error(DeviceErrc::io_error,
                        std::string(what) + " " + config_.describe() + ": " + e.what());
  }
}

Status ByteLink::open(std::chrono::milliseconds timeout) {
  return guarded("opening", [&] { return open_impl(timeout); });
}

Status ByteLink::write(const std::string& bytes, std::chrono::milliseconds timeout) {
  return guarded("writing to", [&] { return write_impl(bytes, timeout); });
}

DeviceResult<std::string> ByteLink::read_some(std::chrono::milliseconds timeout) {
  return guarded("reading", [&] { return read_some_impl(timeout); });
}

}  // namespace magrig::drivers
