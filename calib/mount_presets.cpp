#include "calib/mount_presets.hpp"

#include "calib/attitude.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

namespace magrig {
namespace {

constexpr double kDeg = std::numbers::pi / 180;

// The entries both firmwares share keep their numbers (0–40; MAVLink's MAV_SENSOR_ORIENTATION
// too); from 41 they differ.
constexpr std::array<MountPreset, 48> kPresets = {{
    {"NONE", 0, 0, 0, 0, 0},
    {"YAW_45", 1, 1, 0, 0, 45},
    {"YAW_90", 2, 2, 0, 0, 90},
    {"YAW_135", 3, 3, 0, 0, 135},
    {"YAW_180", 4, 4, 0, 0, 180},
    {"YAW_225", 5, 5, 0, 0, 225},
    {"YAW_270", 6, 6, 0, 0, 270},
    {"YAW_315", 7, 7, 0, 0, 315},
    {"ROLL_180", 8, 8, 180, 0, 0},
    {"ROLL_180_YAW_45", 9, 9, 180, 0, 45},
    {"ROLL_180_YAW_90", 10, 10, 180, 0, 90},
    {"ROLL_180_YAW_135", 11, 11, 180, 0, 135},
    {"PITCH_180", 12, 12, 0, 180, 0},
    {"ROLL_180_YAW_225", 13, 13, 180, 0, 225},
    {"ROLL_180_YAW_270", 14, 14, 180, 0, 270},
    {"ROLL_180_YAW_315", 15, 15, 180, 0, 315},
    {"ROLL_90", 16, 16, 90, 0, 0},
    {"ROLL_90_YAW_45", 17, 17, 90, 0, 45},
    {"ROLL_90_YAW_90", 18, 18, 90, 0, 90},
    {"ROLL_90_YAW_135", 19, 19, 90, 0, 135},
    {"ROLL_270", 20, 20, 270, 0, 0},
    {"ROLL_270_YAW_45", 21, 21, 270, 0, 45},
    {"ROLL_270_YAW_90", 22, 22, 270, 0, 90},
    {"ROLL_270_YAW_135", 23, 23, 270, 0, 135},
    {"PITCH_90", 24, 24, 0, 90, 0},
    {"PITCH_270", 25, 25, 0, 270, 0},
    {"PITCH_180_YAW_90", 26, 26, 0, 180, 90},
    {"PITCH_180_YAW_270", 27, 27, 0, 180, 270},
    {"ROLL_90_PITCH_90", 28, 28, 90, 90, 0},
    {"ROLL_180_PITCH_90", 29, 29, 180, 90, 0},
    {"ROLL_270_PITCH_90", 30, 30, 270, 90, 0},
    {"ROLL_90_PITCH_180", 31, 31, 90, 180, 0},
    {"ROLL_270_PITCH_180", 32, 32, 270, 180, 0},
    {"ROLL_90_PITCH_270", 33, 33, 90, 270, 0},
    {"ROLL_180_PITCH_270", 34, 34, 180, 270, 0},
    {"ROLL_270_PITCH_270", 35, 35, 270, 270, 0},
    {"ROLL_90_PITCH_180_YAW_90", 36, 36, 90, 180, 90},
    {"ROLL_90_YAW_270", 37, 37, 90, 0, 270},
    {"PITCH_315", 39, 39, 0, 315, 0},
    {"ROLL_90_PITCH_315", 40, 40, 90, 315, 0},
    {"PITCH_7", 41, -1, 0, 7, 0},
    {"ROLL_270_YAW_180", -1, 41, 270, 0, 180},
    {"ROLL_270_YAW_270", -1, 42, 270, 0, 270},
    {"PITCH_90_YAW_180", -1, 43, 0, 90, 180},
    {"PITCH_9_YAW_180", -1, 44, 0, 9, 180},
    {"PITCH_45", -1, 45, 0, 45, 0},
    {"ROLL_270_YAW_225", -1, 46, 270, 0, 225},
    {"ROLL_270_YAW_315", -1, 47, 270, 0, 315},
}};

}  // namespace

std::span<const MountPreset> mount_presets() {
  return kPresets;
}

Mat3 preset_rotation(const MountPreset& p) {
  // Vector rotations: calib/attitude's frame rotations transposed (Rz(90°) takes x to y).
  return (frame_rotation_x(p.roll_deg) * frame_rotation_y(p.pitch_deg) *
          frame_rotation_z(p.yaw_deg))
      .transpose();
}

double rotation_angle_deg(const Mat3& a, const Mat3& b) {
  // The relative rotation's angle from its trace, clamped against rounding.
  const double c = std::clamp(((a.transpose() * b).trace() - 1) / 2, -1.0, 1.0);
  return std::acos(c) / kDeg;
}

ZyxAngles zyx_angles_deg(const Mat3& r) {
  ZyxAngles out;
  out.pitch_deg = std::asin(std::clamp(-r(2, 0), -1.0, 1.0)) / kDeg;
  if (std::abs(r(2, 0)) < 1 - 1e-12) {
    out.roll_deg = std::atan2(r(2, 1), r(2, 2)) / kDeg;
    out.yaw_deg = std::atan2(r(1, 0), r(0, 0)) / kDeg;
  } else {  // pitch ±90°: only roll ∓ yaw is determined; the roll is taken as 0
    out.roll_deg = 0;
    out.yaw_deg = std::atan2(-r(0, 1), r(1, 1)) / kDeg;
  }
  if (out.yaw_deg < 0) out.yaw_deg += 360;
  if (out.yaw_deg >= 360) out.yaw_deg -= 360;
  if (out.roll_deg <= -180) out.roll_deg += 360;
  return out;
}

std::optional<NearestPreset> nearest_preset(const Mat3& r, Autopilot firmware) {
  if (!r.allFinite() || r.determinant() < 0 ||
      (r.transpose() * r - Mat3::Identity()).cwiseAbs().maxCoeff() > 1e-6)
    return std::nullopt;
  std::optional<NearestPreset> best;
  for (const auto& p : kPresets) {
    if ((firmware == Autopilot::ardupilot ? p.ardupilot : p.px4) < 0) continue;
    const double angle = rotation_angle_deg(preset_rotation(p), r);
    if (!best || angle < best->angle_deg) best = NearestPreset{&p, angle};
  }
  return best;
}

}  // namespace magrig
