#pragma once
// Carrying a parameter covariance to the quantities users read (offset, W, total field) under the
// chosen magnitude convention. Shared by the fits and the Cramér–Rao predictions. Internal to
// calib/.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <functional>
#include <optional>

#include <Eigen/Dense>

#include "calib/calibration.hpp"
#include "calib/models.hpp"

namespace magrig::detail {

// The geometric result of a method in normalised units, before the magnitude convention.
struct Geometry {
  Vec3 centre;
  Mat3 w_unit;
};
using GeometryFn = std::function<std::optional<Geometry>(const Eigen::VectorXd&)>;

// [offset_nT (3), W row-major (9), field_nT] for a geometry, scale and convention.
inline Eigen::Matrix<double, 13, 1> derived(const Geometry& g, double scale,
                                            const FitOptions& opt) {
  const double field =
      opt.reference_field_nT ? *opt.reference_field_nT : scale / std::cbrt(g.w_unit.determinant());
  const Mat3 w = field * g.w_unit / scale;
  Eigen::Matrix<double, 13, 1> d;
  d.head<3>() = g.centre * scale;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) d[3 + 3 * r + c] = w(r, c);
  d[12] = field;
  return d;
}

// Delta method: the covariance of θ carried to the derived quantities by a central-difference
// Jacobian.
inline std::optional<Eigen::MatrixXd> propagate(const Eigen::MatrixXd& cov,
                                                const Eigen::VectorXd& theta,
                                                const GeometryFn& geometry, double scale,
                                                const FitOptions& opt) {
  const int p = static_cast<int>(theta.size());
  Eigen::MatrixXd jac(13, p);
  for (int j = 0; j < p; ++j) {
    const double step = 1e-6 * std::max(1.0, std::abs(theta[j]));
    Eigen::VectorXd plus = theta, minus = theta;
    plus[j] += step;
    minus[j] -= step;
    const auto gp = geometry(plus), gm = geometry(minus);
    if (!gp || !gm) return std::nullopt;
    jac.col(j) = (derived(*gp, scale, opt) - derived(*gm, scale, opt)) / (2 * step);
  }
  return Eigen::MatrixXd(jac * cov * jac.transpose());
}

// θ → geometry for the two Ceres models; nullopt where θ is not a valid ellipsoid / sensor matrix.
inline std::optional<Geometry> ellipsoid_geometry(const Eigen::VectorXd& t) {
  const Mat3 wu = model::symmetric_from(t.data() + 3);
  if (!(Eigen::SelfAdjointEigenSolver<Mat3>(wu).eigenvalues().minCoeff() > 0)) return std::nullopt;
  return Geometry{t.head<3>(), wu};
}

inline Mat3 vector_a_unit(const Eigen::VectorXd& t) {
  Mat3 a;
  a << t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8];
  return a;
}

inline std::optional<Geometry> vector_geometry(const Eigen::VectorXd& t) {
  const Mat3 a = vector_a_unit(t);
  if (!(a.determinant() > 0)) return std::nullopt;
  return Geometry{t.segment<3>(9), a.inverse()};
}

}  // namespace magrig::detail
