#pragma once
// The drivers magrigd can be configured with, by name: `turntable.driver` and
// `magnetometer.driver`. Each registered driver reads its own keys of its configuration section
// (errors name the key and the rule) and returns a configured driver: it makes devices, and it
// states the protocol-neutral facts that planning, session-time forecasts and the job runner
// use. Outside drivers/ (and sim/'s own table of emulators) nothing names a driver; adding one is
// its own files plus one line in registry.cpp. docs/drivers.md.
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "calib/result.hpp"
#include "drivers/device.hpp"
#include "protocol/json_reader.hpp"

namespace magrig::drivers {

class TurntableDriver {
 public:
  virtual ~TurntableDriver() = default;
  virtual const RigDescription& rig() const = 0;
  // A new table with a link of its own: the runner's, and the e-stop worker's, which must not
  // wait behind a move.
  virtual std::unique_ptr<Turntable> make() const = 0;
};

class MagnetometerDriver {
 public:
  virtual ~MagnetometerDriver() = default;
  // The rate the configuration promises, until readings show the one delivered (forecasts).
  virtual double sample_rate_hz() const = 0;
  virtual std::unique_ptr<Magnetometer> make() const = 0;
};

// A TurntableDriver that makes a Table from its configuration and states the rig it describes:
// what most drivers need (modbus_turntable_config.cpp, acutrol_turntable_config.cpp).
template <typename Table, typename Config>
class ConfiguredTurntable final : public TurntableDriver {
 public:
  ConfiguredTurntable(Config config, RigDescription rig)
      : config_(std::move(config)), rig_(std::move(rig)) {}
  const RigDescription& rig() const override { return rig_; }
  std::unique_ptr<Turntable> make() const override { return std::make_unique<Table>(config_); }

 private:
  Config config_;
  RigDescription rig_;
};

// The same for a magnetometer: makes a Device from its configuration, at the rate it promises.
template <typename Device, typename Config>
class ConfiguredMagnetometer final : public MagnetometerDriver {
 public:
  ConfiguredMagnetometer(Config config, double sample_rate_hz)
      : config_(std::move(config)), sample_rate_hz_(sample_rate_hz) {}
  double sample_rate_hz() const override { return sample_rate_hz_; }
  std::unique_ptr<Magnetometer> make() const override { return std::make_unique<Device>(config_); }

 private:
  Config config_;
  double sample_rate_hz_;
};

// A table's `axes`: three objects of min_deg, max_deg (yaw within ±720°, pitch and roll ±90°),
// rate_deg_per_s and acceleration_deg_per_s2, read into `axes`. The readers are returned for
// the caller to finish with its other nested objects.
std::vector<protocol::Reader> read_axis_limits(protocol::Reader& section,
                                               std::array<AxisLimits, 3>& axes);

template <typename Driver>
struct Registration {
  const char* name;
  // Reads this driver's keys of the section. Called once the caller has read its own keys, so
  // that it can report keys nobody read (section.finish()) before its checks that combine keys.
  // The error names the key and the rule.
  Result<std::shared_ptr<const Driver>, std::string> (*configure)(protocol::Reader& section);
};
using TurntableRegistration = Registration<TurntableDriver>;
using MagnetometerRegistration = Registration<MagnetometerDriver>;

// In registry.cpp; the first of each is the default when `driver` is absent.
std::span<const TurntableRegistration> turntable_drivers();
std::span<const MagnetometerRegistration> magnetometer_drivers();

// Reads `driver` (one of the registered names) and then that driver's keys. `name` receives the
// driver's name.
Result<std::shared_ptr<const TurntableDriver>, std::string> configure_turntable(
    protocol::Reader& section, std::string& name);
Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_magnetometer(
    protocol::Reader& section, std::string& name);

}  // namespace magrig::drivers
