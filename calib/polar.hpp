#pragma once
// The polar decomposition of a calibration matrix, for firmware that holds only a symmetric one.
#include <optional>

#include "calib/types.hpp"

namespace magrig {

// W = rotation · symmetric, with rotation proper orthogonal and symmetric positive definite.
// ArduPilot and PX4 store a symmetric matrix: symmetric·(raw − b) has the same magnitude as
// W·(raw − b) and differs from it by the rotation. An ellipsoid fit determines W only up to
// such a rotation (its W is symmetric already, rotation_deg ≈ 0); a vector fit's rotation is
// the sensor's misalignment against the turntable, which the symmetric form drops.
struct PolarDecomposition {
  Mat3 rotation = Mat3::Identity();
  Mat3 symmetric = Mat3::Identity();
  double rotation_deg = 0;  // the rotation's angle
};

// std::nullopt when det W ≤ 0 (a reflection or a singular matrix has no such form).
std::optional<PolarDecomposition> polar_decomposition(const Mat3& w);

}  // namespace magrig
