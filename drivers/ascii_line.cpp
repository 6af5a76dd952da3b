#include "drivers/ascii_line.hpp"

#include <charconv>
#include <cmath>
#include <vector>

namespace magrig::drivers {
namespace {
constexpr std::size_t kMaxLine =
    256;  // a longer "line" is garbage; dropped so memory stays bounded
}

std::optional<std::string> AsciiLineConfig::validate() const {
  for (int c : columns)
    if (c < 0 || c > 63) return "magnetometer.columns: each must be 0–63, got " + std::to_string(c);
  if (!(std::isfinite(scale_to_nT) && scale_to_nT != 0))
    return "magnetometer.scale_to_nT: must be a non-zero number";
  if (link.transport == LinkConfig::Transport::serial && link.device.empty())
    return "magnetometer.device: a serial device is needed";
  return std::nullopt;
}

std::optional<Vec3> parse_ascii_line(std::string_view line, const AsciiLineConfig& c) {
  std::vector<std::string_view> fields;
  size_t i = 0;
  if (c.separator == ' ') {
    while (i < line.size()) {
      while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
      const size_t start = i;
      while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
      if (i > start) fields.push_back(line.substr(start, i - start));
    }
  } else {
    while (true) {
      const size_t sep = line.find(c.separator, i);
      std::string_view f =
          line.substr(i, sep == std::string_view::npos ? std::string_view::npos : sep - i);
      while (!f.empty() && (f.front() == ' ' || f.front() == '\t')) f.remove_prefix(1);
      while (!f.empty() && (f.back() == ' ' || f.back() == '\t')) f.remove_suffix(1);
      fields.push_back(f);
      if (sep == std::string_view::npos) break;
      i = sep + 1;
    }
  }
  Vec3 v;
  for (int k = 0; k < 3; ++k) {
    const auto col = static_cast<size_t>(c.columns[static_cast<size_t>(k)]);
    if (col >= fields.size()) return std::nullopt;
    std::string_view f = fields[col];
    if (!f.empty() && f.front() == '+') f.remove_prefix(1);
    double x = 0;
    const auto [p, ec] = std::from_chars(f.data(), f.data() + f.size(), x);
    if (ec != std::errc() || p != f.data() + f.size() || f.empty() || !std::isfinite(x))
      return std::nullopt;
    v[k] = x * c.scale_to_nT;
  }
  return v;
}

AsciiLineMagnetometer::AsciiLineMagnetometer(AsciiLineConfig config)
    : config_(std::move(config)), link_(config_.link) {}
AsciiLineMagnetometer::~AsciiLineMagnetometer() {
  close();
}

Status AsciiLineMagnetometer::open() {
  if (auto why = config_.validate()) return device_error(DeviceErrc::bad_config, *why);
  return link_.open(config_.reply_timeout);
}

void AsciiLineMagnetometer::close() {
  if (link_.is_open() && !config_.stop_command.empty())
    (void)link_.write(config_.stop_command, std::chrono::milliseconds(200));
  link_.close();
}

Status AsciiLineMagnetometer::configure() {
  if (!link_.is_open())
    return device_error(DeviceErrc::not_connected, "magnetometer: open() first");
  if (!config_.stop_command.empty())
    if (auto s = link_.write(config_.stop_command, config_.reply_timeout); !s) return s;
  // Drop whatever was on the line before us.
  for (int i = 0; i < 50; ++i) {
    auto b = link_.read_some(std::chrono::milliseconds(30));
    if (!b || b->empty()) break;
  }
  buffer_.clear();
  return ok();
}

DeviceResult<std::string> AsciiLineMagnetometer::next_line(
    std::chrono::steady_clock::time_point deadline) {
  while (true) {
    const auto nl = buffer_.find_first_of("\r\n");
    if (nl != std::string::npos) {
      std::string line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      if (line.empty()) continue;  // the \n of a \r\n pair
      return line;
    }
    if (buffer_.size() > kMaxLine) {
      ++rejected_;
      buffer_.clear();
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return device_error(DeviceErrc::timeout, "");
    auto bytes = link_.read_some(std::min(left, std::chrono::milliseconds(200)));
    if (!bytes) return bytes.error();
    buffer_ += *bytes;
  }
}

DeviceResult<std::vector<FieldSample>> AsciiLineMagnetometer::read(
    int n, int discard, std::chrono::milliseconds timeout) {
  if (n < 1 || discard < 0)
    return device_error(DeviceErrc::bad_config, "magnetometer read: n must be ≥ 1 and discard ≥ 0");
  const bool polled = !config_.poll_command.empty();
  // Only readings from after this call: what queued up before it (a streaming instrument keeps
  // sending while the table moves and settles; a late reply to an earlier poll) is dropped,
  // with the partial line it may end in.
  auto dropped = link_.discard_pending();
  if (!dropped) return dropped.error();
  const bool partial = *dropped > 0 || !buffer_.empty();
  buffer_.clear();
  if (!polled && !config_.start_command.empty())
    if (auto s = link_.write(config_.start_command, config_.reply_timeout); !s) return s.error();
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  std::vector<FieldSample> out;
  int skipped = 0;
  if (partial && !polled) {  // the rest of a line that began before the call
    auto rest = next_line(deadline);
    if (!rest && rest.error().code != DeviceErrc::timeout) return rest.error();
  }
  while (static_cast<int>(out.size()) < n) {
    if (polled)
      if (auto s = link_.write(config_.poll_command, config_.reply_timeout); !s) return s.error();
    auto line = next_line(deadline);
    if (!line) {
      if (line.error().code != DeviceErrc::timeout) return line.error();
      if (!polled && !config_.stop_command.empty())
        (void)link_.write(config_.stop_command, config_.reply_timeout);
      return device_error(DeviceErrc::timeout, "magnetometer on " + link_.config().describe() +
                                                   ": " + std::to_string(out.size()) + " of " +
                                                   std::to_string(n) + " readings in " +
                                                   std::to_string(timeout.count()) + " ms (" +
                                                   std::to_string(rejected_) + " malformed lines)");
    }
    auto v = parse_ascii_line(*line, config_);
    if (!v) {
      ++rejected_;
      continue;
    }
    if (skipped < discard) {
      ++skipped;
      continue;
    }
    out.push_back({std::chrono::system_clock::now(), *v});
  }
  if (!polled && !config_.stop_command.empty())
    (void)link_.write(config_.stop_command, config_.reply_timeout);
  return out;
}

}  // namespace magrig::drivers
