#include "calib/adaptive_design.hpp"

#include <algorithm>
#include <cmath>

namespace magrig {

AdaptiveDecision adaptive_decision(std::span<const Observation> obs, const FitOptions& options,
                                   const PlanRequest& planning, const StopRule& stop) {
  AdaptiveDecision d;
  const auto cal = fit(obs, options);
  if (cal && cal->sd.available && cal->noise_nT > 0) {
    // Stopping on a noise estimate from few degrees of freedom would stop early exactly when
    // chance made it small. The readings' spread within poses is the instrument's noise, from
    // many more: the sd is scaled to the larger of the two, so a lucky residual cannot end the
    // session (docs/method.md).
    double sum = 0;
    int dof = 0;
    for (const auto& o : obs)
      if (o.spread_nT && o.num_samples > 1) {
        sum += *o.spread_nT * *o.spread_nT * (o.num_samples - 1);
        dof += o.num_samples - 1;
      }
    const double spread = dof > 0 ? std::sqrt(sum / dof) : 0;
    d.noise_nT = std::max(cal->noise_nT, spread);
    d.offset_sd_nT = cal->sd.offset_nT * (d.noise_nT / cal->noise_nT);
  } else {
    d.fit_note = cal ? std::string("the fit has no covariance")
                     : std::string(to_string(cal.error().code)) + ": " + cal.error().message;
  }
  if (d.offset_sd_nT && d.offset_sd_nT->maxCoeff() <= stop.offset_sd_nT) {
    d.reason = "target_met";
    return d;
  }
  if (static_cast<int>(obs.size()) >= stop.max_poses) {
    d.reason = "max_poses";
    return d;
  }
  std::vector<Attitude> measured;
  for (const auto& o : obs)
    if (o.attitude) measured.push_back(*o.attitude);
  PlanRequest req = planning;
  req.criterion = PlanCriterion::offset;
  auto next = next_attitude(measured, req);
  if (!next) {
    d.reason = "no_attitude";
    d.fit_note = next.error().message;
    return d;
  }
  std::vector<Attitude> one{*next};
  keep_yaw_within(one, req.reach.yaw);
  d.next = one[0];
  d.reason = "continuing";
  return d;
}

}  // namespace magrig
