#include "calib/schedule_forecast.hpp"

#include <algorithm>
#include <cmath>

#include "calib/attitude.hpp"
#include "calib/pose_planning.hpp"

namespace magrig {
namespace {

bool within(const Attitude& a, const RigReach& r) {
  const auto in = [](double v, const AxisReach& x) { return v >= x.min_deg && v <= x.max_deg; };
  return in(a.yaw_deg, r.yaw) && in(a.pitch_deg, r.pitch) && in(a.roll_deg, r.roll);
}

}  // namespace

ScheduleForecast forecast_schedule(std::string name, const Plan& e, const RigMotion& motion,
                                   const SessionTiming& timing, const Attitude& start) {
  ScheduleForecast f;
  f.name = std::move(name);
  f.sd_per_noise = e.sd_per_noise;
  f.log_det = e.log_det;
  const auto& att = e.attitudes;
  std::vector<int> given(att.size());
  for (size_t i = 0; i < att.size(); ++i) given[i] = static_cast<int>(i);
  f.travel_as_given_s = travel_s(att, given, motion, start);
  f.order = order_attitudes(att, motion, start);
  for (int i : f.order.order) f.attitudes.push_back(att[static_cast<size_t>(i)]);
  f.time = predict_session_time(att, f.order.order, motion, timing, start);
  return f;
}

Result<PlanComparison> plan_and_compare(const PlanRequest& req, const RigMotion& motion,
                                        const SessionTiming& timing, const Attitude& start) {
  auto plan = plan_attitudes(req);
  if (!plan) return plan.error();
  keep_yaw_within(plan->attitudes, req.reach.yaw);
  PlanComparison out;
  out.plan = forecast_schedule("plan " + std::to_string(req.count) + " (" +
                                   std::string(to_string(req.criterion)) + ", " +
                                   std::string(to_string(req.model)) + ")",
                               *plan, motion, timing, start);
  const auto reach_of = [](const AxisReach& r) {
    return std::min(std::abs(r.min_deg), std::abs(r.max_deg));
  };
  const AttitudeLimits limits{reach_of(req.reach.pitch), reach_of(req.reach.roll)};
  const Vec3 u = field_vector_lab(1, req.inclination_deg, req.declination_deg);
  auto generated = spread_attitudes(req.count, limits, u, 1);
  auto paper = paper_18_attitudes();
  for (auto* set : {&generated, &paper}) keep_yaw_within(*set, req.reach.yaw);
  const std::pair<std::string, std::vector<Attitude>*> others[] = {
      {"generated " + std::to_string(req.count), &generated}, {"paper-18", &paper}};
  for (const auto& [name, set] : others) {
    // A schedule the table cannot reach (paper-18 on a two-axis table) is not compared.
    if (!std::all_of(set->begin(), set->end(),
                     [&](const Attitude& a) { return within(a, req.reach); }))
      continue;
    if (auto e = evaluate_attitudes(*set, req))
      out.compare.push_back(forecast_schedule(name, *e, motion, timing, start));
  }
  return out;
}

}  // namespace magrig
