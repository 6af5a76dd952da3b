#pragma once
// The independent oracle the fit tests compare with: maximum-likelihood fits written here
// (Gauss–Newton with central differences, no Ceres, no calib/ model code), started near the
// truth so that they only have to find the optimum there.
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <vector>

#include "calib/attitude.hpp"
#include "calib/types.hpp"

namespace magrig::testing {

inline Mat3 sym(const Eigen::VectorXd& p, int at) {
  Mat3 w;
  w << p[at], p[at + 3], p[at + 4], p[at + 3], p[at + 1], p[at + 5], p[at + 4], p[at + 5],
      p[at + 2];
  return w;
}

// The Jacobian of `residuals` at θ by central differences (and the residuals there).
template <typename Residuals>
Eigen::MatrixXd numerical_jacobian(const Eigen::VectorXd& theta, const Residuals& residuals,
                                   Eigen::VectorXd* r) {
  *r = residuals(theta);
  Eigen::MatrixXd j(r->size(), theta.size());
  for (int k = 0; k < theta.size(); ++k) {
    const double h = 1e-6 * std::max(1.0, std::abs(theta[k]));
    Eigen::VectorXd up = theta, down = theta;
    up[k] += h;
    down[k] -= h;
    j.col(k) = (residuals(up) - residuals(down)) / (2 * h);
  }
  return j;
}

// Minimises Σ r(θ)ᵀr(θ) by Gauss–Newton with central differences, from `start` (the truth:
// the oracle only has to find the optimum near it).
template <typename Residuals>
Eigen::VectorXd gauss_newton(Eigen::VectorXd theta, const Residuals& residuals) {
  for (int it = 0; it < 30; ++it) {
    Eigen::VectorXd r;
    const Eigen::MatrixXd j = numerical_jacobian(theta, residuals, &r);
    const Eigen::VectorXd step = (j.transpose() * j).ldlt().solve(-j.transpose() * r);
    theta += step;
    if (step.norm() < 1e-12 * (1 + theta.norm())) break;
  }
  return theta;
}

// Ellipsoid oracle: θ = [b, W (6)], the magnitude F given; residual of pose i is its first-order
// orthogonal distance to the surface |W(h − b)| = F, times sqrt(readings).
struct EllipsoidOracle {
  Vec3 offset;
  Mat3 w;
  double field;
  double corrected_total_nT(const Vec3& h) const { return (w * (h - offset)).norm(); }
  double validation_error(const Vec3& h, const Attitude&) const {
    return corrected_total_nT(h) - field;
  }
};

// The ellipsoid oracle from a sensor's true matrix A and offset b (W = (A Aᵀ)^(-1/2) on the
// truth's own ellipsoid). With `jacobian`, also the residuals and their Jacobian at the optimum.
inline EllipsoidOracle fit_ellipsoid_oracle(const std::vector<Observation>& obs,
                                            const Mat3& sensor_matrix, const Vec3& offset_nT,
                                            double field, Eigen::MatrixXd* jacobian = nullptr,
                                            Eigen::VectorXd* residual = nullptr) {
  // Start on the truth's own ellipsoid: W = (A Aᵀ)^(-1/2).
  Eigen::SelfAdjointEigenSolver<Mat3> e(sensor_matrix * sensor_matrix.transpose());
  const Mat3 w_true = e.eigenvectors() * e.eigenvalues().cwiseSqrt().cwiseInverse().asDiagonal() *
                      e.eigenvectors().transpose();
  Eigen::VectorXd theta(9);
  theta.head<3>() = offset_nT;
  theta.segment<6>(3) << w_true(0, 0), w_true(1, 1), w_true(2, 2), w_true(0, 1), w_true(0, 2),
      w_true(1, 2);
  const auto residuals = [&](const Eigen::VectorXd& p) {
    const Vec3 b = p.head<3>();
    const Mat3 w = sym(p, 3);
    Eigen::VectorXd r(obs.size());
    for (size_t i = 0; i < obs.size(); ++i) {
      const Vec3 u = w * (obs[i].field_nT - b);
      const Vec3 gradient = w.transpose() * u / u.norm();
      r[static_cast<long>(i)] =
          std::sqrt(double(obs[i].num_samples)) * (u.norm() - field) / gradient.norm();
    }
    return r;
  };
  const Eigen::VectorXd p = gauss_newton(theta, residuals);
  if (jacobian) *jacobian = numerical_jacobian(p, residuals, residual);
  return {p.head<3>(), sym(p, 3), field};
}

// Vector oracle: θ = [A (9, row-major), b, inclination, declination], F given, started from the
// truth A, b and m; h = A·R(attitude)·u·F + b, residual the 3-vector times sqrt(readings).
// (R(attitude) is calib/attitude.hpp's: the convention of the attitudes, not the model.)
struct VectorOracle {
  Mat3 a;
  Vec3 offset, field_vector;
  double validation_error(const Vec3& h, const Attitude& att) const {
    return (a.inverse() * (h - offset) - sensor_from_lab(att) * field_vector).norm();
  }
};
inline VectorOracle fit_vector_oracle(const std::vector<Observation>& obs,
                                      const Mat3& sensor_matrix, const Vec3& offset_nT,
                                      const Vec3& m, Eigen::MatrixXd* jacobian = nullptr,
                                      Eigen::VectorXd* residual = nullptr) {
  Eigen::VectorXd theta(14);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) theta[3 * r + c] = sensor_matrix(r, c);
  theta.segment<3>(9) = offset_nT;
  theta[12] = std::asin(m.normalized().z());
  theta[13] = std::atan2(m.y(), m.x());
  const double field = m.norm();
  const auto unpack = [&](const Eigen::VectorXd& p, Mat3& a, Vec3& b, Vec3& mv) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) a(r, c) = p[3 * r + c];
    b = p.segment<3>(9);
    mv = field * Vec3(std::cos(p[12]) * std::cos(p[13]), std::cos(p[12]) * std::sin(p[13]),
                      std::sin(p[12]));
  };
  const auto residuals = [&](const Eigen::VectorXd& p) {
    Mat3 a;
    Vec3 b, mv;
    unpack(p, a, b, mv);
    Eigen::VectorXd r(3 * obs.size());
    for (size_t i = 0; i < obs.size(); ++i)
      r.segment<3>(3 * static_cast<long>(i)) =
          std::sqrt(double(obs[i].num_samples)) *
          (obs[i].field_nT - (a * sensor_from_lab(*obs[i].attitude) * mv + b));
    return r;
  };
  const Eigen::VectorXd p = gauss_newton(theta, residuals);
  if (jacobian) *jacobian = numerical_jacobian(p, residuals, residual);
  VectorOracle o;
  unpack(p, o.a, o.offset, o.field_vector);
  return o;
}

}  // namespace magrig::testing
