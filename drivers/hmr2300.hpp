#pragma once
// The Honeywell HMR2300 as a Magnetometer: configure rate and output format, then read
// timestamped readings in continuous mode (ESC stops it). Wire format: hmr2300_codec.hpp.
#include <chrono>

#include "drivers/byte_link.hpp"
#include "drivers/device.hpp"
#include "drivers/hmr2300_codec.hpp"
#include "drivers/registry.hpp"

namespace magrig::drivers {

struct Hmr2300Config {
  LinkConfig link;
  int device_id = 0;  // the dd of *ddX commands
  int rate_sps = 20;
  hmr2300::Format format = hmr2300::Format::binary;
  std::chrono::milliseconds reply_timeout{1000};
  std::optional<std::string> validate() const;
};

struct MagnetometerStats {
  long readings = 0;
  long bytes_discarded = 0;
  long records_rejected = 0;
  long timeouts = 0;
};

class Hmr2300 final : public Magnetometer {
 public:
  explicit Hmr2300(Hmr2300Config config);
  ~Hmr2300() override;

  Status open() override;
  Status configure() override;
  // *dd#: the serial the unit answers with ("SER# nnnn"); a unit that answers otherwise has none.
  DeviceResult<std::optional<std::string>> serial_number() override;
  double resolution_nT() const override { return hmr2300::kNanoteslaPerCount; }
  DeviceResult<std::vector<FieldSample>> read(int n, int discard,
                                              std::chrono::milliseconds timeout) override;
  void close() override;
  MagnetometerStats stats() const;

 private:
  Status command(const std::string& cmd, bool expect_ok, std::string* reply_out = nullptr);
  void stop_and_drain();
  Hmr2300Config config_;
  ByteLink link_;
  hmr2300::Decoder decoder_;
  MagnetometerStats stats_;
};

// The `magnetometer` section's keys for this driver (registry name "hmr2300"; hmr2300_config.cpp).
Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_hmr2300(
    protocol::Reader& section);

}  // namespace magrig::drivers
