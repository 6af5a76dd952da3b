// The fits of a finished job and the paper's Table 5. Each session's fit, or its failure, is
// stored on its own: one failed fit leaves the other session's result.
#include <algorithm>
#include <map>
#include <tuple>

#include "calib/compensation.hpp"
#include "daemon/runner.hpp"
#include "daemon/session_time.hpp"
#include "protocol/fit_json.hpp"
#include "protocol/plan_json.hpp"

namespace magrig::daemon {

// The session's time as measured (first move to last pose, in one run) beside the time model's
// for the same poses in the order measured, from where the table stood.
nlohmann::json Runner::session_time_json(const std::string& session,
                                         const std::vector<PoseRecord>& poses,
                                         const JobSpec& spec) const {
  std::vector<Attitude> visited;
  for (Phase phase : protocol::kPhases)
    for (const auto& p : poses)  // the store orders them by phase, then pose
      if (p.session == session && p.phase == phase) visited.push_back(p.target);
  nlohmann::json j;
  const auto clock = clocks_.find(session);
  const Attitude start = clock != clocks_.end() ? clock->second.start : Attitude{};
  std::vector<int> order(visited.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  const SessionTime predicted =
      magrig::predict_session_time(visited, order, rig_motion(config_),
                                   session_timing(spec, config_, delivered_rate_hz()), start);
  j["predicted"] = protocol::to_json(predicted);
  j["poses"] = visited.size();
  if (clock != clocks_.end() && clock->second.whole && clock->second.end_s > 0) {
    const double measured = clock->second.end_s - clock->second.start_s;
    j["measured"] = measured;
    j["measured_over_predicted"] = measured / predicted.total_s();
  } else {
    j["measured"] = nullptr;
    j["why_not_measured"] = "the session was measured over more than one run of the job";
  }
  return j;
}

FitOptions Runner::fit_options(const JobSpec& spec) const {
  FitOptions opt;
  opt.method = spec.method;
  opt.reference_field_nT =
      spec.reference_field_nT ? spec.reference_field_nT : config_.site_field_nT;
  // The instrument's count, so that quantisation is named as such rather than as a disturbance.
  opt.resolution_nT = sensors_[lead_sensor()]->resolution_nT();
  // "Poorly determined" against what this table reaches, at this site.
  const auto& axes = config_.turntable.rig().axes;
  opt.reachable = AttitudeLimits{std::min(90.0, (axes[1].max_deg - axes[1].min_deg) / 2),
                                 std::min(180.0, (axes[2].max_deg - axes[2].min_deg) / 2)};
  opt.site_inclination_deg = config_.site_inclination_deg;
  return opt;
}

Observation observation_of(const PoseRecord& p) {
  Observation o;
  o.field_nT = p.mean_nT;
  o.attitude = p.actual;
  o.num_samples = p.num_samples;
  o.spread_nT = p.spread_nT;
  o.pose = p.pose;
  return o;
}

namespace {

// One sensor's fits of its own poses, session by session, and its Table 5; `failure` names each
// fit that failed ("" when none did).
struct SensorFits {
  protocol::SensorResult result;
  std::string failure;
};

SensorFits fit_sensor(const std::vector<PoseRecord>& poses, const JobSpec& spec,
                      const FitOptions& options) {
  std::map<std::string, std::vector<Observation>> calibration, validation;
  std::map<std::pair<Phase, std::string>, std::string> unsteady;  // → "3, 7" (1-based)
  for (const auto& p : poses) {
    (p.phase == Phase::calibration ? calibration : validation)[p.session].push_back(
        observation_of(p));
    if (p.flags.empty()) continue;
    std::string& list = unsteady[{p.phase, p.session}];
    list += (list.empty() ? "" : ", ") + std::to_string(p.pose + 1);
  }
  auto unsteady_warning = [&](Phase phase, const std::string& session) {
    const auto it = unsteady.find({phase, session});
    if (it == unsteady.end()) return std::optional<FitWarning>{};
    return std::optional<FitWarning>{FitWarning{
        "non_stationary_poses", session + " " + std::string(to_string(phase)) + " poses " +
                                    it->second +
                                    ": their readings did not look like one attitude in any "
                                    "sampling (a trend, a step or a spread far above the rest); "
                                    "stored flagged and used as measured"}};
  };
  SensorFits out;
  auto& fits = out.result.sessions;
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    FitOptions opt = options;
    if (kind == SessionKind::with_iron && fits.count("without_iron"))
      opt.reference_field_nT =
          fits.at("without_iron").field_nT;  // the sensor alone is the reference
    auto cal = fit(calibration[session], opt);
    if (!cal) {
      out.result.fit_errors[session] = {std::string(to_string(cal.error().code)),
                                        cal.error().message};
      out.failure += (out.failure.empty() ? "" : "; ") +
                     ("fit of " + session + ": " + std::string(to_string(cal.error().code)) + ": " +
                      cal.error().message);
      continue;
    }
    if (auto w = unsteady_warning(Phase::calibration, session)) cal->warnings.push_back(*w);
    fits[session] = *cal;
  }
  if (fits.count("without_iron") && fits.count("with_iron") &&
      !validation["without_iron"].empty()) {
    auto table = compare_sessions(fits.at("without_iron"), fits.at("with_iron"),
                                  validation["without_iron"], validation["with_iron"]);
    if (table) {
      out.result.comparison = *table;
      for (const char* session : {"without_iron", "with_iron"})
        if (auto w = unsteady_warning(Phase::validation, session))
          out.result.comparison_warnings.push_back(*w);
    }
  }
  return out;
}

}  // namespace

std::optional<Runner::JobFailure> Runner::fit_and_report(long id, const JobSpec& spec) {
  (void)store_.set_state(id, JobState::fitting, "");
  set_progress(
      [&](Progress& p) {
        p.state = JobState::fitting;
        p.reason.clear();
        p.num_poses = 0;
      },
      "state");
  const auto all = store_.poses(id);
  const auto of = [&](const std::string& sensor) {
    std::vector<PoseRecord> out;
    for (const auto& p : all)
      if (p.sensor == sensor) out.push_back(p);
    return out;
  };
  protocol::JobResult result;
  // Each sensor's fits of its own poses; the result's top level is the lead sensor's (the first
  // still answering: the one sensor of a single `magnetometer`), `sensors` has every one's.
  const std::size_t lead = lead_sensor();
  std::string failure;
  std::vector<std::string> failed_fits;
  bool any_fitted = false;
  for (std::size_t k = 0; k < sensors_.size(); ++k) {
    liveness_.busy_for(std::chrono::seconds(60));  // a fit of a sensor's poses is bounded
    FitOptions opt = fit_options(spec);
    opt.resolution_nT = sensors_[k]->resolution_nT();
    SensorFits fits = fit_sensor(of(sensors_[k]->id()), spec, opt);
    if (const auto f = failed_sensors_.find(sensors_[k]->id()); f != failed_sensors_.end())
      fits.result.failed = f->second;
    if (const auto s = serials_.find(sensors_[k]->id()); s != serials_.end()) {
      std::tie(fits.result.serial, fits.result.serial_source) = s->second;
      result.serials[s->first] = s->second.first;
    }
    any_fitted = any_fitted || !fits.result.sessions.empty();
    if (!fits.failure.empty()) {
      if (k == lead) failure = fits.failure;
      failed_fits.push_back(sensors_[k]->id() + ": " + fits.failure);
    }
    if (k == lead) static_cast<protocol::SensorResult&>(result) = fits.result;
    if (sensors_.size() > 1) result.sensors[sensors_[k]->id()] = std::move(fits.result);
  }
  liveness_.beat();
  const auto lead_poses = of(sensors_[lead]->id());
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    if (auto a = adaptive_outcomes_.find(session); a != adaptive_outcomes_.end())
      result.adaptive[session] = a->second;
    result.session_time_s[session] = session_time_json(session, lead_poses, spec);
  }
  if (auto s = store_.set_result(id, protocol::result_json(result).dump()); !s)
    return JobFailure{s.error()};
  if (sensors_.size() == 1) {
    if (!failure.empty()) return JobFailure{failure};
    return std::nullopt;
  }
  // Several sensors: a sensor whose fit failed is named when the job ends, as a failed sensor
  // is; the job fails only when no sensor has a fit.
  failed_fits_ = failed_fits;
  if (!any_fitted) return JobFailure{"no sensor's fit succeeded: " + failed_sensors_reason()};
  return std::nullopt;
}

}  // namespace magrig::daemon
