// Measuring one pose: the move (re-issued after a link fault or a controller restart), the
// settle, then the magnetometer's readings (sensor_sampler.cpp: re-sampled with backoff after
// silence, garbage, spikes or a dropped link), and the pose stored with every raw reading.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>

#include "daemon/journal_log.hpp"
#include "daemon/runner.hpp"

namespace magrig::daemon {
namespace {

std::string describe(const drivers::DeviceError& e) {
  return std::string(drivers::to_string(e.code)) + ": " + e.message;
}

}  // namespace

std::optional<Runner::JobFailure> Runner::measure_pose(long id, const std::string& session,
                                                       Phase phase, int k, const Attitude& target,
                                                       const JobSpec& spec) {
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
  const SensorSampler::Host host{
      [this](double s) { return wait_interruptible(s); },
      [this](const std::string& why) { set_progress([&](Progress& p) { p.reason = why; }); },
      [this] { return abort_.load(); }, liveness_};
  auto burst = sensor_.sample(pose, spec.samples_per_pose, spec.discard_per_pose, where, host);
  if (!burst) {
    if (burst.error().link_broken) {  // the next job reconnects first
      std::lock_guard lock(mutex_);
      magnetometer_ready_ = false;
      set_device_error(false, burst.error().message);
    }
    if (abort_) return aborted();
    return JobFailure{where + ": magnetometer: " + burst.error().message + " (sampled " +
                      std::to_string(sensor_.config().pose_attempts) + " times)"};
  }
  const PoseRecord& rec = burst->pose;
  if (auto s = store_.add_pose(rec, burst->samples); !s)
    return JobFailure{where + ": " + s.error()};
  nlohmann::json event{{"event", "pose"},
                       {"job", id},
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
  return std::nullopt;
}

}  // namespace magrig::daemon
