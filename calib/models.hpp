#pragma once
// The residual models shared by the fits and the Cramér–Rao predictions, so that the bound is
// computed for exactly the model that is fitted. Internal to calib/.
#include <ceres/ceres.h>
#include <Eigen/Core>

#include <cmath>
#include <vector>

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

// Residual and Jacobian of one functor at θ, by automatic differentiation with Ceres' Jets
// (nothing allocated: the outlier tests and the covariance call this once per observation).
template <typename Functor, int kResiduals, int kParams>
bool evaluate(const Functor& f, const double* theta, Eigen::Matrix<double, kResiduals, 1>& residual,
              Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>& jacobian) {
  using Jet = ceres::Jet<double, kParams>;
  Jet p[kParams], r[kResiduals];
  for (int k = 0; k < kParams; ++k) p[k] = Jet(theta[k], k);
  if (!f(p, r)) return false;
  for (int i = 0; i < kResiduals; ++i) {
    residual[i] = r[i].a;
    jacobian.row(i) = r[i].v.transpose();
  }
  return residual.allFinite() && jacobian.allFinite();
}

// Many observations in one Ceres residual block, so that Ceres' cost per block is paid once per
// chunk rather than once per reading (10⁶ readings: 10³ blocks). A Cauchy loss of scale c, when
// given, is applied per observation as Ceres applies it per block, in its square-root form
// r·sqrt(ρ(s)/s) with s = |r|², ρ(s) = c²·log(1 + s/c²): the same objective Σ ρ(|r_i|²).
template <typename Functor, int kResiduals, int kParams>
class ChunkCost final : public ceres::CostFunction {
 public:
  ChunkCost(const Functor* functors, std::vector<int> index, double cauchy_scale)
      : functors_(functors), index_(std::move(index)), c2_(cauchy_scale * cauchy_scale) {
    set_num_residuals(static_cast<int>(index_.size()) * kResiduals);
    mutable_parameter_block_sizes()->push_back(kParams);
  }
  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const double* theta = parameters[0];
    for (size_t n = 0; n < index_.size(); ++n) {
      const Functor& f = functors_[index_[n]];
      double* r_out = residuals + n * kResiduals;
      if (jacobians && jacobians[0]) {
        using Jet = ceres::Jet<double, kParams>;
        Jet p[kParams], r[kResiduals];
        for (int k = 0; k < kParams; ++k) p[k] = Jet(theta[k], k);
        if (!f(p, r)) return false;
        robust(r);
        double* j_out = jacobians[0] + n * kResiduals * kParams;  // row-major
        for (int i = 0; i < kResiduals; ++i) {
          r_out[i] = r[i].a;
          for (int k = 0; k < kParams; ++k) j_out[i * kParams + k] = r[i].v[k];
        }
      } else {
        if (!f(theta, r_out)) return false;
        robust(r_out);
      }
    }
    return true;
  }

 private:
  template <typename T>
  void robust(T* r) const {
    if (c2_ <= 0) return;
    using std::log1p;
    using std::sqrt;
    T s = r[0] * r[0];
    for (int i = 1; i < kResiduals; ++i) s += r[i] * r[i];
    // ρ(s)/s → 1 − s/(2c²) as s → 0, where the quotient itself loses its digits.
    const T factor =
        s < T(1e-8 * c2_) ? T(1.0) - s / T(4 * c2_) : sqrt(T(c2_) * log1p(s / T(c2_)) / s);
    for (int i = 0; i < kResiduals; ++i) r[i] *= factor;
  }

  const Functor* functors_;
  std::vector<int> index_;
  double c2_;
};

}  // namespace magrig::model
