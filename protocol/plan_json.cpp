#include "protocol/plan_json.hpp"

#include "protocol/attitude_json.hpp"

namespace magrig::protocol {

nlohmann::json to_json(const ScheduleForecast& f) {
  nlohmann::json att = nlohmann::json::array();
  for (const auto& a : f.attitudes) att.push_back(attitude_json(a));
  nlohmann::json matrix = nlohmann::json::array();
  for (int r = 0; r < 3; ++r)
    matrix.push_back(
        {f.sd_per_noise.matrix(r, 0), f.sd_per_noise.matrix(r, 1), f.sd_per_noise.matrix(r, 2)});
  nlohmann::json sd = {{"offset_nT", vec_json(f.sd_per_noise.offset_nT)}, {"matrix", matrix}};
  if (f.sd_per_noise.field_nT > 0) sd["field_nT"] = f.sd_per_noise.field_nT;
  if (f.sd_per_noise.inclination_deg > 0) sd["inclination_deg"] = f.sd_per_noise.inclination_deg;
  return {{"name", f.name},
          {"poses", f.attitudes.size()},
          {"attitudes", att},
          {"sd_per_nT_noise", sd},
          {"log_det", f.log_det},
          {"travel_as_given_s", f.travel_as_given_s},
          {"travel_s", f.order.travel_s},
          {"travel_lower_bound_s", f.order.lower_bound_s},
          {"order_exact", f.order.exact},
          {"session_time_s", to_json(f.time)}};
}

nlohmann::json to_json(const SessionTime& t) {
  return {{"moves", t.moves_s},
          {"in_position", t.in_position_s},
          {"settle", t.settle_s},
          {"readings", t.readings_s},
          {"total", t.total_s()}};
}

nlohmann::json to_json(const PlanRequest& r, const SessionTiming& t) {
  const auto range = [](const AxisReach& a) { return nlohmann::json{a.min_deg, a.max_deg}; };
  return {
      {"count", r.count},
      {"criterion", std::string(to_string(r.criterion))},
      {"model", std::string(to_string(r.model))},
      {"reach",
       {{"yaw_deg", range(r.reach.yaw)},
        {"pitch_deg", range(r.reach.pitch)},
        {"roll_deg", range(r.reach.roll)}}},
      {"site", {{"inclination_deg", r.inclination_deg}, {"declination_deg", r.declination_deg}}},
      {"timing",
       {{"in_position_s", t.in_position_s},
        {"settle_s", t.settle_s},
        {"discard", t.discard},
        {"readings", t.readings},
        {"sample_rate_hz", t.sample_rate_hz}}}};
}

nlohmann::json to_json(const PlanComparison& c) {
  nlohmann::json j = {{"plan", to_json(c.plan)}, {"compare", nlohmann::json::array()}};
  for (const auto& f : c.compare) j["compare"].push_back(to_json(f));
  return j;
}

}  // namespace magrig::protocol
