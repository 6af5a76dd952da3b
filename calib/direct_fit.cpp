#include "calib/direct_fit.hpp"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>
#include <string>

namespace magrig {

Result<EllipsoidGeometry> ellipsoid_from_quadric(const QuadricCoefficients& v) {
  if (!v.allFinite()) return make_error(Errc::not_converged, "quadric coefficients are not finite");
  Mat3 q;
  q << v[0], v[5], v[4], v[5], v[1], v[3], v[4], v[3], v[2];
  const Vec3 l(v[6], v[7], v[8]);
  Eigen::FullPivLU<Mat3> lu(q);
  if (!lu.isInvertible())
    return make_error(Errc::not_ellipsoid,
                      "fitted quadric has a singular shape matrix (no centre)");
  EllipsoidGeometry g;
  g.centre = -lu.solve(l);
  const double kappa = l.dot(-g.centre) - v[9];  // (x−c)ᵀQ(x−c) = lᵀQ⁻¹l − d
  Eigen::SelfAdjointEigenSolver<Mat3> eig(q / kappa);
  const Vec3 lambda = eig.eigenvalues();
  if (!(lambda.minCoeff() > 0) || !std::isfinite(kappa)) {
    return make_error(Errc::not_ellipsoid,
                      "fitted quadric is not an ellipsoid (shape eigenvalues " +
                          std::to_string(lambda[0]) + ", " + std::to_string(lambda[1]) + ", " +
                          std::to_string(lambda[2]) + ")");
  }
  g.w_unit = eig.eigenvectors() * lambda.cwiseSqrt().asDiagonal() * eig.eigenvectors().transpose();
  return g;
}

ScatterAccumulator::ScatterAccumulator(double scale_nT) : scale_nT_(scale_nT) {}

void ScatterAccumulator::add(const Vec3& h_nT) {
  if (scale_nT_ <= 0) scale_nT_ = h_nT.norm() > 0 ? h_nT.norm() : 1.0;
  const Vec3 p = h_nT / scale_nT_;
  auto d = block_.col(in_block_);
  d << p.x() * p.x(), p.y() * p.y(), p.z() * p.z(), 2 * p.y() * p.z(), 2 * p.x() * p.z(),
      2 * p.x() * p.y(), 2 * p.x(), 2 * p.y(), 2 * p.z(), 1.0;
  ++count_;
  if (++in_block_ == kBlock) flush();
}

void ScatterAccumulator::add(std::span<const Vec3> fields) {
  for (const Vec3& h : fields) add(h);
}

void ScatterAccumulator::flush() {
  if (in_block_ == 0) return;
  scatter_.selfadjointView<Eigen::Lower>().rankUpdate(block_.leftCols(in_block_));
  in_block_ = 0;
}

const Eigen::Matrix<double, 10, 10>& ScatterAccumulator::scatter() {
  flush();
  scatter_.triangularView<Eigen::StrictlyUpper>() = scatter_.transpose();
  return scatter_;
}

Result<QuadricCoefficients> li_griffiths_fit(const Eigen::Matrix<double, 10, 10>& s) {
  constexpr double k = 4;
  Eigen::Matrix<double, 6, 6> c = Eigen::Matrix<double, 6, 6>::Zero();
  c.topLeftCorner<3, 3>().setConstant(k / 2 - 1);
  c.topLeftCorner<3, 3>().diagonal().setConstant(-1);
  c.bottomRightCorner<3, 3>().diagonal().setConstant(-k);

  const auto s11 = s.topLeftCorner<6, 6>();
  const auto s12 = s.topRightCorner<6, 4>();
  const auto s22 = s.bottomRightCorner<4, 4>();
  Eigen::LDLT<Eigen::Matrix4d> s22_ldlt(s22);
  if (s22_ldlt.info() != Eigen::Success || s22_ldlt.rcond() < 1e-14)
    return make_error(Errc::degenerate, "direct fit: linear terms are singular (points coplanar?)");
  const Eigen::Matrix<double, 4, 6> s22_inv_s21 = s22_ldlt.solve(s12.transpose());
  const Eigen::Matrix<double, 6, 6> m = c.inverse() * (s11 - s12 * s22_inv_s21);
  Eigen::EigenSolver<Eigen::Matrix<double, 6, 6>> eig(m);
  if (eig.info() != Eigen::Success)
    return make_error(Errc::not_converged, "direct fit: eigen-solver failed");
  // Li & Griffiths: the solution is the eigenvector that satisfies the constraint (vᵀCv > 0, an
  // ellipsoid); its eigenvalue is the algebraic residual, ≥ 0, and 0 when the points lie exactly
  // on the ellipsoid (9 points always do), so take the smallest such eigenvalue.
  int best = -1;
  double best_value = std::numeric_limits<double>::infinity();
  for (int i = 0; i < 6; ++i) {
    const auto lambda = eig.eigenvalues()[i];
    if (std::abs(lambda.imag()) > 1e-9 * (1 + std::abs(lambda.real()))) continue;
    const Eigen::Matrix<double, 6, 1> v1 = eig.eigenvectors().col(i).real();
    if (!(v1.dot(c * v1) > 0)) continue;
    if (lambda.real() < best_value) {
      best_value = lambda.real();
      best = i;
    }
  }
  if (best < 0)
    return make_error(Errc::not_ellipsoid,
                      "direct fit: no eigenvector satisfies the ellipsoid constraint");
  QuadricCoefficients v;
  v.head<6>() = eig.eigenvectors().col(best).real();
  v.tail<4>() = -s22_inv_s21 * v.head<6>();
  return v;
}

Result<PaperFit> paper_fit(std::span<const Vec3> points) {
  const int n = static_cast<int>(points.size());
  if (n < 9)
    return make_error(Errc::too_few_poses,
                      "paper fit needs at least 9 poses, got " + std::to_string(n));
  Eigen::MatrixXd d(n, 9);
  for (int i = 0; i < n; ++i) {
    const Vec3& p = points[i];
    d.row(i) << p.x() * p.x(), p.y() * p.y(), p.z() * p.z(), p.x() * p.y(), p.y() * p.z(),
        p.x() * p.z(), p.x(), p.y(), p.z();
  }
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(d);
  if (qr.rank() < 9)
    return make_error(
        Errc::degenerate,
        "paper fit: the 9 terms of eq. (4) are not independent for these poses (rank " +
            std::to_string(qr.rank()) + ")");
  PaperFit f;
  f.c = qr.solve(Eigen::VectorXd::Ones(n));
  f.quadric << f.c[0], f.c[1], f.c[2], f.c[4] / 2, f.c[5] / 2, f.c[3] / 2, f.c[6] / 2, f.c[7] / 2,
      f.c[8] / 2, -1.0;
  f.normal_inverse = (d.transpose() * d).inverse();
  f.algebraic_rms = std::sqrt((d * f.c - Eigen::VectorXd::Ones(n)).squaredNorm() / n);
  return f;
}

}  // namespace magrig
