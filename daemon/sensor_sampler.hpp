#pragma once
// One magnetometer's part of a pose, apart from the table: its burst read after the settle
// (re-sampled with a doubling back-off after silence, garbage, spikes, a dropped link or a burst
// that does not look like one attitude), the burst's statistics, and the pose with every raw
// reading as the store takes it. The runner moves and settles the table once per pose and asks
// each sensor's sampler for its part; what a sampler keeps (the session's clean spreads, the
// rate its instrument delivers) is its own sensor's.
#include <atomic>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "config/daemon_config.hpp"
#include "daemon/clock.hpp"
#include "daemon/keepalive.hpp"
#include "daemon/store.hpp"
#include "drivers/device.hpp"

namespace magrig::daemon {

class SensorSampler {
 public:
  // What the sampler asks of the job that runs it.
  struct Host {
    std::function<bool(double seconds)> wait;          // false when the job is aborted
    std::function<void(const std::string&)> progress;  // the reason shown while it waits
    std::function<bool()> aborted;
    Liveness& liveness;  // declared busy around each read, as the table's watchdog needs
  };
  struct Burst {
    PoseRecord pose;
    std::vector<SampleRecord> samples;
    std::string unsteady;  // why the stored burst is flagged non_stationary, or ""
  };
  struct Failure {
    std::string message;       // the last sampling's (after magnetometer.pose_attempts, or aborted)
    bool link_broken = false;  // the next job reconnects first
  };

  SensorSampler(std::string id, drivers::Magnetometer& device,
                const config::MagnetometerConfig& config, Store& store, const Clock& clock);

  const std::string& id() const { return id_; }
  drivers::Magnetometer& device() { return device_; }
  double resolution_nT() const { return device_.resolution_nT(); }
  const config::MagnetometerConfig& config() const { return config_; }

  // Open, configure and take one reading: connected means a valid reading in the configured
  // protocol, not an open port. "" when ready, else why not (naming the driver).
  std::string connect(Liveness& liveness);

  // The pose's readings: `pose` names the job, session, phase, number and attitudes; the rest
  // of the record is filled here. The session's stationary poses that a burst's spread is held
  // against are loaded from the store the first time (a resumed job uses the same ones).
  Result<Burst, Failure> sample(PoseRecord pose, int samples, int discard, const std::string& where,
                                const Host& host);

  void new_job() { clean_spreads_.clear(); }
  // Asks the instrument its serial number (drivers::Magnetometer::serial_number): nullopt when
  // it has no way to say it; an error when it did not answer.
  drivers::DeviceResult<std::optional<std::string>> query_serial(Liveness& liveness);
  // Readings per second the instrument delivered (a running mean), 0 before the first burst.
  double delivered_rate_hz() const { return delivered_hz_.load(); }

 private:
  drivers::Status reopen();  // close, open, configure
  std::string stationarity_problem(long job, const std::string& session,
                                   const std::vector<Vec3>& readings, double spread_nT);

  std::string id_;
  drivers::Magnetometer& device_;
  const config::MagnetometerConfig& config_;
  Store& store_;
  const Clock& clock_;
  std::map<std::string, std::vector<double>> clean_spreads_;  // by session, of the current job
  std::atomic<double> delivered_hz_{0};
};

}  // namespace magrig::daemon
