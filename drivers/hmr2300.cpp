#include "drivers/hmr2300.hpp"

#include <cstdio>

namespace magrig::drivers {

std::optional<std::string> Hmr2300Config::validate() const {
  if (device_id < 0 || device_id > 99)
    return "magnetometer.device_id: must be 0–99, got " + std::to_string(device_id);
  if (!hmr2300::valid_rate(rate_sps))
    return "magnetometer.rate_sps: the HMR2300 takes 10, 20, 25, 30, 40, 50, 60, 100, 123 or 154, "
           "got " +
           std::to_string(rate_sps);
  if (link.transport == LinkConfig::Transport::serial && link.device.empty())
    return "magnetometer.device: a serial device is needed";
  if (link.transport == LinkConfig::Transport::tcp && (link.port < 1 || link.port > 65535))
    return "magnetometer.port: must be 1–65535, got " + std::to_string(link.port);
  return std::nullopt;
}

Hmr2300::Hmr2300(Hmr2300Config config)
    : config_(std::move(config)), link_(config_.link), decoder_(config_.format) {}
Hmr2300::~Hmr2300() {
  close();
}

MagnetometerStats Hmr2300::stats() const {
  MagnetometerStats s = stats_;
  s.bytes_discarded += static_cast<long>(decoder_.bytes_discarded());
  s.records_rejected += static_cast<long>(decoder_.records_rejected());
  return s;
}

Status Hmr2300::open() {
  if (auto why = config_.validate()) return device_error(DeviceErrc::bad_config, *why);
  return link_.open(config_.reply_timeout);
}

void Hmr2300::close() {
  if (link_.is_open())
    (void)link_.write(std::string(1, hmr2300::kEscape), std::chrono::milliseconds(200));
  link_.close();
}

// Stops continuous output and discards what is still on the line, so that a command's reply is
// not mixed with readings.
void Hmr2300::stop_and_drain() {
  (void)link_.write(std::string(1, hmr2300::kEscape), config_.reply_timeout);
  for (int i = 0; i < 50; ++i) {
    auto bytes = link_.read_some(std::chrono::milliseconds(30));
    if (!bytes || bytes->empty()) break;
  }
}

Status Hmr2300::command(const std::string& cmd, bool expect_ok, std::string* reply_out) {
  if (auto w = link_.write(cmd, config_.reply_timeout); !w) return w;
  std::string reply;
  const auto deadline = std::chrono::steady_clock::now() + config_.reply_timeout;
  while (reply.find('\r') == std::string::npos) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) {
      ++stats_.timeouts;
      return device_error(DeviceErrc::timeout,
                          "HMR2300 on " + link_.config().describe() + ": no reply to " +
                              cmd.substr(0, cmd.size() - 1) + " within " +
                              std::to_string(config_.reply_timeout.count()) + " ms");
    }
    auto bytes = link_.read_some(left);
    if (!bytes) return bytes.error();
    reply += *bytes;
  }
  reply.resize(reply.find('\r'));
  if (reply_out) *reply_out = reply;
  const auto r = hmr2300::parse_reply(reply);
  if (r == hmr2300::Reply::reenter || r == hmr2300::Reply::write_disabled ||
      (expect_ok && r != hmr2300::Reply::ok))
    return device_error(DeviceErrc::framing,
                        "HMR2300 refused " + cmd.substr(0, cmd.size() - 1) + ": '" + reply + "'");
  return ok();
}

Status Hmr2300::configure() {
  if (!link_.is_open()) return device_error(DeviceErrc::not_connected, "HMR2300: open() first");
  stop_and_drain();
  const int id = config_.device_id;
  // The datasheet's *ddWE enables the next write command only: one before each.
  const bool binary = config_.format == hmr2300::Format::binary;
  for (const auto& [cmd, expect_ok] :
       {std::pair{hmr2300::set_rate(id, config_.rate_sps), true},
        std::pair{binary ? hmr2300::binary_output(id) : hmr2300::ascii_output(id), false}}) {
    if (auto s = command(hmr2300::write_enable(id), true); !s) return s;
    if (auto s = command(cmd, expect_ok); !s) return s;
  }
  decoder_.set_format(config_.format);
  return ok();
}

DeviceResult<std::optional<std::string>> Hmr2300::serial_number() {
  if (!link_.is_open()) return device_error(DeviceErrc::not_connected, "HMR2300: open() first");
  stop_and_drain();
  std::string reply;
  if (auto s = command(hmr2300::serial_number(config_.device_id), false, &reply); !s)
    return s.error();
  return hmr2300::parse_serial(reply);
}

DeviceResult<std::vector<FieldSample>> Hmr2300::read(int n, int discard,
                                                     std::chrono::milliseconds timeout) {
  if (n < 1 || discard < 0)
    return device_error(DeviceErrc::bad_config, "HMR2300 read: n must be ≥ 1 and discard ≥ 0");
  if (!link_.is_open()) return device_error(DeviceErrc::not_connected, "HMR2300: open() first");
  // Only readings from after this call: a unit left streaming (continuous mode from power-up,
  // an ESC lost) sent records while the table moved; they are dropped with the partial record.
  if (auto dropped = link_.discard_pending(); !dropped) return dropped.error();
  decoder_.set_format(config_.format);  // a fresh frame search for every pose
  if (auto w = link_.write(hmr2300::continuous(config_.device_id), config_.reply_timeout); !w)
    return w.error();
  std::vector<FieldSample> out;
  int skipped = 0;
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (static_cast<int>(out.size()) < n) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) {
      ++stats_.timeouts;
      stop_and_drain();
      char buf[200];
      std::snprintf(buf, sizeof buf,
                    "HMR2300 on %s: %zu of %d readings in %.1f s (%llu bytes of garbage discarded, "
                    "%llu records rejected)",
                    link_.config().describe().c_str(), out.size(), n,
                    std::chrono::duration<double>(timeout).count(),
                    static_cast<unsigned long long>(decoder_.bytes_discarded()),
                    static_cast<unsigned long long>(decoder_.records_rejected()));
      return device_error(DeviceErrc::timeout, buf);
    }
    auto bytes = link_.read_some(std::min(left, std::chrono::milliseconds(200)));
    if (!bytes) return bytes.error();
    const auto now = std::chrono::system_clock::now();
    for (const auto& r : decoder_.feed(*bytes)) {
      if (skipped < discard) {
        ++skipped;
        continue;
      }
      if (static_cast<int>(out.size()) < n) out.push_back({now, r.field_nT()});
    }
  }
  stats_.readings += static_cast<long>(out.size());
  stop_and_drain();
  return out;
}

}  // namespace magrig::drivers
