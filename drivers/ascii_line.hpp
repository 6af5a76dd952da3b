#pragma once
// A generic line-oriented magnetometer (FVM-400 style): either polled with a command per reading
// or streaming after a start command; each line holds the three components among its fields.
// A streaming instrument is read all the time by a reader thread of the driver's own, each line
// stamped when it arrives and kept in a bounded ring: nothing it sends while the table moves
// waits in a kernel or adapter buffer to be read later and taken for a fresh reading.
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "drivers/byte_link.hpp"
#include "drivers/device.hpp"
#include "drivers/registry.hpp"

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
  // Streaming: only readings whose whole line arrived after this call began.
  DeviceResult<std::vector<FieldSample>> read(int n, int discard,
                                              std::chrono::milliseconds timeout) override;
  void close() override;
  long lines_rejected() const { return rejected_; }

 private:
  using SteadyTime = std::chrono::steady_clock::time_point;
  struct Arrived {
    SteadyTime began;  // when the line before it ended: no byte of this one came earlier
    std::chrono::system_clock::time_point time;  // when its end arrived
    Vec3 field_nT;
  };
  DeviceResult<std::string> next_line(SteadyTime deadline);
  DeviceResult<std::vector<FieldSample>> read_polled(int n, int discard,
                                                     std::chrono::milliseconds timeout);
  DeviceResult<std::vector<FieldSample>> read_streamed(int n, int discard,
                                                       std::chrono::milliseconds timeout);
  void start_reader();
  void stop_reader();
  void reader_loop();
  AsciiLineConfig config_;
  ByteLink link_;  // the reader thread's alone while it runs
  std::string buffer_;
  std::atomic<long> rejected_ = 0;
  // Streaming: the reader thread and the ring it fills.
  std::thread reader_;
  std::atomic<bool> stop_reader_ = false;
  std::mutex mutex_;
  std::condition_variable arrived_cv_;
  std::deque<Arrived> ring_;                 // guarded by mutex_
  std::optional<DeviceError> reader_error_;  // guarded by mutex_: why the reader stopped
};

// The `magnetometer` section's keys for this driver (registry name "ascii-line";
// ascii_line_config.cpp).
Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_ascii_line(
    protocol::Reader& section);

}  // namespace magrig::drivers
