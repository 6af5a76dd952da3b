#include "drivers/hmr2300_codec.hpp"

#include <array>
#include <cctype>
#include <cstdio>

namespace magrig::drivers::hmr2300 {
namespace {
constexpr char kCr = '\r';

std::string command(int device, const char* body) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "*%02d%s\r", device, body);
  return buf;
}

std::optional<std::int16_t> checked(long v) {
  if (v < -kMaxCounts || v > kMaxCounts) return std::nullopt;
  return static_cast<std::int16_t>(v);
}
}  // namespace

std::string write_enable(int device) {
  return command(device, "WE");
}
std::string set_rate(int device, int sps) {
  return command(device, ("R=" + std::to_string(sps)).c_str());
}
std::string ascii_output(int device) {
  return command(device, "A");
}
std::string binary_output(int device) {
  return command(device, "B");
}
std::string single_reading(int device) {
  return command(device, "P");
}
std::string continuous(int device) {
  return command(device, "C");
}
std::string serial_number(int device) {
  return command(device, "#");
}
std::optional<std::string> parse_serial(std::string_view line) {
  constexpr std::string_view kTag = "SER#";
  if (line.substr(0, kTag.size()) != kTag) return std::nullopt;
  line.remove_prefix(kTag.size());
  while (!line.empty() && line.front() == ' ') line.remove_prefix(1);
  while (!line.empty() && (line.back() == ' ' || line.back() == '\n')) line.remove_suffix(1);
  if (line.empty() || line.size() > 32) return std::nullopt;
  for (char c : line)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.')
      return std::nullopt;
  return std::string(line);
}
std::string query(int device) {
  return command(device, "Q");
}
std::string read_id() {
  return "*99ID=\r";
}

bool valid_rate(int sps) {
  for (int r : {10, 20, 25, 30, 40, 50, 60, 100, 123, 154})
    if (r == sps) return true;
  return false;
}

Reply parse_reply(std::string_view line) {
  while (!line.empty() && (line.back() == '\r' || line.back() == '\n' || line.back() == ' '))
    line.remove_suffix(1);
  while (!line.empty() && line.front() == ' ') line.remove_prefix(1);
  if (line == "OK") return Reply::ok;
  if (line == "Re-enter") return Reply::reenter;
  if (line == "WE_OFF") return Reply::write_disabled;
  return Reply::other;
}

std::optional<Reading> parse_ascii_record(std::string_view r) {
  Reading out{};
  std::size_t i = 0;
  for (int axis = 0; axis < 3; ++axis) {
    while (i < r.size() && r[i] == ' ') ++i;
    bool negative = false;
    if (i < r.size() && r[i] == '-') {
      negative = true;
      ++i;
      while (i < r.size() && r[i] == ' ') ++i;  // the sign sits in a fixed column
    }
    long value = 0;
    int digits = 0;
    while (i < r.size() && (std::isdigit(static_cast<unsigned char>(r[i])) || r[i] == ',')) {
      if (r[i] != ',') {
        value = value * 10 + (r[i] - '0');
        if (++digits > 5) return std::nullopt;
      }
      ++i;
    }
    if (digits == 0) return std::nullopt;
    const auto v = checked(negative ? -value : value);
    if (!v) return std::nullopt;
    out.counts[axis] = *v;
  }
  while (i < r.size() && r[i] == ' ') ++i;
  if (i != r.size()) return std::nullopt;
  return out;
}

void Decoder::set_format(Format f) {
  format_ = f;
  buffer_.clear();
  in_sync_ = false;
  skipping_line_ = false;
}

std::vector<Reading> Decoder::feed(std::string_view bytes) {
  buffer_.append(bytes);
  return format_ == Format::binary ? feed_binary() : feed_ascii();
}

std::vector<Reading> Decoder::feed_binary() {
  std::vector<Reading> out;
  std::size_t pos = 0;
  auto record_at = [&](std::size_t p) {
    return p + kBinaryRecordBytes <= buffer_.size() && buffer_[p + 6] == kCr;
  };
  while (true) {
    if (!in_sync_) {
      // Sync needs two consecutive records whose CRs sit where the count says.
      while (pos + 2 * kBinaryRecordBytes <= buffer_.size() &&
             !(record_at(pos) && record_at(pos + kBinaryRecordBytes))) {
        ++pos;
        ++discarded_;
      }
      if (pos + 2 * kBinaryRecordBytes > buffer_.size()) break;
      in_sync_ = true;
    }
    if (pos + kBinaryRecordBytes > buffer_.size()) break;
    if (buffer_[pos + 6] != kCr) {
      in_sync_ = false;  // lost framing: resynchronise from the next byte
      ++pos;
      ++discarded_;
      continue;
    }
    Reading r{};
    bool ok = true;
    for (int axis = 0; axis < 3; ++axis) {
      const auto hi = static_cast<unsigned char>(buffer_[pos + 2 * axis]);
      const auto lo = static_cast<unsigned char>(buffer_[pos + 2 * axis + 1]);
      const auto v = checked(static_cast<std::int16_t>((hi << 8) | lo));
      if (!v)
        ok = false;
      else
        r.counts[axis] = *v;
    }
    if (ok)
      out.push_back(r);
    else
      ++rejected_;
    pos += kBinaryRecordBytes;
  }
  buffer_.erase(0, pos);
  return out;
}

std::vector<Reading> Decoder::feed_ascii() {
  std::vector<Reading> out;
  std::size_t start = 0;
  while (true) {
    const auto cr = buffer_.find(kCr, start);
    if (cr == std::string::npos) break;
    std::string_view record(buffer_.data() + start, cr - start);
    start = cr + 1;
    if (skipping_line_) {  // the rest of an overlong line dropped earlier
      skipping_line_ = false;
      discarded_ += record.size();
      continue;
    }
    const bool overlong = record.size() > kMaxAsciiLine;  // counted as the bytes arrived
    while (!record.empty() && record.front() == '\n') record.remove_prefix(1);
    if (record.empty()) continue;
    std::optional<Reading> r;
    if (!overlong) r = parse_ascii_record(record);
    if (r) {
      out.push_back(*r);
    } else {
      ++rejected_;
      discarded_ += record.size();
    }
  }
  buffer_.erase(0, start);
  // A line longer than any record is garbage: drop it rather than grow without bound, and skip
  // its rest up to the next CR, so that where reads happen to split the stream changes nothing.
  if (buffer_.size() > kMaxAsciiLine) {
    discarded_ += buffer_.size();
    if (!skipping_line_) ++rejected_;
    buffer_.clear();
    skipping_line_ = true;
  }
  return out;
}

}  // namespace magrig::drivers::hmr2300
