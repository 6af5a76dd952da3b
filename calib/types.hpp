#pragma once
// Plain data shared by the calibration core. Frames and sign conventions: docs/method.md.
#include <Eigen/Dense>
#include <optional>
#include <string>
#include <string_view>

namespace magrig {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

// Turntable attitude: yaw about the outer (vertical) axis, pitch the middle, roll the inner axis.
struct Attitude {
  double yaw_deg = 0;
  double pitch_deg = 0;
  double roll_deg = 0;
};

enum class SessionKind { without_iron, with_iron };

constexpr std::string_view to_string(SessionKind s) {
  switch (s) {
    case SessionKind::without_iron:
      return "without_iron";
    case SessionKind::with_iron:
      return "with_iron";
  }
  return "?";
}

inline std::optional<SessionKind> parse_session(std::string_view s) {
  if (s == "without_iron") return SessionKind::without_iron;
  if (s == "with_iron") return SessionKind::with_iron;
  return std::nullopt;
}

// One field measurement at one pose: a single reading or the mean of several.
// (The two ints last: 80 bytes rather than 88, at 10⁶ readings 8 MB.)
struct Observation {
  Vec3 field_nT = Vec3::Zero();
  std::optional<Attitude> attitude;  // encoder attitude, when known
  std::optional<double> spread_nT;   // per-axis sd of those readings, when measured
  int num_samples = 1;               // readings averaged into field_nT
  int pose = -1;                     // pose index in its schedule, -1 if unknown
};

}  // namespace magrig
