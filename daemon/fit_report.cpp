// The fits of a finished job and the paper's Table 5. Each session's fit, or its failure, is
// stored on its own: one failed fit leaves the other session's result.
#include <algorithm>
#include <map>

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
  opt.resolution_nT = sensor_.resolution_nT();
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

std::optional<Runner::JobFailure> Runner::fit_and_report(long id, const JobSpec& spec) {
  (void)store_.set_state(id, JobState::fitting, "");
  set_progress(
      [&](Progress& p) {
        p.state = JobState::fitting;
        p.reason.clear();
        p.num_poses = 0;
      },
      "state");
  liveness_.busy_for(std::chrono::seconds(60));  // a fit of the job's poses is bounded
  std::map<std::string, std::vector<Observation>> calibration, validation;
  std::map<std::pair<Phase, std::string>, std::string> unsteady;  // → "3, 7" (1-based)
  const auto poses = store_.poses(id);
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
  protocol::JobResult result;
  auto& fits = result.sessions;
  std::string failure;
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    FitOptions opt = fit_options(spec);
    if (kind == SessionKind::with_iron && fits.count("without_iron"))
      opt.reference_field_nT =
          fits.at("without_iron").field_nT;  // the sensor alone is the reference
    auto cal = fit(calibration[session], opt);
    if (!cal) {
      result.fit_errors[session] = {std::string(to_string(cal.error().code)), cal.error().message};
      failure += (failure.empty() ? "" : "; ") +
                 ("fit of " + session + ": " + std::string(to_string(cal.error().code)) + ": " +
                  cal.error().message);
      continue;
    }
    if (auto w = unsteady_warning(Phase::calibration, session)) cal->warnings.push_back(*w);
    fits[session] = *cal;
  }
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    if (auto a = adaptive_outcomes_.find(session); a != adaptive_outcomes_.end())
      result.adaptive[session] = a->second;
    result.session_time_s[session] = session_time_json(session, poses, spec);
  }
  if (fits.count("without_iron") && fits.count("with_iron") &&
      !validation["without_iron"].empty()) {
    auto table = compare_sessions(fits.at("without_iron"), fits.at("with_iron"),
                                  validation["without_iron"], validation["with_iron"]);
    if (table) {
      result.comparison = *table;
      for (const char* session : {"without_iron", "with_iron"})
        if (auto w = unsteady_warning(Phase::validation, session))
          result.comparison_warnings.push_back(*w);
    }
  }
  if (auto s = store_.set_result(id, protocol::result_json(result).dump()); !s)
    return JobFailure{s.error()};
  if (!failure.empty()) return JobFailure{failure};
  return std::nullopt;
}

}  // namespace magrig::daemon
