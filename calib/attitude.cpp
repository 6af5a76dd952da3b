#include "calib/attitude.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace magrig {
namespace {
constexpr double kDegToRad = std::numbers::pi / 180.0;
constexpr double kRadToDeg = 180.0 / std::numbers::pi;
}  // namespace

Mat3 frame_rotation_x(double angle_deg) {
  const double c = std::cos(angle_deg * kDegToRad), s = std::sin(angle_deg * kDegToRad);
  Mat3 r;
  r << 1, 0, 0, 0, c, s, 0, -s, c;
  return r;
}

Mat3 frame_rotation_y(double angle_deg) {
  const double c = std::cos(angle_deg * kDegToRad), s = std::sin(angle_deg * kDegToRad);
  Mat3 r;
  r << c, 0, -s, 0, 1, 0, s, 0, c;
  return r;
}

Mat3 frame_rotation_z(double angle_deg) {
  const double c = std::cos(angle_deg * kDegToRad), s = std::sin(angle_deg * kDegToRad);
  Mat3 r;
  r << c, s, 0, -s, c, 0, 0, 0, 1;
  return r;
}

Mat3 sensor_from_lab(const Attitude& a) {
  return frame_rotation_x(a.roll_deg) * frame_rotation_y(a.pitch_deg) * frame_rotation_z(a.yaw_deg);
}

Vec3 field_vector_lab(double total_nT, double inclination, double declination) {
  const double i = inclination * kDegToRad, d = declination * kDegToRad;
  return total_nT * Vec3(std::cos(i) * std::cos(d), std::cos(i) * std::sin(d), std::sin(i));
}

double inclination_deg(const Vec3& m) {
  return std::atan2(m.z(), m.head<2>().norm()) * kRadToDeg;
}
double declination_deg(const Vec3& m) {
  return std::atan2(m.y(), m.x()) * kRadToDeg;
}

Vec3 paper_eq1_vector(double phi_deg, double theta_deg, double total_nT) {
  const double p = phi_deg * kDegToRad, t = theta_deg * kDegToRad;
  return total_nT * Vec3(std::cos(t) * std::sin(p), std::cos(t) * std::cos(p), std::sin(t));
}

Attitude attitude_from_rotation(const Mat3& r) {
  // R1(φ)R2(θ)R3(ψ): r(0,2) = -sin θ, r(0,1)/r(0,0) = tan ψ, r(1,2)/r(2,2) = tan φ.
  Attitude a;
  a.pitch_deg = std::asin(std::clamp(-r(0, 2), -1.0, 1.0)) * kRadToDeg;
  a.yaw_deg = std::atan2(r(0, 1), r(0, 0)) * kRadToDeg;
  a.roll_deg = std::atan2(r(1, 2), r(2, 2)) * kRadToDeg;
  return a;
}

}  // namespace magrig
