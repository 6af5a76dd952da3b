#pragma once
// A generic line-oriented magnetometer (FVM-400 style): either polled with a command per reading
// or streaming after a start command; each line holds the three components among its fields.
#include <array>
#include <chrono>
#include <optional>
#include <string>

#include "drivers/byte_link.hpp"
#include "drivers/device.hpp"

namespace magrig::drivers {

struct AsciiLineConfig {
  LinkConfig link;
  std::string poll_command;   // sent before each reading, e.g. "D\r\n"; empty: the device streams
  std::string start_command;  // for streaming devices, e.g. "S1\r\n" (optional)
  std::string stop_command;   // e.g. "S0\r\n" (optional)
  char separator = ',';       // ' ' means any run of blanks or tabs
  std::array<int, 3> columns = {0, 1, 2};  // fields holding x, y, z (0-based)
  double scale_to_nT = 1.0;                // field value × scale = nT
  double resolution_nT = 1.0;              // the instrument's smallest step, in nT
  double sample_rate_hz = 10;  // readings per second it delivers (for session-time forecasts)
  std::chrono::milliseconds reply_timeout{1000};
  std::optional<std::string> validate() const;
};

// One line → field in nT (fields by separator, columns picked, scaled); nullopt if malformed.
std::optional<Vec3> parse_ascii_line(std::string_view line, const AsciiLineConfig& config);

class AsciiLineMagnetometer final : public Magnetometer {
 public:
  explicit AsciiLineMagnetometer(AsciiLineConfig config);
  ~AsciiLineMagnetometer() override;
  Status open() override;
  Status configure() override;
  double resolution_nT() const override { return config_.resolution_nT; }
  DeviceResult<std::vector<FieldSample>> read(int n, int discard,
                                              std::chrono::milliseconds timeout) override;
  void close() override;
  long lines_rejected() const { return rejected_; }

 private:
  DeviceResult<std::string> next_line(std::chrono::steady_clock::time_point deadline);
  AsciiLineConfig config_;
  ByteLink link_;
  std::string buffer_;
  long rejected_ = 0;
};

}  // namespace magrig::drivers
