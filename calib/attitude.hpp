#pragma once
// The attitude convention (docs/method.md, pinned by tests/attitude_test.cpp):
// lab frame x north, y east, z down; the field in the sensor frame is
//   h_sensor = R1(roll) · R2(pitch) · R3(yaw) · m_lab
// with R1, R2, R3 the frame-rotation (direction-cosine) matrices about x, y, z.
#include "calib/types.hpp"

namespace magrig {

Mat3 frame_rotation_x(double angle_deg);  // R1
Mat3 frame_rotation_y(double angle_deg);  // R2
Mat3 frame_rotation_z(double angle_deg);  // R3

// The matrix taking lab-frame vectors into the sensor frame at this attitude.
Mat3 sensor_from_lab(const Attitude& attitude);

// Lab-frame field vector from total field, inclination (positive down) and declination (east of
// the turntable's yaw zero).
Vec3 field_vector_lab(double total_nT, double inclination_deg, double declination_deg);
double inclination_deg(const Vec3& field_lab);
double declination_deg(const Vec3& field_lab);

// The seed paper's eq. (1): a total-field reading `a` at horizontal angle phi and tilt theta is
// decomposed into F = a·(cos θ sin φ, cos θ cos φ, sin θ). This is a direction the paper assigns,
// not the field's direction in the sensor frame (docs/method.md explains the difference).
Vec3 paper_eq1_vector(double phi_deg, double theta_deg, double total_nT);

// Small-angle-free extraction of z-y-x angles (yaw, pitch, roll) from a rotation built as
// R1(roll)·R2(pitch)·R3(yaw).
Attitude attitude_from_rotation(const Mat3& rotation);

}  // namespace magrig
