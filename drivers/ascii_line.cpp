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
  stop_reader();
  return link_.open(config_.reply_timeout);
}

void AsciiLineMagnetometer::close() {
  stop_reader();
  if (link_.is_open() && !config_.stop_command.empty())
    (void)link_.write(config_.stop_command, std::chrono::milliseconds(200));
  link_.close();
}

Status AsciiLineMagnetometer::configure() {
  if (!link_.is_open())
    return device_error(DeviceErrc::not_connected, "magnetometer: open() first");
  stop_reader();
  if (!config_.stop_command.empty())
    if (auto s = link_.write(config_.stop_command, config_.reply_timeout); !s) return s;
  // Drop whatever was on the line before us.
  for (int i = 0; i < 50; ++i) {
    auto b = link_.read_some(std::chrono::milliseconds(30));
    if (!b || b->empty()) break;
  }
  buffer_.clear();
  if (config_.poll_command.empty()) {
    if (!config_.start_command.empty())
      if (auto s = link_.write(config_.start_command, config_.reply_timeout); !s) return s;
    start_reader();
  }
  return ok();
}

namespace {
// The next whole line taken from the front of `buffer`, or nullopt while none has ended there.
// Lines may end in CR, LF or CR LF: an empty one (the LF of a pair) is skipped.
std::optional<std::string> take_line(std::string& buffer) {
  for (size_t nl; (nl = buffer.find_first_of("\r\n")) != std::string::npos;) {
    std::string line = buffer.substr(0, nl);
    buffer.erase(0, nl + 1);
    if (!line.empty()) return line;
  }
  return std::nullopt;
}
}  // namespace

DeviceResult<std::string> AsciiLineMagnetometer::next_line(SteadyTime deadline) {
  while (true) {
    if (auto line = take_line(buffer_)) return *line;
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
  return config_.poll_command.empty() ? read_streamed(n, discard, timeout)
                                      : read_polled(n, discard, timeout);
}

namespace {
DeviceError too_few(const LinkConfig& link, size_t got, int n, std::chrono::milliseconds timeout,
                    long rejected) {
  return device_error(DeviceErrc::timeout,
                      "magnetometer on " + link.describe() + ": " + std::to_string(got) + " of " +
                          std::to_string(n) + " readings in " + std::to_string(timeout.count()) +
                          " ms (" + std::to_string(rejected) + " malformed lines)");
}
}  // namespace

// A request per reading: what queued up before this call (a late reply to an earlier poll) is
// dropped, with the partial line it may end in; each reply is stamped when it is parsed.
DeviceResult<std::vector<FieldSample>> AsciiLineMagnetometer::read_polled(
    int n, int discard, std::chrono::milliseconds timeout) {
  if (auto dropped = link_.discard_pending(); !dropped) return dropped.error();
  buffer_.clear();
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  std::vector<FieldSample> out;
  int skipped = 0;
  while (static_cast<int>(out.size()) < n) {
    if (auto s = link_.write(config_.poll_command, config_.reply_timeout); !s) return s.error();
    auto line = next_line(deadline);
    if (!line) {
      if (line.error().code != DeviceErrc::timeout) return line.error();
      return too_few(link_.config(), out.size(), n, timeout, rejected_);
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
  return out;
}

// Waits for n + discard lines that began after the call; older ones (sent while the table moved
// or settled, however late they were delivered to us) are dropped from the ring.
DeviceResult<std::vector<FieldSample>> AsciiLineMagnetometer::read_streamed(
    int n, int discard, std::chrono::milliseconds timeout) {
  const auto since = std::chrono::steady_clock::now();
  const auto deadline = since + timeout;
  const auto wanted = static_cast<size_t>(n) + static_cast<size_t>(discard);
  std::unique_lock lock(mutex_);
  if (!reader_.joinable() && !reader_error_)
    return device_error(DeviceErrc::not_connected, "magnetometer: configure() first");
  auto fresh = [&] {
    while (!ring_.empty() && ring_.front().began < since) ring_.pop_front();
    return ring_.size();
  };
  while (fresh() < wanted && !reader_error_)
    if (arrived_cv_.wait_until(lock, deadline) == std::cv_status::timeout && fresh() < wanted)
      return too_few(link_.config(),
                     ring_.size() > static_cast<size_t>(discard)
                         ? ring_.size() - static_cast<size_t>(discard)
                         : 0,
                     n, timeout, rejected_);
  if (fresh() < wanted) return *reader_error_;
  std::vector<FieldSample> out;
  for (size_t i = static_cast<size_t>(discard); i < wanted; ++i)
    out.push_back({ring_[i].time, ring_[i].field_nT});
  ring_.erase(ring_.begin(), ring_.begin() + static_cast<std::ptrdiff_t>(wanted));
  return out;
}

void AsciiLineMagnetometer::start_reader() {
  {
    std::lock_guard lock(mutex_);
    ring_.clear();
    reader_error_.reset();
  }
  stop_reader_ = false;
  reader_ = std::thread([this] { reader_loop(); });
}

void AsciiLineMagnetometer::stop_reader() {
  stop_reader_ = true;
  if (reader_.joinable()) reader_.join();
}

// Every line is parsed and stamped as it arrives. The first one after start may have begun
// before anything was read, so it never counts as fresh (began = the epoch).
void AsciiLineMagnetometer::reader_loop() {
  constexpr size_t kRing = 4096;  // a burst of many times any pose's readings
  std::string pending;
  SteadyTime last_end{};
  while (!stop_reader_) {
    auto bytes = link_.read_some(std::chrono::milliseconds(100));
    const auto arrival = std::chrono::steady_clock::now();
    const auto stamp = std::chrono::system_clock::now();
    if (!bytes) {
      std::lock_guard lock(mutex_);
      reader_error_ = bytes.error();
      arrived_cv_.notify_all();
      return;
    }
    pending += *bytes;
    std::vector<Arrived> lines;
    while (const auto line = take_line(pending)) {
      if (auto v = parse_ascii_line(*line, config_))
        lines.push_back({last_end, stamp, *v});
      else
        ++rejected_;
      last_end = arrival;
    }
    if (pending.size() > kMaxLine) {
      ++rejected_;
      pending.clear();  // the line it ends in is partial: began stays before it, so not fresh
    }
    if (lines.empty()) continue;
    std::lock_guard lock(mutex_);
    for (auto& l : lines) ring_.push_back(l);
    while (ring_.size() > kRing) ring_.pop_front();
    arrived_cv_.notify_all();
  }
}

}  // namespace magrig::drivers
