#include "calib/polar.hpp"

#include <Eigen/SVD>
#include <cmath>
#include <numbers>

namespace magrig {

std::optional<PolarDecomposition> polar_decomposition(const Mat3& w) {
  if (!(w.determinant() > 0)) return std::nullopt;
  // W = U Σ Vᵀ  ⇒  W = (U Vᵀ)(V Σ Vᵀ); det W > 0 makes U Vᵀ a rotation.
  Eigen::JacobiSVD<Mat3> svd(w, Eigen::ComputeFullU | Eigen::ComputeFullV);
  PolarDecomposition p;
  p.rotation = svd.matrixU() * svd.matrixV().transpose();
  p.symmetric = svd.matrixV() * svd.singularValues().asDiagonal() * svd.matrixV().transpose();
  p.symmetric = (p.symmetric + p.symmetric.transpose()) / 2;  // exactly symmetric
  // atan2 of sin and cos: acos alone loses the small angles that matter here.
  const Mat3& q = p.rotation;
  const double sin2 = Vec3(q(2, 1) - q(1, 2), q(0, 2) - q(2, 0), q(1, 0) - q(0, 1)).norm();
  p.rotation_deg = std::atan2(sin2, q.trace() - 1) * 180 / std::numbers::pi;
  return p;
}

}  // namespace magrig
