// Measuring one pose: the move (re-issued after a link fault or a controller restart), the
// settle, then the magnetometer's readings (sensor_sampler.cpp: re-sampled with backoff after
// silence, garbage, spikes or a dropped link), and the pose stored with every raw reading.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <thread>

#include "daemon/journal_log.hpp"
#include "daemon/runner.hpp"

namespace magrig::daemon {
namespace {

std::string describe(const drivers::DeviceError& e) {
  return std::string(drivers::to_string(e.code)) + ": " + e.message;
}

}  // namespace

std::vector<Result<SensorSampler::Burst, SensorSampler::Failure>> Runner::sample_sensors(
    const PoseRecord& pose, const JobSpec& spec, const std::string& where,
    const std::vector<std::size_t>& sensors) {
  const SensorSampler::Host host{
      [this](double s) { return wait_interruptible(s); },
      [this](const std::string& why) { set_progress([&](Progress& p) { p.reason = why; }); },
      [this] { return abort_.load(); }, liveness_};
  using Outcome = Result<SensorSampler::Burst, SensorSampler::Failure>;
  std::vector<Outcome> out(sensors.size(), Outcome(SensorSampler::Failure{"not sampled"}));
  const auto one = [&](std::size_t i) {
    SensorSampler& sensor = *sensors_[sensors[i]];
    PoseRecord p = pose;
    p.sensor = sensor.id();
    const auto readings = spec.readings_of(sensor.id());
    try {
      out[i] = sensor.sample(std::move(p), readings.samples_per_pose, readings.discard_per_pose,
                             sensors_.size() == 1 ? where : where + " " + sensor.id(), host);
    } catch (const std::exception& e) {  // a thread must not end the daemon
      out[i] = SensorSampler::Failure{std::string("internal error: ") + e.what()};
    }
  };
  // Every sensor at once: the pose takes its slowest burst, not the sum of them. (jthreads: a
  // thread that cannot be started leaves the others joined, not the daemon terminated.)
  {
    std::vector<std::jthread> others;
    for (std::size_t i = 1; i < sensors.size(); ++i) others.emplace_back(one, i);
    if (!sensors.empty()) one(0);
  }
  return out;
}

std::optional<Runner::JobFailure> Runner::measure_pose(long id, const std::string& session,
                                                       Phase phase, int k, const Attitude& target,
                                                       const JobSpec& spec,
                                                       const std::vector<std::size_t>& sensors) {
  const std::string phase_name(to_string(phase));
  const std::string where = session + " " + phase_name + " pose " + std::to_string(k + 1);
  const LogScope log_scope({.job = id, .session = session, .phase = phase_name, .pose = k + 1});
  set_progress([&](Progress& p) { p.reason = "moving"; });
  // A move that failed on the link or met a restarted controller is issued again (the driver
  // has reconnected with backoff and re-applies its settings first); a fault of the table
  // itself (axis fault, stuck, limit, e-stop, heartbeat) is not.
  const int attempts = config_.turntable.rig().pose_attempts;
  auto st = table_.move_to(target);
  for (int attempt = 1;
       !st && attempt < attempts && drivers::is_retryable(st.error().code) && !abort_; ++attempt) {
    const std::string why = describe(st.error());
    spdlog::warn("{}: re-issuing the pose ({} of {}) after {}", where, attempt + 1, attempts, why);
    set_progress([&](Progress& p) { p.reason = "re-issuing the move after " + why; });
    st = table_.move_to(target);
  }
  if (!st) {
    if (st.error().code == drivers::DeviceErrc::cancelled) return aborted();
    std::lock_guard lock(mutex_);
    table_connected_ = table_.connected();
    const bool retried = drivers::is_retryable(st.error().code) && attempts > 1;
    return JobFailure{
        where + ": " + describe(st.error()) +
        (retried ? " (the move was issued " + std::to_string(attempts) + " times)" : "")};
  }
  {
    std::lock_guard lock(mutex_);
    last_attitude_ = st->attitude();
  }
  set_progress([&](Progress& p) { p.reason = "settling"; });
  if (!wait_interruptible(spec.settle_s)) return aborted();
  set_progress([&](Progress& p) { p.reason = "sampling"; });
  PoseRecord pose;
  pose.job = id;
  pose.session = session;
  pose.phase = phase;
  pose.pose = k;
  pose.target = target;
  pose.actual = st->attitude();
  auto bursts = sample_sensors(pose, spec, where, sensors);
  for (std::size_t i = 0; i < sensors.size(); ++i) {
    const std::size_t s = sensors[i];
    SensorSampler& sensor = *sensors_[s];
    auto& burst = bursts[i];
    if (!burst) {
      if (burst.error().link_broken) {  // the next job reconnects first
        std::lock_guard lock(mutex_);
        links_[s].ready = false;
        set_sensor_error(s, burst.error().message);
      }
      if (abort_) return aborted();
      const std::string why = burst.error().message + " (sampled " +
                              std::to_string(sensor.config().pose_attempts) + " times)";
      if (sensors_.size() == 1) return JobFailure{where + ": magnetometer: " + why};
      // One of several: the others go on, and the job names it when it ends.
      failed_sensors_[sensor.id()] = where + ": " + why;
      spdlog::error("{}: magnetometer {} failed, left for the rest of the job: {}", where,
                    sensor.id(), why);
      emit({{"event", "sensor_failed"},
            {"job", id},
            {"sensor", sensor.id()},
            {"session", session},
            {"phase", phase_name},
            {"pose", k + 1},
            {"reason", why}});
      continue;
    }
    const PoseRecord& rec = burst->pose;
    if (auto st = store_.add_pose(rec, burst->samples); !st)
      return JobFailure{where + ": " + st.error()};
    nlohmann::json event{{"event", "pose"},
                         {"job", id},
                         {"sensor", sensor.id()},
                         {"session", session},
                         {"phase", phase_name},
                         {"pose", k + 1},
                         {"field_nT", protocol::vec_json(rec.mean_nT)},
                         {"total_nT", rec.mean_nT.norm()},
                         {"samples", rec.num_samples},
                         {"rejected", rec.num_rejected}};
    if (!burst->unsteady.empty()) {
      event["flags"] = {rec.flags};
      event["why"] = burst->unsteady;
    }
    emit(std::move(event));
  }
  if (active_sensors().empty())
    return JobFailure{"every sensor failed: " + failed_sensors_reason()};
  return std::nullopt;
}

}  // namespace magrig::daemon
