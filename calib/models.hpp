#pragma once
// The residual models shared by the fits and the Cramér–Rao predictions, so that the bound is
// computed for exactly the model that is fitted. Internal to calib/.
#include <ceres/ceres.h>
#include <Eigen/Core>

#include <cmath>

#include "calib/types.hpp"

namespace magrig::model {

// Ellipsoid parameters θ = [b(3), w00, w11, w22, w01, w02, w12] in normalised units
// (nT / scale): |W_unit (h − b)| = 1 on the noise-free surface.
inline constexpr int kEllipsoidParams = 9;

template <typename T>
Eigen::Matrix<T, 3, 3> symmetric_from(const T* w) {
  Eigen::Matrix<T, 3, 3> m;
  m << w[0], w[3], w[4], w[3], w[1], w[5], w[4], w[5], w[2];
  return m;
}

// Sampson distance of one point from the ellipsoid: the first-order distance along the surface
// normal, so that with isotropic noise its variance is the per-axis noise variance (the
// maximum-likelihood residual for points on an implicit surface).
struct EllipsoidResidual {
  Vec3 h;         // normalised measurement
  double weight;  // sqrt(readings averaged)
  template <typename T>
  bool operator()(const T* p, T* r) const {
    const Eigen::Matrix<T, 3, 3> w = symmetric_from(p + 3);
    const Eigen::Matrix<T, 3, 1> d = h.cast<T>() - Eigen::Matrix<T, 3, 1>(p[0], p[1], p[2]);
    const Eigen::Matrix<T, 3, 1> u = w * d;
    const T nu = u.norm();
    const Eigen::Matrix<T, 3, 1> gradient = w * u / nu;
    r[0] = T(weight) * (nu - T(1)) / gradient.norm();
    return true;
  }
};

// The restricted ellipsoids: θ of kParams (4: b and one scale, the sphere; 6: b and a scale per
// axis; 9: the symmetric W) as the nine parameters above.
template <int kParams, typename T>
void expand_ellipsoid(const T* p, T* q) {
  static_assert(kParams == 4 || kParams == 6 || kParams == kEllipsoidParams);
  for (int k = 0; k < 3; ++k) q[k] = p[k];
  for (int k = 3; k < 6; ++k) q[k] = kParams == 4 ? p[3] : p[k];
  for (int k = 6; k < 9; ++k) q[k] = kParams == kEllipsoidParams ? p[k] : T(0);
}

template <int kParams>
struct ShapedEllipsoidResidual {
  EllipsoidResidual full;
  template <typename T>
  bool operator()(const T* p, T* r) const {
    T q[kEllipsoidParams];
    expand_ellipsoid<kParams>(p, q);
    return full(q, r);
  }
};

// Vector parameters θ = [A_unit (9, row-major), b (3), inclination_rad, declination_rad]:
// h = A_unit · R(attitude) · u(I, D) + b, with u a unit vector, all normalised.
inline constexpr int kVectorParams = 14;

template <typename T>
Eigen::Matrix<T, 3, 1> unit_field(const T& inclination, const T& declination) {
  using std::cos;
  using std::sin;
  return {cos(inclination) * cos(declination), cos(inclination) * sin(declination),
          sin(inclination)};
}

struct VectorResidual {
  Vec3 h;
  Mat3 sensor_from_lab;
  double weight;
  template <typename T>
  bool operator()(const T* p, T* r) const {
    Eigen::Matrix<T, 3, 3> a;
    a << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
    const Eigen::Matrix<T, 3, 1> predicted =
        a * (sensor_from_lab.cast<T>() * unit_field(p[12], p[13])) +
        Eigen::Matrix<T, 3, 1>(p[9], p[10], p[11]);
    for (int k = 0; k < 3; ++k) r[k] = T(weight) * (predicted[k] - T(h[k]));
    return true;
  }
};

// Residual and Jacobian of one functor at θ, by Ceres' automatic differentiation.
template <typename Functor, int kResiduals, int kParams>
bool evaluate(const Functor& f, const double* theta, Eigen::Matrix<double, kResiduals, 1>& residual,
              Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>& jacobian) {
  ceres::AutoDiffCostFunction<Functor, kResiduals, kParams> cost(new Functor(f));
  residual.setZero();
  jacobian.setZero();
  double* jacobians[] = {jacobian.data()};
  const double* params[] = {theta};
  return cost.Evaluate(params, residual.data(), jacobians);
}

}  // namespace magrig::model
