#include "protocol/attitude_json.hpp"

#include <cmath>

namespace magrig::protocol {

nlohmann::json vec_json(const Vec3& v) {
  return nlohmann::json::array({v.x(), v.y(), v.z()});
}

nlohmann::json attitude_json(const Attitude& a) {
  return {a.yaw_deg, a.pitch_deg, a.roll_deg};
}

Result<Attitude, std::string> parse_attitude(const nlohmann::json& j, const std::string& at) {
  static constexpr const char* kForms =
      "must be [yaw, pitch, roll] in degrees or {yaw_deg, pitch_deg, roll_deg}";
  Attitude a;
  double* angle[3] = {&a.yaw_deg, &a.pitch_deg, &a.roll_deg};
  if (j.is_array()) {
    if (j.size() != 3) return at + ": " + kForms + " (a list of " + std::to_string(j.size()) + ")";
    for (int k = 0; k < 3; ++k) {
      if (!j[k].is_number() || !std::isfinite(j[k].get<double>()))
        return at + "[" + std::to_string(k) + "]: must be a number";
      *angle[k] = j[k].get<double>();
    }
    return a;
  }
  if (!j.is_object()) return at + ": " + kForms;
  static constexpr const char* kKeys[3] = {"yaw_deg", "pitch_deg", "roll_deg"};
  for (auto it = j.begin(); it != j.end(); ++it) {
    int k = 0;
    while (k < 3 && it.key() != kKeys[k]) ++k;
    if (k == 3) return at + "." + it.key() + ": unknown key (" + kForms + ")";
    if (!it->is_number() || !std::isfinite(it->get<double>()))
      return at + "." + it.key() + ": must be a number";
    *angle[k] = it->get<double>();  // an absent angle stays 0
  }
  return a;
}

}  // namespace magrig::protocol
