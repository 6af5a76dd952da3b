// The checks fit() runs before any fitting: finite input, enough poses, attitudes where the
// method needs them, the poses' geometry (level, coplanar, a narrow cone) and the information
// they carry for the ellipsoid's parameters.
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "calib/attitude.hpp"
#include "calib/calibration.hpp"
#include "calib/fit_support.hpp"
#include "calib/models.hpp"

namespace magrig {

namespace {
using namespace detail;
constexpr double kMinConeDeg = 25.0;         // narrower pose sets cannot fix an ellipsoid
constexpr double kMinPlanarityRatio = 0.02;  // smallest/largest principal spread
}  // namespace

std::optional<Error> check_pose_geometry(std::span<const Observation> obs, Method method) {
  for (size_t i = 0; i < obs.size(); ++i) {
    const auto& o = obs[i];
    const bool finite =
        o.field_nT.allFinite() && (!o.attitude || (std::isfinite(o.attitude->yaw_deg) &&
                                                   std::isfinite(o.attitude->pitch_deg) &&
                                                   std::isfinite(o.attitude->roll_deg)));
    if (!finite)
      return make_error(Errc::bad_input,
                        "observation " + std::to_string(i + 1) + " has a NaN or infinite value");
    if (o.field_nT.norm() == 0)
      return make_error(Errc::bad_input,
                        "observation " + std::to_string(i + 1) + " is a zero field vector");
  }
  const int poses = count_poses(obs);
  if (poses < min_poses(method))
    return make_error(Errc::too_few_poses, std::string(to_string(method)) + " fit needs at least " +
                                               std::to_string(min_poses(method)) + " poses, got " +
                                               std::to_string(poses));
  const bool all_attitudes = std::all_of(
      obs.begin(), obs.end(), [](const Observation& o) { return o.attitude.has_value(); });
  if (method == Method::vector && !all_attitudes)
    return make_error(
        Errc::unsupported,
        "vector fit needs the encoder attitude (yaw_deg, pitch_deg, roll_deg) of every pose");
  if (all_attitudes && std::all_of(obs.begin(), obs.end(), [](const Observation& o) {
        return std::abs(o.attitude->pitch_deg) < 1 && std::abs(o.attitude->roll_deg) < 1;
      }))
    return make_error(Errc::degenerate,
                      "all " + std::to_string(poses) +
                          " poses are level (pitch and roll 0): the field sweeps one circle, which "
                          "cannot fix an ellipsoid; add tilted attitudes");

  Vec3 mean = Vec3::Zero();
  for (const auto& o : obs) mean += o.field_nT;
  mean /= double(obs.size());
  Mat3 scatter = Mat3::Zero();
  for (const auto& o : obs) scatter += (o.field_nT - mean) * (o.field_nT - mean).transpose();
  const Vec3 lambda = Eigen::SelfAdjointEigenSolver<Mat3>(scatter).eigenvalues();
  const double planarity = std::sqrt(std::max(0.0, lambda[0]) / std::max(lambda[2], 1e-300));
  if (planarity < kMinPlanarityRatio)
    return make_error(
        Errc::degenerate,
        "the field vectors of the poses are coplanar (thickness " + fmt(100 * planarity, 2) +
            " % of their extent): they trace a circle, e.g. rotation about one axis only; "
            "add attitudes about the other axes");
  double widest = 0;
  const Vec3 dir = mean.normalized();
  for (const auto& o : obs)
    widest = std::max(
        widest, std::acos(std::clamp(dir.dot(o.field_nT.normalized()), -1.0, 1.0)) * kRadToDeg);
  if (mean.norm() > 1e-9 && widest < kMinConeDeg)
    return make_error(Errc::degenerate,
                      "the poses lie within a narrow cone (field directions at most " +
                          fmt(widest) + "° from their mean; at least " + fmt(kMinConeDeg, 0) +
                          "° needed): spread the attitudes");
  return std::nullopt;
}

namespace {

// The information of the poses for a restricted ellipsoid of kParams parameters (see
// check_pose_information), accumulated at an ideal sensor.
template <int kParams>
Eigen::MatrixXd shaped_information(std::span<const Observation> obs) {
  using Row = Eigen::Matrix<double, 1, kParams, Eigen::RowMajor>;
  Eigen::Matrix<double, kParams, kParams> info = Eigen::Matrix<double, kParams, kParams>::Zero();
  double theta[kParams];
  for (int k = 0; k < kParams; ++k) theta[k] = k >= 3 && k < 6 ? 1 : 0;
  for (const auto& o : obs) {
    const model::ShapedEllipsoidResidual<kParams> f{{o.field_nT.normalized(), weight_of(o)}};
    Eigen::Matrix<double, 1, 1> r;
    Row j;
    if (!model::evaluate<model::ShapedEllipsoidResidual<kParams>, 1, kParams>(f, theta, r, j))
      continue;
    info += j.transpose() * j;
  }
  return info;
}

// The same for the vector model's 14 parameters (models.hpp: A_unit, b, inclination,
// declination), at an ideal sensor (A = I, b = 0) in a field of the site's inclination at the
// turntable's yaw zero: each pose's encoder attitude turns it, as the fit will.
Eigen::MatrixXd vector_information(std::span<const Observation> obs, double inclination_deg) {
  constexpr int p = model::kVectorParams;
  Eigen::Matrix<double, p, p> info = Eigen::Matrix<double, p, p>::Zero();
  double theta[p] = {1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, inclination_deg / kRadToDeg, 0};
  const Vec3 u = model::unit_field(theta[12], theta[13]);
  for (const auto& o : obs) {
    if (!o.attitude) continue;
    const Mat3 r = sensor_from_lab(*o.attitude);
    const model::VectorResidual f(r * u, r, weight_of(o));
    double res[3];
    Eigen::Matrix<double, 3, p, Eigen::RowMajor> j;
    f.jacobian(theta, res, j.data());
    // Over each row's non-zero columns, as the solver does: Eigen's GEMM for a 14 × 3 · 3 × 14
    // product per reading was 7 % of a vector fit of 10⁶ readings.
    for (int a = 0; a < 3; ++a)
      for (const int c : model::VectorResidual::kRowColumns[a])
        for (const int d : model::VectorResidual::kRowColumns[a]) info(c, d) += j(a, c) * j(a, d);
  }
  return info;
}

}  // namespace

namespace detail {

ReachableSd reachable_sd_per_noise(const AttitudeLimits& limits, double inclination_deg, int count,
                                   Method method) {
  const double inc = inclination_deg / kRadToDeg;
  const Vec3 u_lab(std::cos(inc), 0, std::sin(inc));
  std::vector<Observation> grid;
  constexpr int kYaw = 24, kTilt = 9;
  for (int y = 0; y < kYaw; ++y)
    for (int p = 0; p < kTilt; ++p)
      for (int r = 0; r < kTilt; ++r) {
        const Attitude a{360.0 * y / kYaw, limits.max_abs_pitch_deg * (2.0 * p / (kTilt - 1) - 1),
                         limits.max_abs_roll_deg * (2.0 * r / (kTilt - 1) - 1)};
        Observation o;
        o.field_nT = sensor_from_lab(a) * u_lab;
        o.attitude = a;
        grid.push_back(o);
      }
  auto covariance = [&](const Eigen::MatrixXd& information) {
    const Eigen::MatrixXd info = information * (double(count) / double(grid.size()));
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(info);
    const Eigen::VectorXd lambda = eig.eigenvalues().cwiseMax(1e-300);
    return Eigen::MatrixXd(eig.eigenvectors() * lambda.cwiseInverse().asDiagonal() *
                           eig.eigenvectors().transpose());
  };
  const Eigen::MatrixXd cov = covariance(shaped_information<model::kEllipsoidParams>(grid));
  // At W = I the det1 magnitude moves by −(δw_xx + δw_yy + δw_zz)/3.
  Eigen::VectorXd g = Eigen::VectorXd::Zero(model::kEllipsoidParams);
  g.segment<3>(3).setConstant(-1.0 / 3);
  ReachableSd out{cov.diagonal().head<3>().cwiseMax(0).cwiseSqrt(),
                  std::sqrt(std::max(0.0, g.dot(cov * g)))};
  if (method == Method::vector)  // its offsets against its own information
    out.offset = covariance(vector_information(grid, inclination_deg))
                     .diagonal()
                     .segment<3>(9)
                     .cwiseMax(0)
                     .cwiseSqrt();
  return out;
}

}  // namespace detail

std::optional<Error> check_pose_information(std::span<const Observation> obs,
                                            const FitOptions& opt) {
  // An ideal sensor (W = I, b = 0, unit field) seeing each pose's field direction: the Jacobian
  // of the ellipsoid residual there, weighted by the readings averaged. In these units the sd of
  // a parameter per unit of reading noise is nT of offset (or of corrected field, for W) per nT.
  // For the sphere and the diagonal model, their own parameters; `auto` is gated by each model
  // it considers, and here by the smallest.
  static const char* kNames9[] = {"offset x", "offset y", "offset z", "W xx", "W yy",
                                  "W zz",     "W xy",     "W xz",     "W yz"};
  static const char* kNames6[] = {"offset x", "offset y", "offset z", "W xx", "W yy", "W zz"};
  static const char* kNames4[] = {"offset x", "offset y", "offset z", "the scale"};
  static const char* kNames14[] = {"A xx",     "A xy",     "A xz",        "A yx",       "A yy",
                                   "A yz",     "A zx",     "A zy",        "A zz",       "offset x",
                                   "offset y", "offset z", "inclination", "declination"};
  Eigen::MatrixXd info;
  const char* const* names = kNames9;
  switch (opt.method) {
    case Method::sphere:
    case Method::automatic:
      info = shaped_information<4>(obs);
      names = kNames4;
      break;
    case Method::diagonal:
      info = shaped_information<6>(obs);
      names = kNames6;
      break;
    case Method::paper:
    case Method::ellipsoid:
      info = shaped_information<model::kEllipsoidParams>(obs);
      break;
    case Method::vector:  // its own parameters, with the encoder attitudes
      info = vector_information(obs, opt.site_inclination_deg);
      names = kNames14;
      break;
  }
  const int p = static_cast<int>(info.rows());
  Mat3 directions = Mat3::Zero();
  for (const auto& o : obs) {
    const Vec3 u = o.field_nT.normalized();
    directions += u * u.transpose();
  }
  // The direction the field seldom points along, in the sensor's frame, and how far it reaches.
  const Eigen::SelfAdjointEigenSolver<Mat3> spread(directions);
  const Vec3 missing = spread.eigenvectors().col(0);
  double reach = 0;
  for (const auto& o : obs) reach = std::max(reach, std::abs(missing.dot(o.field_nT.normalized())));
  const std::string advice =
      "the field's direction in sensor axes varies least along (" + fmt(missing.x(), 2) + ", " +
      fmt(missing.y(), 2) + ", " + fmt(missing.z(), 2) + "), reaching at most " +
      fmt(std::asin(std::min(reach, 1.0)) * kRadToDeg) +
      "° towards it; add attitudes that tilt the sensor so that the field points along that "
      "direction too";
  // Symmetric and positive semi-definite: its eigenvalues (ascending) are the information
  // along each combination of parameters.
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(info);
  const Eigen::VectorXd lambda = eig.eigenvalues();
  if (eig.info() != Eigen::Success || !(lambda[0] > 1e-12 * lambda[p - 1]))
    return make_error(Errc::degenerate,
                      "these attitudes cannot determine the calibration (the information is "
                      "singular): " +
                          advice);
  const Eigen::MatrixXd cov =
      eig.eigenvectors() * lambda.cwiseInverse().asDiagonal() * eig.eigenvectors().transpose();
  int worst = 0;
  for (int k = 1; k < p; ++k)
    if (cov(k, k) > cov(worst, worst)) worst = k;
  const double sd = std::sqrt(std::max(0.0, cov(worst, worst)));
  if (sd > opt.max_sd_per_noise)
    return make_error(Errc::degenerate,
                      std::string("these attitudes cannot determine ") + names[worst] +
                          ": its sd would be " + fmt(sd, 0) + "× the reading noise (limit " +
                          fmt(opt.max_sd_per_noise, 0) + ", max_sd_per_noise); " + advice);
  return std::nullopt;
}

}  // namespace magrig
