#pragma once
// The mounting rotations autopilots store as a preset number (ArduPilot's COMPASS_ORIENT*,
// PX4's CAL_MAGn_ROT), and which of them lies nearest a measured mounting — with the angle left
// between the two, so a sensor mounted 30° off is reported as 30°, never snapped to a preset.
//
// The firmware convention: a preset rotates the sensor's vectors into the vehicle's (board)
// frame, v_body = R · v_sensor, with R = Rz(yaw) · Ry(pitch) · Rx(roll) built from vector
// rotations (right-handed, x forward, y right, z down): ArduPilot's Vector3::rotate() and PX4's
// get_rot_matrix() for the same entry give the same vector.
#include <optional>
#include <span>
#include <string_view>

#include "calib/types.hpp"

namespace magrig {

enum class Autopilot { ardupilot, px4 };

struct MountPreset {
  std::string_view name;  // ArduPilot's and PX4's ROTATION_* name
  int ardupilot = -1;     // COMPASS_ORIENT value, −1 when ArduPilot has no such entry
  int px4 = -1;           // CAL_MAGn_ROT value, −1 when PX4 has no such entry
  double roll_deg = 0, pitch_deg = 0, yaw_deg = 0;
};

// Every preset of either firmware with a rotation stated by its three angles (ROTATION_ROLL_90_
// PITCH_68_YAW_293, which ArduPilot defines by a matrix of its own and PX4 by whole degrees, is
// left out: a mounting near it is named by the nearest of the rest, with the angle left).
std::span<const MountPreset> mount_presets();

// v_body = R · v_sensor for the preset.
Mat3 preset_rotation(const MountPreset& preset);

// The angle of the rotation taking `a` to `b` (both rotations), degrees in [0, 180].
double rotation_angle_deg(const Mat3& a, const Mat3& b);

// Z-Y-X angles (roll, pitch, yaw) of a rotation built as Rz(yaw)·Ry(pitch)·Rx(roll), in degrees;
// yaw in [0, 360), pitch in [−90, 90], roll in (−180, 180].
struct ZyxAngles {
  double roll_deg = 0, pitch_deg = 0, yaw_deg = 0;
};
ZyxAngles zyx_angles_deg(const Mat3& body_from_sensor);

struct NearestPreset {
  const MountPreset* preset = nullptr;
  double angle_deg = 0;  // between the preset and the rotation given
};
// The firmware's preset nearest the mounting `body_from_sensor` (a rotation), with the angle
// left; of two presets that are the same rotation under two names (ROLL_180_YAW_90 and
// PITCH_180_YAW_270 in both firmwares, and four more pairs: tests/mount_presets_test.cpp), the
// lower number. std::nullopt when the matrix is not a
// rotation (det −1 or far from orthonormal).
std::optional<NearestPreset> nearest_preset(const Mat3& body_from_sensor, Autopilot firmware);

}  // namespace magrig
