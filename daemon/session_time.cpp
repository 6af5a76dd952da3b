#include "daemon/session_time.hpp"

#include "protocol/plan_json.hpp"

namespace magrig::daemon {

PlanRequest rig_plan_request(const config::DaemonConfig& config) {
  const auto& axes = config.turntable.rig().axes;
  PlanRequest req;
  req.reach = {{axes[0].min_deg, axes[0].max_deg},
               {axes[1].min_deg, axes[1].max_deg},
               {axes[2].min_deg, axes[2].max_deg}};
  req.inclination_deg = config.site_inclination_deg;
  req.declination_deg = config.site_declination_deg;
  return req;
}

RigMotion rig_motion(const config::DaemonConfig& config) {
  RigMotion motion;
  for (size_t k = 0; k < 3; ++k)
    // The driver moves each axis within its limits, never the short way round a wrap.
    motion[k] = {config.turntable.rig().axes[k].rate_deg_per_s,
                 config.turntable.rig().axes[k].acceleration_deg_per_s2, false};
  return motion;
}

double sample_rate_hz(const config::DaemonConfig& config, double delivered_hz) {
  if (delivered_hz > 0) return delivered_hz;
  return config.magnetometers.front().device->sample_rate_hz();
}

SessionTiming session_timing(const JobSpec& spec, const config::DaemonConfig& config,
                             double delivered_hz) {
  SessionTiming t{spec.settle_s, spec.discard_per_pose, spec.samples_per_pose,
                  sample_rate_hz(config, delivered_hz),
                  std::chrono::duration<double>(config.turntable.rig().in_position_time).count()};
  // Every sensor is read at once after the settle: a pose takes its slowest sensor's burst.
  const auto burst_s = [](const SessionTiming& s) {
    return (s.discard + s.readings) / s.sample_rate_hz;
  };
  for (std::size_t k = 1; k < config.magnetometers.size(); ++k) {
    const auto& m = config.magnetometers[k];
    if (m.device->sample_rate_hz() <= 0) continue;
    const auto readings = spec.readings_of(m.id);
    SessionTiming other = t;
    other.discard = readings.discard_per_pose;
    other.readings = readings.samples_per_pose;
    other.sample_rate_hz = m.device->sample_rate_hz();
    if (burst_s(other) > burst_s(t)) t = other;
  }
  return t;
}

SessionTime predict_session_time(const JobSpec& spec, const config::DaemonConfig& config,
                                 const Attitude& start, double delivered_hz) {
  std::vector<Attitude> all = spec.attitudes;
  all.insert(all.end(), spec.validation.begin(), spec.validation.end());
  std::vector<int> order(all.size());
  for (size_t i = 0; i < all.size(); ++i) order[i] = static_cast<int>(i);
  return magrig::predict_session_time(all, order, rig_motion(config),
                                      session_timing(spec, config, delivered_hz), start);
}

nlohmann::json predict_job_time(const JobSpec& spec, const config::DaemonConfig& config,
                                const Attitude& start, double delivered_hz) {
  nlohmann::json out = nlohmann::json::object();
  Attitude from = start;
  for (SessionKind kind : spec.sessions) {
    out[std::string(to_string(kind))] =
        protocol::to_json(predict_session_time(spec, config, from, delivered_hz));
    from = !spec.validation.empty()  ? spec.validation.back()
           : !spec.attitudes.empty() ? spec.attitudes.back()
                                     : from;
  }
  return out;
}

}  // namespace magrig::daemon
