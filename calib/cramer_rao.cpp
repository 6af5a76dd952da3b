#include "calib/cramer_rao.hpp"

#include <ceres/ceres.h>

#include <Eigen/Dense>
#include <numbers>

#include "calib/attitude.hpp"
#include "calib/models.hpp"
#include "calib/propagation.hpp"

namespace magrig {
namespace {

// Fisher information Σ JᵢᵀJᵢ of a model at its noise-free truth, for unit residual variance.
template <typename Functor, int kResiduals, int kParams>
Eigen::MatrixXd fisher(const std::vector<Functor>& functors, const Eigen::VectorXd& theta) {
  Eigen::MatrixXd info = Eigen::MatrixXd::Zero(kParams, kParams);
  for (const auto& f : functors) {
    Eigen::Matrix<double, kResiduals, 1> r;
    Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor> j;
    if (model::evaluate<Functor, kResiduals, kParams>(f, theta.data(), r, j))
      info += j.transpose() * j;
  }
  return info;
}

}  // namespace

Result<PredictedUncertainty> predict_uncertainty(std::span<const Attitude> attitudes,
                                                 const PoseSetTruth& truth, Method method,
                                                 std::optional<double> reference_field_nT) {
  if (method == Method::paper)
    return make_error(Errc::unsupported, "no Cramér–Rao prediction for the algebraic paper fit");
  if (!(truth.noise_nT > 0) || truth.readings_per_pose < 1 || !(truth.field_lab_nT.norm() > 0))
    return make_error(Errc::bad_input,
                      "prediction needs noise_nT > 0, readings_per_pose ≥ 1 and a field vector");
  const double field = truth.field_lab_nT.norm();
  const double scale = field;
  const Vec3 u = truth.field_lab_nT / field;
  const double weight = std::sqrt(double(truth.readings_per_pose));
  const double sigma_norm = truth.noise_nT / scale;
  FitOptions opt;
  opt.reference_field_nT = reference_field_nT;

  Eigen::MatrixXd info;
  Eigen::VectorXd theta;
  detail::GeometryFn geometry;
  if (method == Method::ellipsoid) {
    // |W_u (h − b)| = 1 with W_u = sqrtm((A Aᵀ)⁻¹)·scale/|m|, symmetric as the fit parametrises it.
    Eigen::SelfAdjointEigenSolver<Mat3> eig(
        (truth.sensor_matrix * truth.sensor_matrix.transpose()).inverse());
    const Mat3 wu = eig.eigenvectors() * eig.eigenvalues().cwiseSqrt().asDiagonal() *
                    eig.eigenvectors().transpose() * (scale / field);
    theta.resize(model::kEllipsoidParams);
    theta << truth.offset_nT / scale, wu(0, 0), wu(1, 1), wu(2, 2), wu(0, 1), wu(0, 2), wu(1, 2);
    std::vector<model::EllipsoidResidual> functors;
    for (const auto& a : attitudes)
      functors.push_back(
          {(truth.sensor_matrix * sensor_from_lab(a) * truth.field_lab_nT + truth.offset_nT) /
               scale,
           weight});
    info = fisher<model::EllipsoidResidual, 1, model::kEllipsoidParams>(functors, theta);
    geometry = detail::ellipsoid_geometry;
  } else {
    const Mat3 au = truth.sensor_matrix * field / scale;
    theta.resize(model::kVectorParams);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) theta[3 * r + c] = au(r, c);
    theta.segment<3>(9) = truth.offset_nT / scale;
    theta[12] = std::asin(u.z());
    theta[13] = std::atan2(u.y(), u.x());
    std::vector<model::VectorResidual> functors;
    for (const auto& a : attitudes) {
      const Mat3 r = sensor_from_lab(a);
      functors.push_back(
          {(truth.sensor_matrix * r * truth.field_lab_nT + truth.offset_nT) / scale, r, weight});
    }
    info = fisher<model::VectorResidual, 3, model::kVectorParams>(functors, theta);
    geometry = detail::vector_geometry;
  }
  Eigen::FullPivLU<Eigen::MatrixXd> lu(info);
  lu.setThreshold(1e-12);
  if (!lu.isInvertible())
    return make_error(
        Errc::degenerate,
        "these attitudes do not determine every parameter (Fisher information of rank " +
            std::to_string(lu.rank()) + " of " + std::to_string(info.rows()) + ")");
  const Eigen::MatrixXd cov = lu.inverse() * sigma_norm * sigma_norm;
  const auto cd = detail::propagate(cov, theta, geometry, scale, opt);
  if (!cd) return make_error(Errc::degenerate, "truth is not a valid ellipsoid");
  const Eigen::VectorXd s = cd->diagonal().cwiseMax(0).cwiseSqrt();
  PredictedUncertainty p;
  p.offset_nT = s.head<3>();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) p.matrix(r, c) = s[3 + 3 * r + c];
  p.field_nT = reference_field_nT ? 0.0 : s[12];
  if (method == Method::vector)
    p.inclination_deg = std::sqrt(cov(12, 12)) * 180.0 / std::numbers::pi;
  return p;
}

}  // namespace magrig
