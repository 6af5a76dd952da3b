#include "daemon/sensor_sampler.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>

#include "calib/pose_statistics.hpp"

namespace magrig::daemon {
namespace {

std::string describe(const drivers::DeviceError& e) {
  return std::string(drivers::to_string(e.code)) + ": " + e.message;
}

}  // namespace

SensorSampler::SensorSampler(std::string id, drivers::Magnetometer& device,
                             const config::MagnetometerConfig& config, Store& store,
                             const Clock& clock)
    : id_(std::move(id)), device_(device), config_(config), store_(store), clock_(clock) {}

drivers::Status SensorSampler::reopen() {
  device_.close();
  auto s = device_.open();
  if (s) s = device_.configure();
  return s;
}

std::string SensorSampler::connect(Liveness& liveness) {
  const auto probe = std::min(std::chrono::milliseconds(3000), config_.read_timeout);
  liveness.busy_at_least_for(probe + std::chrono::seconds(15));
  if (auto s = reopen(); !s) return s.error().message;
  // A wrong driver or format is named now, not 16 s into a job.
  auto r = device_.read(1, 0, probe);
  if (r) return "";
  char buf[96];
  std::snprintf(buf, sizeof buf, "no valid %s reading in %.1f s; is magnetometer.driver right?",
                config_.driver.c_str(), std::chrono::duration<double>(probe).count());
  return std::string(buf) + " (" + r.error().message + ")";
}

drivers::DeviceResult<std::optional<std::string>> SensorSampler::query_serial(Liveness& liveness) {
  liveness.busy_at_least_for(config_.read_timeout + std::chrono::seconds(5));
  return device_.serial_number();
}

// Why a burst does not look like one attitude, or "": a trend or a step across it, or a spread
// far above the instrument's quantum and the session's stationary poses of this sensor.
std::string SensorSampler::stationarity_problem(long job, const std::string& session,
                                                const std::vector<Vec3>& readings,
                                                double spread_nT) {
  auto [spreads, added] = clean_spreads_.try_emplace(session);
  if (added)
    for (const auto& p : store_.poses(job))
      if (p.sensor == id_ && p.session == session && p.flags.empty())
        spreads->second.push_back(p.spread_nT);
  const double quantum = device_.resolution_nT();
  if (const auto still = burst_stationarity(readings, quantum); !still.stationary)
    return "the readings do not look like one attitude: " + still.describe();
  if (spread_far_above(spread_nT, spreads->second, quantum)) {
    char buf[200];
    std::snprintf(buf, sizeof buf,
                  "the readings do not look like one attitude: a spread of %.1f nT, over ten "
                  "times the session's other poses and the instrument's %.2f nT quantum",
                  spread_nT, quantum);
    return buf;
  }
  return "";
}

Result<SensorSampler::Burst, SensorSampler::Failure> SensorSampler::sample(PoseRecord pose,
                                                                           int samples, int discard,
                                                                           const std::string& where,
                                                                           const Host& host) {
  pose.sensor = id_;
  pose.t_start = clock_.now_s();
  // A burst spoilt by silence, garbage, spikes or a dropped link is measured again (the driver
  // resynchronises or reconnects first), up to magnetometer.pose_attempts in all, with a
  // doubling pause between, so a device that takes seconds to come back is waited for.
  Failure failure;
  auto backoff = config_.retry_backoff;
  for (int attempt = 0; attempt < config_.pose_attempts && !host.aborted(); ++attempt) {
    if (attempt > 0) {
      spdlog::warn("{}: re-sampling ({} of {}) in {} ms after {}", where, attempt + 1,
                   config_.pose_attempts, backoff.count(), failure.message);
      host.progress("re-sampling after " + failure.message);
      if (!host.wait(std::chrono::duration<double>(backoff).count())) break;
      backoff = std::min(backoff * 2, config_.retry_backoff_max);
    }
    host.liveness.busy_at_least_for(config_.read_timeout + std::chrono::seconds(15));
    if (failure.link_broken) {  // reconnect before sampling again
      if (auto s = reopen(); !s) {
        failure.message = "reconnecting: " + describe(s.error());
        continue;
      }
      failure.link_broken = false;
      spdlog::info("{}: magnetometer reconnected", where);
    }
    // The driver drops whatever arrived before this call: only readings after the settle.
    const double read_began_s = clock_.monotonic_s();
    auto r = device_.read(samples, discard, config_.read_timeout);
    const double took_s = clock_.monotonic_s() - read_began_s;
    host.liveness.beat();
    if (!r) {
      failure.message = describe(r.error());
      using drivers::DeviceErrc;
      failure.link_broken = r.error().code == DeviceErrc::connection_lost ||
                            r.error().code == DeviceErrc::not_connected ||
                            r.error().code == DeviceErrc::io_error;
      continue;
    }
    {  // the rate it delivered, for the time model
      const double hz = (samples + discard) / std::max(took_s, 1e-3);
      const double before = delivered_hz_.load();
      delivered_hz_.store(before > 0 ? 0.8 * before + 0.2 * hz : hz);
    }
    std::vector<Vec3> fields;
    for (const auto& s : *r) fields.push_back(s.field_nT);
    const auto stats = robust_pose_statistics(fields, device_.resolution_nT());
    if (stats.kept * 2 < static_cast<int>(fields.size())) {
      failure.message = std::to_string(fields.size() - static_cast<size_t>(stats.kept)) + " of " +
                        std::to_string(fields.size()) + " readings were spikes";
      continue;
    }
    // A burst that is not one attitude is sampled again with the same back-off; if every
    // sampling is so, the last is stored flagged, and the fit and Table 5 say so.
    Burst burst;
    burst.unsteady = stationarity_problem(pose.job, pose.session, fields, stats.spread_nT);
    if (!burst.unsteady.empty() && attempt + 1 < config_.pose_attempts) {
      failure.message = burst.unsteady;
      continue;
    }
    pose.mean_nT = stats.mean_nT;
    pose.spread_nT = stats.spread_nT;
    pose.num_samples = stats.kept;
    pose.num_rejected = static_cast<int>(fields.size()) - stats.kept;
    pose.t_end = clock_.now_s();
    if (!burst.unsteady.empty()) {
      pose.flags = "non_stationary";
      spdlog::warn("{}: stored flagged non_stationary after {} samplings: {}", where,
                   config_.pose_attempts, burst.unsteady);
    } else {
      clean_spreads_[pose.session].push_back(stats.spread_nT);
    }
    for (size_t i = 0; i < r->size(); ++i)
      burst.samples.push_back(
          {std::chrono::duration<double>((*r)[i].time.time_since_epoch()).count(), fields[i],
           stats.rejected[i]});
    burst.pose = std::move(pose);
    return burst;
  }
  return failure;
}

}  // namespace magrig::daemon
