// The fits of a finished job and the paper's Table 5. Each session's fit, or its failure, is
// stored on its own: one failed fit leaves the other session's result.
#include <algorithm>
#include <map>

#include "calib/compensation.hpp"
#include "daemon/runner.hpp"
#include "protocol/fit_json.hpp"

namespace magrig::daemon {

std::optional<Runner::JobFailure> Runner::fit_and_report(long id, const JobSpec& spec) {
  (void)store_.set_state(id, "fitting", "");
  set_progress(
      [&](Progress& p) {
        p.state = "fitting";
        p.reason.clear();
        p.num_poses = 0;
      },
      "state");
  liveness_.busy_for(std::chrono::seconds(60));  // a fit of the job's poses is bounded
  std::map<std::string, std::vector<Observation>> calibration, validation;
  for (const auto& p : store_.poses(id)) {
    Observation o;
    o.field_nT = p.mean_nT;
    o.attitude = p.actual;
    o.num_samples = p.num_samples;
    o.spread_nT = p.spread_nT;
    o.pose = p.pose;
    (p.phase == "calibration" ? calibration : validation)[p.session].push_back(o);
  }
  nlohmann::json result;
  std::map<std::string, Calibration> fits;
  std::string failure;
  const std::optional<double> reference =
      spec.reference_field_nT ? spec.reference_field_nT : config_.site_field_nT;
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    FitOptions opt;
    opt.method = spec.method;
    opt.reference_field_nT = reference;
    // The instrument's count, so that quantisation is named as such rather than as a disturbance.
    opt.resolution_nT = magnetometer_.resolution_nT();
    // "Poorly determined" against what this table reaches, at this site.
    const auto& axes = config_.turntable.axes;
    opt.reachable = AttitudeLimits{std::min(90.0, (axes[1].max_deg - axes[1].min_deg) / 2),
                                   std::min(180.0, (axes[2].max_deg - axes[2].min_deg) / 2)};
    opt.site_inclination_deg = config_.site_inclination_deg;
    if (kind == SessionKind::with_iron && fits.count("without_iron"))
      opt.reference_field_nT =
          fits.at("without_iron").field_nT;  // the sensor alone is the reference
    auto cal = fit(calibration[session], opt);
    if (!cal) {
      result["fit_errors"][session] = {{"code", std::string(to_string(cal.error().code))},
                                       {"message", cal.error().message}};
      failure += (failure.empty() ? "" : "; ") +
                 ("fit of " + session + ": " + std::string(to_string(cal.error().code)) + ": " +
                  cal.error().message);
      continue;
    }
    fits[session] = *cal;
    result["sessions"][session] = protocol::to_json(*cal);
  }
  if (fits.count("without_iron") && fits.count("with_iron") &&
      !validation["without_iron"].empty()) {
    auto table = compare_sessions(fits.at("without_iron"), fits.at("with_iron"),
                                  validation["without_iron"], validation["with_iron"]);
    if (table) result["comparison"] = protocol::to_json(*table);
  }
  if (auto s = store_.set_result(id, result.dump()); !s) return JobFailure{s.error()};
  if (!failure.empty()) return JobFailure{failure};
  return std::nullopt;
}

}  // namespace magrig::daemon
