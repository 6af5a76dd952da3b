#pragma once
// Honeywell HMR2300 wire format, without I/O (the serial/TCP transport lives in the driver):
// command strings and a streaming decoder of ASCII and binary readings. docs/hmr2300.md.
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "calib/types.hpp"

namespace magrig::drivers::hmr2300 {

inline constexpr double kCountsPerGauss = 15000.0;
inline constexpr double kNanoteslaPerGauss = 100000.0;
inline constexpr double kNanoteslaPerCount = kNanoteslaPerGauss / kCountsPerGauss;  // 6.67
inline constexpr int kMaxCounts = 30000;              // ±2 gauss full scale
inline constexpr std::size_t kBinaryRecordBytes = 7;  // X, Y, Z big-endian int16, then CR
inline constexpr std::size_t kAsciiRecordBytes = 28;
inline constexpr std::size_t kMaxAsciiLine =
    4 * kAsciiRecordBytes;  // longer: garbage                                // 3 × (sign, 6 digits
                            // with comma, 2 spaces), CR
inline constexpr char kEscape = 0x1B;  // stops continuous output

// Commands, addressed to device `dd` (00–98; 99 addresses all). Each ends with CR.
std::string write_enable(int device);  // *ddWE: enables the next write command only
std::string set_rate(int device,
                     int samples_per_s);  // *ddR=nnn; 10, 20, 25, 30, 40, 50, 60, 100, 123, 154
std::string ascii_output(int device);     // *ddA
std::string binary_output(int device);    // *ddB
std::string single_reading(int device);   // *ddP
std::string continuous(int device);       // *ddC (ESC stops)
std::string query(int device);            // *ddQ
std::string read_id();                    // *99ID=
std::string serial_number(int device);    // *dd#: the unit's serial number, "SER# nnnn"
bool valid_rate(int samples_per_s);

enum class Reply { ok, reenter, write_disabled, other };
Reply parse_reply(std::string_view line);  // "OK", "Re-enter", "WE_OFF"
// The serial in a reply to *dd# ("SER# 0712345"), or nullopt for any other line.
std::optional<std::string> parse_serial(std::string_view line);

enum class Format { ascii, binary };

struct Reading {
  std::int16_t counts[3];
  Vec3 field_nT() const { return Vec3(counts[0], counts[1], counts[2]) * kNanoteslaPerCount; }
};

// Splits a byte stream into readings. Binary records are framed by count (data bytes may be
// 0x0D), and checked by their CR; ASCII records by CR. Garbage is skipped and counted, and the
// decoder resynchronises on the next two consistent records (binary) or the next CR (ASCII).
class Decoder {
 public:
  explicit Decoder(Format format) : format_(format) {}
  void set_format(Format f);
  // Appends bytes and returns the readings completed by them.
  std::vector<Reading> feed(std::string_view bytes);

  std::uint64_t bytes_discarded() const { return discarded_; }
  std::uint64_t records_rejected() const { return rejected_; }  // malformed or out of range

 private:
  std::vector<Reading> feed_binary();
  std::vector<Reading> feed_ascii();
  Format format_;
  std::string buffer_;
  bool in_sync_ = false;
  bool skipping_line_ = false;  // ASCII: inside an overlong line, until its CR
  std::uint64_t discarded_ = 0, rejected_ = 0;
};

// One ASCII record ("-15,000    1,234      -56  " style, CR removed); nullopt if malformed.
std::optional<Reading> parse_ascii_record(std::string_view record);

}  // namespace magrig::drivers::hmr2300
