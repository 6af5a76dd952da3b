// Measuring one pose: the move (re-issued after a link fault or a controller restart), the
// settle, the readings (re-sampled with backoff after silence, garbage, spikes or a dropped
// link), and the pose stored with every raw reading.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>

#include "calib/pose_statistics.hpp"
#include "daemon/journal_log.hpp"
#include "daemon/runner.hpp"

namespace magrig::daemon {
namespace {

std::string describe(const drivers::DeviceError& e) {
  return std::string(drivers::to_string(e.code)) + ": " + e.message;
}

}  // namespace

// Why a burst does not look like one attitude, or "": a trend or a step across it, or a spread
// far above the instrument's quantum and the session's stationary poses (loaded from the store
// the first time, so a resumed job holds its bursts against the same poses).
std::string Runner::stationarity_problem(long id, const std::string& session,
                                         const std::vector<Vec3>& readings, double spread_nT) {
  auto [spreads, added] = clean_spreads_.try_emplace(session);
  if (added)
    for (const auto& p : store_.poses(id))
      if (p.session == session && p.flags.empty()) spreads->second.push_back(p.spread_nT);
  const double quantum = magnetometer_.resolution_nT();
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
  const double t_start = clock_.now_s();
  // A reading burst spoilt by silence, garbage, spikes or a dropped link is measured again
  // (the driver resynchronises or reconnects first), up to magnetometer.pose_attempts in all,
  // with a doubling pause between, so a device that takes seconds to come back is waited for.
  const auto& mc = config_.magnetometer;
  std::string last_error;
  bool link_broken = false;
  auto backoff = mc.retry_backoff;
  for (int attempt = 0; attempt < mc.pose_attempts && !abort_; ++attempt) {
    if (attempt > 0) {
      spdlog::warn("{}: re-sampling ({} of {}) in {} ms after {}", where, attempt + 1,
                   mc.pose_attempts, backoff.count(), last_error);
      set_progress([&](Progress& p) { p.reason = "re-sampling after " + last_error; });
      if (!wait_interruptible(std::chrono::duration<double>(backoff).count())) break;
      backoff = std::min(backoff * 2, mc.retry_backoff_max);
    }
    liveness_.busy_for(mc.read_timeout + std::chrono::seconds(15));
    if (link_broken) {  // reconnect before sampling again
      magnetometer_.close();
      auto s = magnetometer_.open();
      if (s) s = magnetometer_.configure();
      if (!s) {
        last_error = "reconnecting: " + describe(s.error());
        continue;
      }
      link_broken = false;
      spdlog::info("{}: magnetometer reconnected", where);
    }
    // The driver drops whatever arrived before this call: only readings after the settle.
    const double read_began_s = clock_.monotonic_s();
    auto r = magnetometer_.read(spec.samples_per_pose, spec.discard_per_pose, mc.read_timeout);
    const double took_s = clock_.monotonic_s() - read_began_s;
    liveness_.beat();
    if (!r) {
      last_error = describe(r.error());
      using drivers::DeviceErrc;
      link_broken = r.error().code == DeviceErrc::connection_lost ||
                    r.error().code == DeviceErrc::not_connected ||
                    r.error().code == DeviceErrc::io_error;
      continue;
    }
    {  // the rate it delivered, for the time model
      const double hz = (spec.samples_per_pose + spec.discard_per_pose) / std::max(took_s, 1e-3);
      const double before = delivered_hz_.load();
      delivered_hz_.store(before > 0 ? 0.8 * before + 0.2 * hz : hz);
    }
    std::vector<Vec3> fields;
    for (const auto& s : *r) fields.push_back(s.field_nT);
    const auto stats = robust_pose_statistics(fields, magnetometer_.resolution_nT());
    if (stats.kept * 2 < static_cast<int>(fields.size())) {
      last_error = std::to_string(fields.size() - static_cast<size_t>(stats.kept)) + " of " +
                   std::to_string(fields.size()) + " readings were spikes";
      continue;
    }
    // A burst that is not one attitude is sampled again with the same back-off; if every
    // sampling is so, the last is stored flagged, and the fit and Table 5 say so.
    const std::string unsteady = stationarity_problem(id, session, fields, stats.spread_nT);
    if (!unsteady.empty() && attempt + 1 < mc.pose_attempts) {
      last_error = unsteady;
      continue;
    }
    PoseRecord rec;
    rec.job = id;
    rec.session = session;
    rec.phase = phase;
    rec.pose = k;
    rec.target = target;
    rec.actual = st->attitude();
    rec.mean_nT = stats.mean_nT;
    rec.spread_nT = stats.spread_nT;
    rec.num_samples = stats.kept;
    rec.num_rejected = static_cast<int>(fields.size()) - stats.kept;
    rec.t_start = t_start;
    rec.t_end = clock_.now_s();
    if (!unsteady.empty()) {
      rec.flags = "non_stationary";
      spdlog::warn("{}: stored flagged non_stationary after {} samplings: {}", where,
                   mc.pose_attempts, unsteady);
    } else {
      clean_spreads_[session].push_back(stats.spread_nT);
    }
    std::vector<SampleRecord> samples;
    for (size_t i = 0; i < r->size(); ++i)
      samples.push_back({std::chrono::duration<double>((*r)[i].time.time_since_epoch()).count(),
                         fields[i], stats.rejected[i]});
    if (auto s = store_.add_pose(rec, samples); !s) return JobFailure{where + ": " + s.error()};
    nlohmann::json event{{"event", "pose"},
                         {"job", id},
                         {"session", session},
                         {"phase", phase_name},
                         {"pose", k + 1},
                         {"field_nT", protocol::vec_json(rec.mean_nT)},
                         {"total_nT", rec.mean_nT.norm()},
                         {"samples", rec.num_samples},
                         {"rejected", rec.num_rejected}};
    if (!unsteady.empty()) {
      event["flags"] = {rec.flags};
      event["why"] = unsteady;
    }
    emit(std::move(event));
    return std::nullopt;
  }
  if (link_broken) {  // the next job reconnects first
    std::lock_guard lock(mutex_);
    magnetometer_ready_ = false;
    set_device_error(false, last_error);
  }
  if (abort_) return aborted();
  return JobFailure{where + ": magnetometer: " + last_error + " (sampled " +
                    std::to_string(mc.pose_attempts) + " times)"};
}

}  // namespace magrig::daemon
