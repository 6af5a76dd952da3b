#include "calib/direct_fit.hpp"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>
#include <optional>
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

Eigen::Matrix<double, 10, 1> quadric_terms(const Vec3& p) {
  Eigen::Matrix<double, 10, 1> d;
  d << p.x() * p.x(), p.y() * p.y(), p.z() * p.z(), 2 * p.y() * p.z(), 2 * p.x() * p.z(),
      2 * p.x() * p.y(), 2 * p.x(), 2 * p.y(), 2 * p.z(), 1.0;
  return d;
}

void ScatterAccumulator::add(const Vec3& h_nT) {
  if (scale_nT_ <= 0) scale_nT_ = h_nT.norm() > 0 ? h_nT.norm() : 1.0;
  block_.col(in_block_) = quadric_terms(h_nT / scale_nT_);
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

namespace {
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Vec6 = Eigen::Matrix<double, 6, 1>;

// Below this ratio of the smallest to the largest Cholesky pivot of M (about 1e-14 in its
// eigenvalues, 0.005 nT of noise on a 50 000 nT field) the general solver is used instead.
constexpr double kMinPivotRatio = 1e-7;

// The constraint matrix of 4J − I² (Li & Griffiths, k = 4).
Mat6 constraint_matrix() {
  constexpr double k = 4;
  Mat6 c = Mat6::Zero();
  c.topLeftCorner<3, 3>().setConstant(k / 2 - 1);
  c.topLeftCorner<3, 3>().diagonal().setConstant(-1);
  c.bottomRightCorner<3, 3>().diagonal().setConstant(-k);
  return c;
}

// The eigenvector of a symmetric matrix's one positive eigenvalue by power iteration, where that
// eigenvalue dominates (the usual case: it is 1/λ and λ, the algebraic residual, is tiny).
// Empty unless it converged to a positive eigenvalue within a few steps.
std::optional<Vec6> dominant_positive_eigenvector(const Mat6& a) {
  Eigen::Index j = 0;
  a.diagonal().maxCoeff(&j);
  Vec6 w = a.col(j);  // A e_j: the dominant eigenvector weighs in A_jj most where it is largest
  for (int step = 0; step < 8; ++step) {
    const double norm = w.norm();
    if (!(norm > 0) || !std::isfinite(norm)) return std::nullopt;
    w /= norm;
    const Vec6 aw = a * w;
    const double mu = w.dot(aw);
    if (mu > 0 && (aw - mu * w).norm() <= 1e-13 * mu) return w;
    w = aw;
  }
  return std::nullopt;
}

// M v = λ C v with M symmetric positive definite, as the symmetric problem it is: with M = L Lᵀ
// and w = Lᵀ v, (L⁻¹ C L⁻ᵀ) w = μ w, μ = 1/λ. vᵀCv = μ |w|², so the constraint holds exactly when
// μ > 0, and since L⁻¹ C L⁻ᵀ is congruent to C, which has one positive eigenvalue (Sylvester's law
// of inertia), exactly one μ is positive: any converged eigenpair with μ > 0 is the solution. The
// least-median start solves 300 of these per fit, so the cheap power iteration comes first.
// Empty where M is too near singular (points on an exact ellipsoid: λ = 0) for L⁻¹ to be trusted.
std::optional<Vec6> symmetric_solution(const Mat6& m, const Mat6& c) {
  Eigen::LLT<Mat6> llt(m);
  if (llt.info() != Eigen::Success) return std::nullopt;
  const Vec6 pivots = llt.matrixLLT().diagonal();
  if (!(pivots.minCoeff() > kMinPivotRatio * pivots.maxCoeff())) return std::nullopt;
  const Mat6 l_inv_c = llt.matrixL().solve(c);
  Mat6 a = llt.matrixL().solve(l_inv_c.transpose());  // L⁻¹ C L⁻ᵀ, C being symmetric
  a = (a + a.transpose()).eval() / 2;
  std::optional<Vec6> w = dominant_positive_eigenvector(a);
  if (!w) {
    Eigen::SelfAdjointEigenSolver<Mat6> eig(a);
    if (eig.info() != Eigen::Success || !(eig.eigenvalues()[5] > 0)) return std::nullopt;
    w = eig.eigenvectors().col(5);
  }
  return Vec6(llt.matrixU().solve(*w));
}

// The general eigenproblem of C⁻¹M, for an M that is singular or nearly so.
Result<Vec6> general_solution(const Mat6& m, const Mat6& c) {
  Eigen::EigenSolver<Mat6> eig(c.inverse() * m);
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
    const Vec6 v1 = eig.eigenvectors().col(i).real();
    if (!(v1.dot(c * v1) > 0)) continue;
    if (lambda.real() < best_value) {
      best_value = lambda.real();
      best = i;
    }
  }
  if (best < 0)
    return make_error(Errc::not_ellipsoid,
                      "direct fit: no eigenvector satisfies the ellipsoid constraint");
  return Vec6(eig.eigenvectors().col(best).real());
}
}  // namespace

Result<QuadricCoefficients> li_griffiths_fit(const Eigen::Matrix<double, 10, 10>& s) {
  const Mat6 c = constraint_matrix();
  const auto s11 = s.topLeftCorner<6, 6>();
  const auto s12 = s.topRightCorner<6, 4>();
  const auto s22 = s.bottomRightCorner<4, 4>();
  Eigen::LDLT<Eigen::Matrix4d> s22_ldlt(s22);
  // The ratio of LDLT's pivots, not rcond(): its estimate was a twentieth of a 12-pose fit.
  const Eigen::Vector4d pivots = s22_ldlt.vectorD().cwiseAbs();
  if (s22_ldlt.info() != Eigen::Success || !(pivots.minCoeff() > 1e-14 * pivots.maxCoeff()))
    return make_error(Errc::degenerate, "direct fit: linear terms are singular (points coplanar?)");
  const Eigen::Matrix<double, 4, 6> s22_inv_s21 = s22_ldlt.solve(s12.transpose());
  Mat6 m = s11 - s12 * s22_inv_s21;  // the quadratic terms' scatter, the linear ones eliminated
  m = (m + m.transpose()).eval() / 2;
  std::optional<Vec6> head = symmetric_solution(m, c);
  if (!head) {
    auto general = general_solution(m, c);
    if (!general) return general.error();
    head = *general;
  }
  QuadricCoefficients v;
  v.head<6>() = *head;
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
