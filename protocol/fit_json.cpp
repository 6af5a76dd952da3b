#include "protocol/fit_json.hpp"

#include "calib/mount_presets.hpp"
#include "protocol/attitude_json.hpp"

#include <algorithm>
#include <cmath>

namespace magrig::protocol {
namespace {

nlohmann::json rows(const Mat3& m) {
  auto out = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) out.push_back(nlohmann::json::array({m(r, 0), m(r, 1), m(r, 2)}));
  return out;
}

// The sensor's mounting on the table: its rotation both ways, its sd, and the firmware presets
// nearest it with the angle left (docs/calibration-export.md).
nlohmann::json mount_json(const VectorSolution& v) {
  const Mat3 body_from_sensor = v.mount_rotation.transpose();
  const ZyxAngles a = zyx_angles_deg(body_from_sensor);
  nlohmann::json j{{"matrix", rows(v.mount_rotation)},
                   {"rotation_deg", nlohmann::json::array({a.yaw_deg, a.pitch_deg, a.roll_deg})},
                   {"sd_deg", vec_json(v.mount_sd_deg)}};
  for (const auto& [key, fw] :
       {std::pair{"ardupilot", Autopilot::ardupilot}, std::pair{"px4", Autopilot::px4}})
    if (const auto n = nearest_preset(body_from_sensor, fw))
      j["nearest"][key] = {
          {"name", "ROTATION_" + std::string(n->preset->name)},
          {"value", fw == Autopilot::ardupilot ? n->preset->ardupilot : n->preset->px4},
          {"angle_left_deg", n->angle_deg}};
  return j;
}

}  // namespace

nlohmann::json to_json(const Calibration& c) {
  nlohmann::json j;
  j["method"] = std::string(to_string(c.method));
  j["poses"] = c.num_poses;
  j["samples"] = c.num_samples;
  j["offset_nT"] = vec_json(c.offset_nT);
  j["matrix"] = rows(c.matrix);
  j["field_nT"] = c.field_nT;
  j["field_convention"] = std::string(to_string(c.field_convention));
  j["residual_rms_nT"] = c.residual_rms_nT;
  j["residual_max_nT"] = c.residual_max_nT;
  j["residuals_nT"] = c.residuals_nT;
  j["noise_nT"] = c.noise_nT;
  j["noise_source"] = c.noise_source;
  nlohmann::json sd;
  sd["available"] = c.sd.available;
  if (c.sd.available) {
    sd["offset_nT"] = vec_json(c.sd.offset_nT);
    sd["matrix"] = rows(c.sd.matrix);
    sd["field_nT"] = c.sd.field_nT;
    if (c.vector) sd["inclination_deg"] = c.sd.inclination_deg;
  }
  j["sd"] = sd;
  j["rejected"] = c.rejected;
  auto warnings = nlohmann::json::array();
  for (const auto& w : c.warnings) warnings.push_back({{"code", w.code}, {"message", w.message}});
  j["warnings"] = warnings;
  const FitSummary& s = c.summary;
  j["summary"] = {{"termination", s.termination},
                  {"iterations", s.iterations},
                  {"initial_rms_nT", s.initial_rms_nT},
                  {"final_rms_nT", s.final_rms_nT},
                  {"time_s", s.time_s},
                  {"inliers", s.num_inliers},
                  {"outliers", s.num_outliers},
                  {"usable", s.usable},
                  {"reasons", s.reasons}};
  if (!c.model_choice.empty()) j["model_choice"] = c.model_choice;
  if (c.vector) {
    j["misalignment_deg"] = vec_json(c.vector->misalignment_deg);
    j["field_vector_nT"] = vec_json(c.vector->field_vector_nT);
    j["inclination_deg"] = c.vector->inclination_deg;
    j["declination_deg"] = c.vector->declination_deg;
    j["sensor_matrix"] = rows(c.vector->sensor_matrix);
    j["mount"] = mount_json(*c.vector);
  }
  return j;
}

nlohmann::json to_json(const SessionComparison& s) {
  nlohmann::json j;
  auto table = nlohmann::json::array();
  for (const auto& r : s.rows) {
    nlohmann::json row;
    if (r.pose >= 0) row["pose"] = r.pose;
    if (r.attitude) row["attitude_deg"] = attitude_json(*r.attitude);
    row["without_iron_total_nT"] = r.without_iron_total_nT;
    row["with_iron_total_nT"] = r.with_iron_total_nT;
    row["error_before_nT"] = r.error_before_nT;
    row["without_iron_corrected_nT"] = r.without_iron_corrected_nT;
    row["with_iron_corrected_nT"] = r.with_iron_corrected_nT;
    row["error_after_nT"] = r.error_after_nT;
    table.push_back(row);
  }
  j["rows"] = table;
  j["max_abs_error_before_nT"] = s.max_abs_error_before_nT;
  j["rms_error_before_nT"] = s.rms_error_before_nT;
  j["max_abs_error_after_nT"] = s.max_abs_error_after_nT;
  j["rms_error_after_nT"] = s.rms_error_after_nT;
  if (s.field_deviation_nT) j["field_deviation_nT"] = *s.field_deviation_nT;
  return j;
}

nlohmann::json fit_reply_json(const Calibration& c, std::size_t max_residuals) {
  nlohmann::json j = to_json(c);
  const std::size_t n = c.residuals_nT.size();
  if (n <= max_residuals) return j;
  j.erase("residuals_nT");
  std::vector<double> abs(n);
  double sum_sq = 0;
  for (std::size_t i = 0; i < n; ++i) {
    abs[i] = std::abs(c.residuals_nT[i]);
    sum_sq += c.residuals_nT[i] * c.residuals_nT[i];
  }
  auto quantile = [&](double q) {  // the smallest |r| with at least q of them at or below it
    auto at = abs.begin() + static_cast<std::ptrdiff_t>(std::ceil(q * n) - 1);
    std::nth_element(abs.begin(), at, abs.end());
    return *at;
  };
  j["residuals_summary_nT"] = {{"count", n},
                               {"rms", std::sqrt(sum_sq / n)},
                               {"p50", quantile(0.50)},
                               {"p90", quantile(0.90)},
                               {"p99", quantile(0.99)},
                               {"max", *std::max_element(abs.begin(), abs.end())}};
  return j;
}

}  // namespace magrig::protocol
