#include "calib/calibration.hpp"

#include <ceres/ceres.h>

#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/fisher_f.hpp>

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <numeric>
#include <random>
#include <set>
#include <sstream>

#include "calib/attitude.hpp"
#include "calib/direct_fit.hpp"
#include "calib/fit_support.hpp"
#include "calib/large_buffer.hpp"
#include "calib/models.hpp"
#include "calib/polar.hpp"
#include "calib/propagation.hpp"
#include "calib/robust_solver.hpp"

namespace magrig {

std::string_view to_string(FieldConvention c) {
  switch (c) {
    case FieldConvention::reference:
      return "reference";
    case FieldConvention::det1:
      return "det1";
  }
  return "?";
}

std::optional<std::string> FitOptions::validate() const {
  std::ostringstream os;
  if (reference_field_nT && !(std::isfinite(*reference_field_nT) && *reference_field_nT > 0))
    os << "FitOptions::reference_field_nT = " << *reference_field_nT
       << ", must be a positive number";
  else if (!(outlier_alpha > 0 && outlier_alpha < 0.5))
    os << "FitOptions::outlier_alpha = " << outlier_alpha << ", must be in (0, 0.5)";
  else if (!(poorly_determined_ratio > 1))
    os << "FitOptions::poorly_determined_ratio = " << poorly_determined_ratio << ", must be > 1";
  else if (resolution_nT && !(std::isfinite(*resolution_nT) && *resolution_nT > 0))
    os << "FitOptions::resolution_nT = " << *resolution_nT << ", must be a positive number";
  else if (!(max_sd_per_noise > 1))
    os << "FitOptions::max_sd_per_noise = " << max_sd_per_noise << ", must be > 1";
  else if (!(model_alpha > 0 && model_alpha < 0.5))
    os << "FitOptions::model_alpha = " << model_alpha << ", must be in (0, 0.5)";
  else if (!(min_scale > 0 && max_scale > min_scale && std::isfinite(max_scale)))
    os << "FitOptions::min_scale, max_scale = " << min_scale << ", " << max_scale
       << ", must be 0 < min_scale < max_scale";
  else if (!(max_cross_axis > 0))
    os << "FitOptions::max_cross_axis = " << max_cross_axis << ", must be > 0";
  else if (expected_field_nT && !(std::isfinite(*expected_field_nT) && *expected_field_nT > 0))
    os << "FitOptions::expected_field_nT = " << *expected_field_nT << ", must be a positive number";
  else if (!(field_tolerance > 0 && field_tolerance < 1))
    os << "FitOptions::field_tolerance = " << field_tolerance << ", must be in (0, 1)";
  else if (reachable && !(reachable->max_abs_pitch_deg > 0 && reachable->max_abs_pitch_deg <= 90 &&
                          reachable->max_abs_roll_deg >= 0 && reachable->max_abs_roll_deg <= 180))
    os << "FitOptions::reachable = pitch ±" << reachable->max_abs_pitch_deg << "°, roll ±"
       << reachable->max_abs_roll_deg << "°, must be pitch in (0, 90], roll in [0, 180]";
  else if (!(std::abs(site_inclination_deg) <= 90))
    os << "FitOptions::site_inclination_deg = " << site_inclination_deg << ", must be in [−90, 90]";
  else if (max_iterations < 1)
    os << "FitOptions::max_iterations = " << max_iterations << ", must be ≥ 1";
  else
    return std::nullopt;
  return os.str();
}

namespace {
using namespace detail;

void warn(Calibration& cal, std::string code, std::string message) {
  cal.warnings.push_back({std::move(code), std::move(message)});
}

// RMS per residual component (nT, one reading) over the observations in `use` (all if empty).
double rms_nT(const std::vector<double>& norms, int residuals_per_obs, double scale,
              const std::vector<bool>& use = {}) {
  double ss = 0;
  int n = 0;
  for (size_t i = 0; i < norms.size(); ++i)
    if (use.empty() || use[i]) {
      ss += norms[i] * norms[i];
      ++n;
    }
  return n ? scale * std::sqrt(ss / (double(n) * residuals_per_obs)) : 0;
}
using detail::derived;
using detail::Geometry;
using detail::GeometryFn;
using detail::propagate;

void fill_sd(ParameterSd& sd, const Eigen::MatrixXd& cov_derived, const FitOptions& opt) {
  const Eigen::VectorXd s = cov_derived.diagonal().cwiseMax(0).cwiseSqrt();
  sd.available = true;
  sd.offset_nT = s.head<3>();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) sd.matrix(r, c) = s[3 + 3 * r + c];
  sd.field_nT = opt.reference_field_nT ? 0.0 : s[12];
}

// (JᵀJ)⁻¹ from the information, refused when it is rank-deficient (as Ceres' covariance with
// null_space_rank 0 refuses: an eigenvalue below 10⁻¹⁴ of the largest). From the p×p normal
// matrix, not an SVD of the n×p Jacobian, so 10⁶ readings take no more memory than 18.
std::optional<Eigen::MatrixXd> covariance_from(const std::optional<Eigen::MatrixXd>& info) {
  if (!info) return std::nullopt;
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(*info);
  const Eigen::VectorXd lambda = eig.eigenvalues();
  if (eig.info() != Eigen::Success || !(lambda[0] > 1e-14 * lambda[lambda.size() - 1]))
    return std::nullopt;
  return Eigen::MatrixXd(eig.eigenvectors() * lambda.cwiseInverse().asDiagonal() *
                         eig.eigenvectors().transpose());
}

// The per-axis sd of one reading pooled from the spread within poses; none unless every pose
// has one.
std::optional<double> spread_sigma_nT(std::span<const Observation> obs) {
  double spread_ss = 0;
  int with_spread = 0;
  for (const auto& o : obs)
    if (o.spread_nT) {
      spread_ss += *o.spread_nT * *o.spread_nT;
      ++with_spread;
    }
  if (with_spread == 0 || with_spread != static_cast<int>(obs.size())) return std::nullopt;
  return std::sqrt(spread_ss / with_spread);
}

// Noise of one reading: from the residuals when there is redundancy, else from the pose spread.
// Then whether it is consistent with the spread within poses, the instrument's quantisation and
// the residuals' own robust scale (robust_nT, per reading; 0 when not known), naming which not.
void estimate_noise(Calibration& cal, std::span<const Observation> obs, double weighted_ss, int dof,
                    double scale, const FitOptions& opt, double robust_nT) {
  const auto pooled = spread_sigma_nT(obs);
  const bool all_spread = pooled.has_value();
  const double spread_sigma = pooled.value_or(0);
  const double quantisation = opt.resolution_nT ? *opt.resolution_nT / std::sqrt(12.0) : 0;
  if (dof > 0) {
    cal.noise_nT = scale * std::sqrt(weighted_ss / dof);
    cal.noise_source = "residuals";
    // Averaging n readings divides their noise by √n but not the rounding of readings that do
    // not dither: compared per pose.
    double readings = 0;
    for (const auto& o : obs) readings += std::max(1, o.num_samples);
    const double per_pose = std::sqrt(std::max(1.0, readings / double(obs.size())));
    const double floor = std::hypot(spread_sigma, quantisation * per_pose);
    if (all_spread && dof >= 5 && cal.noise_nT > 3 * spread_sigma) {
      if (quantisation > 0 && cal.noise_nT <= 3 * floor)
        warn(cal, "noise_quantisation",
             "residual noise " + fmt(cal.noise_nT) + " nT (" + fmt(cal.noise_nT / per_pose, 2) +
                 " nT per pose) is the instrument's quantisation, not a disturbance: "
                 "its resolution of " +
                 fmt(*opt.resolution_nT, 2) + " nT gives " + fmt(quantisation, 2) +
                 " nT, which readings that do not dither (spread " + fmt(spread_sigma, 2) +
                 " nT within poses) cannot average away");
      else if (spread_sigma > 0 || quantisation > 0)
        warn(
            cal, "noise_exceeds_spread",
            "residual noise " + fmt(cal.noise_nT) + " nT is " + fmt(cal.noise_nT / floor) +
                "× the reading spread within poses (" + fmt(spread_sigma) + " nT" +
                (quantisation > 0 ? " with the resolution's " + fmt(quantisation, 2) + " nT" : "") +
                "): model error, drift or a disturbance between poses");
    }
    // The other way: residuals far smaller than the readings' own scatter. Chance gives a third
    // of it in under 0.5 % of fits from 6 degrees of freedom; a good pose falsely rejected, or
    // readings correlated within a pose, give it more often, and then the sd are optimistic.
    if (all_spread && dof >= 6 && cal.noise_nT < spread_sigma / 3)
      warn(cal, "noise_deflated",
           "residual noise " + fmt(cal.noise_nT) + " nT is " + fmt(cal.noise_nT / spread_sigma, 2) +
               "× the reading spread within poses (" + fmt(spread_sigma) +
               " nT): the poses fit better than their readings scatter — a rejected pose may "
               "have been good, or readings within a pose are correlated; the sd are optimistic");
    if (robust_nT > 0 && dof >= 10 && cal.noise_nT > 1.5 * robust_nT)
      warn(cal, "noise_inflated",
           "residual noise " + fmt(cal.noise_nT) + " nT is " + fmt(cal.noise_nT / robust_nT) +
               "× the residuals' robust scale (" + fmt(robust_nT) +
               " nT): a few large residuals inflate it, so the sd are pessimistic");
  } else if (all_spread) {
    cal.noise_nT = spread_sigma;
    cal.noise_source = "pose_spread";
  } else {
    cal.noise_nT = 0;
    cal.noise_source = "none";
    warn(cal, "no_redundancy",
         "no redundancy: " + std::to_string(cal.num_poses) +
             " poses determine the parameters exactly, so no uncertainty can be given; "
             "measure more poses or supply per-pose reading spread");
  }
}

void warn_poorly_determined(Calibration& cal, const FitOptions& opt) {
  if (!cal.sd.available || cal.noise_nT <= 0 || cal.num_poses <= 0) return;
  const double mean_readings = double(cal.num_samples) / cal.num_poses;
  const double pose_sigma = cal.noise_nT / std::sqrt(std::max(1.0, mean_readings));
  // N poses spread over the whole sphere give sd(offset) = σ·sqrt(3/N) per axis and sd(R) = σ/√N
  // (the Cramér–Rao figures of calib/cramer_rao.hpp for such a set; docs/method.md).
  // With the rig's reach known, against the same count spread evenly over what it reaches.
  Vec3 ideal_offset = Vec3::Constant(pose_sigma * std::sqrt(3.0 / cal.num_poses));
  double ideal_field = pose_sigma / std::sqrt(double(cal.num_poses));
  std::string set = "poses spread over the whole sphere";
  if (opt.reachable) {
    const auto reach =
        reachable_sd_per_noise(*opt.reachable, opt.site_inclination_deg, cal.num_poses, cal.method);
    ideal_offset = pose_sigma * reach.offset;
    ideal_field = pose_sigma * reach.field;
    set = "poses spread over the attitudes this rig reaches (pitch ±" +
          fmt(opt.reachable->max_abs_pitch_deg, 0) + "°, roll ±" +
          fmt(opt.reachable->max_abs_roll_deg, 0) + "°)";
  }
  const char* axis = "xyz";
  for (int k = 0; k < 3; ++k) {
    const double ratio = cal.sd.offset_nT[k] / ideal_offset[k];
    if (ratio > opt.poorly_determined_ratio)
      warn(cal, "poorly_determined",
           std::string("offset ") + axis[k] + " is poorly determined by these attitudes: sd " +
               fmt(cal.sd.offset_nT[k], 2) + " nT, " + fmt(ratio) + "× the " +
               fmt(ideal_offset[k], 2) + " nT that " + std::to_string(cal.num_poses) + " " + set +
               " would give");
  }
  if (!opt.reference_field_nT && cal.sd.field_nT / ideal_field > opt.poorly_determined_ratio)
    warn(cal, "poorly_determined",
         "total field is poorly determined by these attitudes: sd " + fmt(cal.sd.field_nT, 2) +
             " nT, " + fmt(cal.sd.field_nT / ideal_field) + "× the " + fmt(ideal_field, 2) +
             " nT that " + std::to_string(cal.num_poses) + " " + set + " would give");
}

void set_geometry(Calibration& cal, const Geometry& g, double scale, const FitOptions& opt) {
  const auto d = derived(g, scale, opt);
  cal.offset_nT = d.head<3>();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) cal.matrix(r, c) = d[3 + 3 * r + c];
  cal.field_nT = d[12];
  cal.field_convention =
      opt.reference_field_nT ? FieldConvention::reference : FieldConvention::det1;
}

void total_field_residuals(Calibration& cal, std::span<const Observation> obs) {
  cal.residuals_nT.clear();
  for (const auto& o : obs) cal.residuals_nT.push_back(cal.apply(o.field_nT).norm() - cal.field_nT);
}

void residual_stats(Calibration& cal) {
  double ss = 0, mx = 0;
  int n = 0;
  std::set<int> rejected(cal.rejected.begin(), cal.rejected.end());
  for (size_t i = 0; i < cal.residuals_nT.size(); ++i) {
    if (rejected.count(static_cast<int>(i))) continue;
    ss += cal.residuals_nT[i] * cal.residuals_nT[i];
    mx = std::max(mx, std::abs(cal.residuals_nT[i]));
    ++n;
  }
  cal.residual_rms_nT = n ? std::sqrt(ss / n) : 0;
  cal.residual_max_nT = mx;
}

// Observations whose test came within kCloseCall of its limit, either side: a decision that
// noise could have turned (an outlier barely rejected may be a good pose at the rim, one barely
// kept may be displaced), so the user can look at them or measure them again. Named with their
// statistics, the closest first; at most kMaxNamed of them.
void warn_close_calls(Calibration& cal, std::span<const Observation> obs,
                      const SolveOutcome& outcome) {
  constexpr double kCloseCall = 1.1;
  constexpr size_t kMaxNamed = 5;
  if (!outcome.skipped.empty() || outcome.statistic.size() != obs.size() ||
      !(outcome.threshold > 0) || !(outcome.kept_threshold > 0))
    return;
  struct Call {
    double closeness;  // |log(statistic / limit)|
    size_t i;
    double limit;
  };
  std::vector<Call> calls;
  for (size_t i = 0; i < obs.size(); ++i) {
    const double limit = outcome.inlier[i] ? outcome.kept_threshold : outcome.threshold;
    const double ratio = outcome.statistic[i] / limit;
    if (ratio > 1 / kCloseCall && ratio < kCloseCall)
      calls.push_back({std::abs(std::log(ratio)), i, limit});
  }
  if (calls.empty()) return;
  std::sort(calls.begin(), calls.end(),
            [](const Call& a, const Call& b) { return a.closeness < b.closeness; });
  std::string named;
  for (size_t c = 0; c < std::min(calls.size(), kMaxNamed); ++c) {
    const auto& [closeness, i, limit] = calls[c];
    const double sd = outcome.statistic[i];
    named += (c ? "; " : "") + std::string("observation ") + std::to_string(i + 1) +
             (obs[i].pose >= 0 ? " (pose " + std::to_string(obs[i].pose) + ")" : "") +
             (outcome.inlier[i] ? " kept at " : " rejected at ") + fmt(sd, 2) + " sd (F " +
             fmt(sd * sd) + ") against a limit of " + fmt(limit, 2) + " sd";
  }
  if (calls.size() > kMaxNamed)
    named += "; and " + std::to_string(calls.size() - kMaxNamed) + " more";
  warn(cal, "outlier_close_calls",
       std::to_string(calls.size()) + " outlier decision" + (calls.size() > 1 ? "s" : "") +
           " within " + fmt(100 * (kCloseCall - 1), 0) +
           " % of the limit, which noise could have turned: " + named +
           "; look at them, or measure them again");
}

// Records rejected observations and recounts poses and readings over the inliers.
std::optional<Error> apply_rejection(Calibration& cal, std::span<const Observation> obs,
                                     const SolveOutcome& outcome,
                                     const std::vector<double>& weighted_norms, double scale) {
  // Counted over the inliers in place: a copy of them would double the memory of 10⁶ readings.
  std::set<int> pose_ids;
  int unnamed = 0;
  cal.num_samples = 0;
  if (!outcome.skipped.empty())
    warn(cal, "outliers_not_tested", "outliers not tested: " + outcome.skipped);
  for (size_t i = 0; i < obs.size(); ++i) {
    if (outcome.inlier[i]) {
      (obs[i].pose >= 0 ? (void)pose_ids.insert(obs[i].pose) : (void)++unnamed);
      cal.num_samples += obs[i].num_samples;
      continue;
    }
    cal.rejected.push_back(static_cast<int>(i));
    warn(cal, "outliers_rejected",
         "observation " + std::to_string(i + 1) +
             (obs[i].pose >= 0 ? " (pose " + std::to_string(obs[i].pose) + ")" : "") +
             " rejected as an outlier: residual " + fmt(weighted_norms[i] * scale) + " nT, " +
             fmt(outcome.statistic[i]) + " sd against the others' fit (limit " +
             fmt(outcome.threshold) + " sd for " + std::to_string(obs.size()) + " observations)");
  }
  warn_close_calls(cal, obs, outcome);
  cal.num_poses = static_cast<int>(pose_ids.size()) + unnamed;  // as count_poses() counts
  if (cal.num_poses < min_poses(cal.method))
    return make_error(Errc::too_few_poses, "only " + std::to_string(cal.num_poses) +
                                               " poses remain after rejecting " +
                                               std::to_string(cal.rejected.size()) + " outliers; " +
                                               std::to_string(min_poses(cal.method)) + " needed");
  return std::nullopt;
}

// Noise, covariance and the sd of the derived quantities after a Ceres refinement; returns the
// scaled parameter covariance (for method-specific extras), or nullopt when none could be given.
std::optional<Eigen::MatrixXd> refinement_uncertainty(
    Calibration& cal, std::span<const Observation> obs,
    const std::optional<Eigen::MatrixXd>& information, Eigen::VectorXd& theta,
    const std::vector<double>& weighted_norms, const std::vector<bool>& inlier,
    int residuals_per_obs, const GeometryFn& fn, double scale, const FitOptions& opt) {
  double ss = 0;
  int n_in = 0;
  for (size_t i = 0; i < obs.size(); ++i)
    if (inlier[i]) {
      ss += weighted_norms[i] * weighted_norms[i];
      ++n_in;
    }
  const int p = static_cast<int>(theta.size());
  // The residuals' robust scale per component: the median of |r| over that of |N(0,1)| (0.6745)
  // for one residual per pose, of the norm of three over that of a χ₃ (1.5382) for three.
  std::vector<double> kept;
  reserve_large(kept, static_cast<size_t>(n_in));
  for (size_t i = 0; i < obs.size(); ++i)
    if (inlier[i]) kept.push_back(std::abs(weighted_norms[i]));
  const double typical = residuals_per_obs == 3 ? 1.5382 : 0.6745;
  const double dof_factor =
      std::sqrt(double(n_in) * residuals_per_obs / std::max(1, residuals_per_obs * n_in - p));
  estimate_noise(cal, obs, ss, residuals_per_obs * n_in - p, scale, opt,
                 scale * median(std::move(kept)) / typical * dof_factor);
  if (cal.noise_nT <= 0) return std::nullopt;
  auto cov = covariance_from(information);
  if (!cov) {
    warn(cal, "covariance_rank_deficient",
         "covariance is rank-deficient: these poses do not determine every parameter");
    return std::nullopt;
  }
  const double sigma_norm = cal.noise_nT / scale;
  const Eigen::MatrixXd scaled = *cov * sigma_norm * sigma_norm;
  if (auto cd = propagate(scaled, theta, fn, scale, opt)) fill_sd(cal.sd, *cd, opt);
  return scaled;
}

Result<Calibration> fit_paper(std::span<const Observation> obs, double scale,
                              const FitOptions& opt) {
  std::vector<Vec3> points;
  for (const auto& o : obs) points.push_back(o.field_nT / scale);
  auto pf = paper_fit(points);
  if (!pf) return pf.error();
  auto geometry = ellipsoid_from_quadric(pf->quadric);
  if (!geometry) return make_error(geometry.error().code, "paper fit: " + geometry.error().message);
  Calibration cal;
  cal.method = Method::paper;
  cal.num_poses = count_poses(obs);
  for (const auto& o : obs) cal.num_samples += o.num_samples;
  const Geometry g{geometry->centre, geometry->w_unit};
  set_geometry(cal, g, scale, opt);
  total_field_residuals(cal, obs);
  residual_stats(cal);
  const int n = static_cast<int>(obs.size());
  cal.summary.termination = "direct (one linear solve, no iterations)";
  // Weighted by the readings behind each pose, as the other methods' residuals are, so that the
  // noise is that of one reading (comparable with the spread within poses).
  double ss = 0;
  std::vector<double> weighted;
  for (size_t i = 0; i < obs.size(); ++i) {
    weighted.push_back(cal.residuals_nT[i] * weight_of(obs[i]));
    ss += weighted.back() * weighted.back();
  }
  cal.summary.initial_rms_nT = cal.summary.final_rms_nT = std::sqrt(ss / n);
  estimate_noise(cal, obs, ss / (scale * scale), n - 9, scale, opt,
                 n > 9 ? robust_sd(weighted) * std::sqrt(double(n) / (n - 9)) : 0);
  if (n > 9) {
    // Covariance of the linear least-squares coefficients from the algebraic residual variance.
    const double var = pf->algebraic_rms * pf->algebraic_rms * n / (n - 9);
    const Eigen::MatrixXd cov = var * pf->normal_inverse;
    const GeometryFn fn = [](const Eigen::VectorXd& c) -> std::optional<Geometry> {
      QuadricCoefficients q;
      q << c[0], c[1], c[2], c[4] / 2, c[5] / 2, c[3] / 2, c[6] / 2, c[7] / 2, c[8] / 2, -1.0;
      auto e = ellipsoid_from_quadric(q);
      if (!e) return std::nullopt;
      return Geometry{e->centre, e->w_unit};
    };
    if (auto cd = propagate(cov, pf->c, fn, scale, opt)) fill_sd(cal.sd, *cd, opt);
  }
  warn(
      cal, "paper_method",
      "paper method: algebraic fit of eq. (4) without an ellipsoid constraint or noise model, kept "
      "for comparison; prefer `ellipsoid`");
  warn_poorly_determined(cal, opt);
  return cal;
}

Eigen::VectorXd ellipsoid_theta(const EllipsoidGeometry& g) {
  Eigen::VectorXd theta(model::kEllipsoidParams);
  const Mat3& w = g.w_unit;
  theta << g.centre, w(0, 0), w(1, 1), w(2, 2), w(0, 1), w(0, 2), w(1, 2);
  return theta;
}

}  // namespace

namespace detail {

// Least median of squares over random subsets of the direct fit (Rousseeuw): the ellipsoid of
// 12 poses whose ⌈(n + p + 1)/2⌉-th smallest residual over all poses is least. Its 300 subsets
// find one free of outliers while those are at most a quarter of the poses (not the exact
// estimator's half: LeastMedianStart.*, docs/method.md). Only where the poses are few per parameter
// (up to kMaxPoses), where an M-estimator alone is fragile; a fixed seed, so a fit is repeatable.
std::optional<Eigen::VectorXd> least_median_start(std::span<const Observation> obs, double scale) {
  RobustSolver<model::EllipsoidResidual, 1, model::kEllipsoidParams> solver;  // for its residuals
  reserve_large(solver.functors, obs.size());
  for (const auto& o : obs) solver.functors.push_back({o.field_nT / scale, weight_of(o)});
  constexpr std::size_t kMaxPoses = 200, kSubset = 12;
  constexpr int kSubsets = 300;
  const std::size_t n = obs.size();
  if (n > kMaxPoses || n < kSubset + 2) return std::nullopt;
  const std::size_t h = (n + model::kEllipsoidParams + 1 + 1) / 2;
  std::mt19937_64 rng(n);
  std::vector<std::size_t> index(n);
  std::iota(index.begin(), index.end(), 0);
  std::optional<Eigen::VectorXd> best;
  double best_score = std::numeric_limits<double>::infinity();
  std::vector<double> squares(n);
  std::vector<Eigen::Matrix<double, 10, 1>> terms;  // each pose's, computed once for all subsets
  terms.reserve(n);
  for (const auto& o : obs) terms.push_back(quadric_terms(o.field_nT / scale));
  for (int t = 0; t < kSubsets; ++t) {
    for (std::size_t k = 0; k < kSubset; ++k)
      std::swap(index[k], index[k + rng() % (n - k)]);  // a partial shuffle
    Eigen::Matrix<double, 10, 10> scatter = Eigen::Matrix<double, 10, 10>::Zero();
    for (std::size_t k = 0; k < kSubset; ++k)
      scatter.noalias() += terms[index[k]] * terms[index[k]].transpose();
    auto q = li_griffiths_fit(scatter);
    if (!q) continue;
    auto g = ellipsoid_from_quadric(*q);
    if (!g) continue;
    const Eigen::VectorXd theta = ellipsoid_theta(*g);
    const auto norms = solver.residual_norms(theta.data());
    for (std::size_t i = 0; i < n; ++i) squares[i] = norms[i] * norms[i];
    std::nth_element(squares.begin(), squares.begin() + static_cast<long>(h - 1), squares.end());
    const double score = squares[h - 1];
    if (std::isfinite(score) && score < best_score) {
      best_score = score;
      best = theta;
    }
  }
  return best;
}

}  // namespace detail

namespace {

// θ of the restricted model nearest a symmetric ellipsoid's: its diagonal, or one scale.
template <int kParams>
Eigen::VectorXd reduce_theta(const Eigen::VectorXd& full) {
  Eigen::VectorXd theta(kParams);
  theta.head<3>() = full.head<3>();
  if constexpr (kParams == 4)
    theta[3] = std::cbrt(full[3] * full[4] * full[5]);
  else
    theta.tail<kParams - 3>() = full.segment<kParams - 3>(3);
  return theta;
}

template <int kParams>
Eigen::VectorXd expand_theta(const Eigen::VectorXd& theta) {
  Eigen::VectorXd full(model::kEllipsoidParams);
  model::expand_ellipsoid<kParams>(theta.data(), full.data());
  return full;
}

template <int kParams>
constexpr Method shaped_method() {
  return kParams == 4 ? Method::sphere : kParams == 6 ? Method::diagonal : Method::ellipsoid;
}

// The ellipsoid fits (sphere, diagonal, symmetric): direct fit, robust start, refinement of the
// model's own parameters. `test_outliers` false: a plain fit of every observation given (auto
// compares the models on one set of poses).
template <int kParams>
Result<Calibration> fit_shaped(std::span<const Observation> obs, double scale,
                               const FitOptions& opt, bool test_outliers = true) {
  constexpr Method method = shaped_method<kParams>();
  ScatterAccumulator acc(scale);
  for (const auto& o : obs) acc.add(o.field_nT);
  auto quadric = li_griffiths_fit(acc.scatter());
  if (!quadric) return quadric.error();
  auto start = ellipsoid_from_quadric(*quadric);
  if (!start) return make_error(start.error().code, "direct fit: " + start.error().message);

  Eigen::VectorXd full = ellipsoid_theta(*start);
  // With few poses per parameter an M-estimator can be bent by two or three outliers (its
  // breakdown point is about 1/p); a start from the best of many small subsets cannot.
  if (test_outliers)
    if (auto lmeds = least_median_start(obs, scale)) full = *lmeds;
  Eigen::VectorXd theta = reduce_theta<kParams>(full);

  using Functor = model::ShapedEllipsoidResidual<kParams>;
  RobustSolver<Functor, 1, kParams> solver;
  solver.family_alpha = opt.outlier_alpha;
  solver.max_iterations = opt.max_iterations;
  solver.min_inliers = min_poses(method) + 1;
  solver.noise_floor = spread_sigma_nT(obs).value_or(0) / scale;
  reserve_large(solver.functors, obs.size());  // not doubled as it grows: 10⁶ readings
  for (const auto& o : obs) solver.functors.push_back({{o.field_nT / scale, weight_of(o)}});
  const double initial_rms = rms_nT(solver.residual_norms(theta.data()), 1, scale);
  SolveOutcome outcome;
  if (test_outliers) {
    outcome = solver.solve(theta.data());
  } else {
    const std::vector<bool> all(obs.size(), true);
    const auto s = solver.run(theta.data(), all, 0);
    outcome.inlier = all;
    outcome.statistic.assign(obs.size(), 0);
    outcome.iterations = static_cast<int>(s.iterations.size());
    outcome.converged = decltype(solver)::converged(s);
    outcome.message = s.message;
  }
  if (!outcome.converged)
    return make_error(Errc::not_converged, std::string(to_string(method)) +
                                               " refinement did not converge: " + outcome.message);

  const GeometryFn fn = [](const Eigen::VectorXd& t) {
    return detail::ellipsoid_geometry(expand_theta<kParams>(t));
  };
  const auto g = fn(theta);
  if (!g)
    return make_error(Errc::not_ellipsoid, std::string(to_string(method)) +
                                               " refinement left a non-ellipsoid (W not "
                                               "positive definite)");

  Calibration cal;
  cal.method = method;
  cal.summary.iterations = outcome.iterations;
  cal.summary.initial_rms_nT = initial_rms;
  std::vector<double> norms = solver.residual_norms(theta.data());
  cal.summary.final_rms_nT = rms_nT(norms, 1, scale, outcome.inlier);
  if (auto e = apply_rejection(cal, obs, outcome, norms, scale)) return *e;
  set_geometry(cal, *g, scale, opt);
  total_field_residuals(cal, obs);
  residual_stats(cal);

  std::optional<Eigen::MatrixXd> info;
  if (auto i = solver.information(theta.data(), outcome.inlier)) info = *i;
  refinement_uncertainty(cal, obs, info, theta, norms, outcome.inlier, 1, fn, scale, opt);
  warn_poorly_determined(cal, opt);
  return cal;
}

// Sum of squared weighted total-field residuals (in units of one reading) over the inliers.
double weighted_ss(const Calibration& cal, std::span<const Observation> obs) {
  double ss = 0;
  std::set<int> rejected(cal.rejected.begin(), cal.rejected.end());
  for (size_t i = 0; i < obs.size(); ++i)
    if (!rejected.count(static_cast<int>(i))) {
      const double r = cal.residuals_nT[i] * weight_of(obs[i]);
      ss += r * r;
    }
  return ss;
}

// Where `auto` could not test a larger model, the residuals are the only witness: far above
// what the readings' spread within poses and the instrument's rounding allow (a χ² test at
// 0.1 %, and over 3×), the model chosen does not fit, and the result is not usable.
void warn_misfit(Calibration& cal, std::span<const Observation> obs, int params,
                 const FitOptions& opt) {
  const std::set<int> rejected(cal.rejected.begin(), cal.rejected.end());
  const int inliers = static_cast<int>(obs.size() - rejected.size());
  const int dof = inliers - params;
  if (dof < 1 || cal.residuals_nT.size() != obs.size()) return;
  const double rounding = opt.resolution_nT ? *opt.resolution_nT / std::sqrt(12.0) : 0;
  double expected = 0, ss = 0;
  for (size_t i = 0; i < obs.size(); ++i) {
    if (rejected.count(static_cast<int>(i))) continue;
    const auto& o = obs[i];
    if (!o.spread_nT && rounding == 0) return;  // nothing to hold the residuals against
    const double spread = o.spread_nT.value_or(0) / std::sqrt(double(std::max(1, o.num_samples)));
    expected += (spread * spread + rounding * rounding) / inliers;
    ss += cal.residuals_nT[i] * cal.residuals_nT[i];
  }
  const double s2 = ss / dof;
  const double limit =
      boost::math::quantile(boost::math::complement(boost::math::chi_squared(dof), 1e-3)) / dof;
  if (!(expected > 0) || s2 <= limit * expected || s2 <= 9 * expected) return;
  const std::string name(to_string(cal.method));
  warn(cal, "model_misfit",
       "auto: " + name + "'s residuals, " + fmt(std::sqrt(s2), 2) + " nT per pose (RMS over " +
           std::to_string(dof) + " degrees of freedom), are " + fmt(std::sqrt(s2 / expected)) +
           "× what the readings' spread within poses and the instrument's resolution allow (" +
           fmt(std::sqrt(expected), 2) + " nT): " + name +
           " does not fit this sensor, and these poses cannot test a larger model; measure more "
           "poses or fit `ellipsoid`");
  cal.summary.usable = false;
  cal.summary.reasons.push_back("model_misfit: " + name + " residual " + fmt(std::sqrt(s2), 2) +
                                " nT per pose against " + fmt(std::sqrt(expected), 2) +
                                " nT expected");
}

// `auto`: outliers decided once, by the largest model the poses can determine; then sphere,
// diagonal and symmetric fitted to the same inliers and each larger one kept only when an F test
// says its extra parameters reduce the residuals beyond chance (at model_alpha).
Result<Calibration> fit_auto(std::span<const Observation> obs, double scale,
                             const FitOptions& opt) {
  struct Candidate {
    Method method;
    int params;
  };
  const Candidate candidates[] = {
      {Method::sphere, 4}, {Method::diagonal, 6}, {Method::ellipsoid, 9}};
  std::string excluded;
  int largest = -1;
  for (int c = 2; c >= 0 && largest < 0; --c) {
    FitOptions o = opt;
    o.method = candidates[c].method;
    if (count_poses(obs) < min_poses(o.method)) {
      excluded += std::string(to_string(o.method)) + " needs " +
                  std::to_string(min_poses(o.method)) + " poses; ";
      continue;
    }
    if (auto e = check_pose_information(obs, o)) {
      excluded += std::string(to_string(o.method)) + ": " + e->message + "; ";
      continue;
    }
    largest = c;
  }
  if (largest < 0) return make_error(Errc::degenerate, "auto: no model fits: " + excluded);
  auto outer = largest == 2   ? fit_shaped<9>(obs, scale, opt)
               : largest == 1 ? fit_shaped<6>(obs, scale, opt)
                              : fit_shaped<4>(obs, scale, opt);
  if (!outer) return outer;
  std::vector<Observation> inliers;
  std::set<int> rejected(outer->rejected.begin(), outer->rejected.end());
  for (size_t i = 0; i < obs.size(); ++i)
    if (!rejected.count(static_cast<int>(i))) inliers.push_back(obs[i]);
  std::optional<Calibration> chosen;
  int chosen_params = 0;
  double chosen_ss = 0;
  std::string why;
  int untested = -1;  // the first larger model too few poses leave untested
  for (int c = 0; c <= largest; ++c) {
    auto fit_c = c == largest ? outer
                 : c == 1     ? fit_shaped<6>(inliers, scale, opt, false)
                              : fit_shaped<4>(inliers, scale, opt, false);
    if (!fit_c) {
      why += std::string(to_string(candidates[c].method)) + " failed (" + fit_c.error().message +
             "); ";
      continue;
    }
    const double ss = c == largest ? weighted_ss(*fit_c, obs) : weighted_ss(*fit_c, inliers);
    if (!chosen) {
      chosen = *fit_c;
      chosen_params = candidates[c].params;
      chosen_ss = ss;
      continue;
    }
    const int n = static_cast<int>(inliers.size());
    const int extra = candidates[c].params - chosen_params, dof = n - candidates[c].params;
    if (dof < 1) {
      untested = c;
      why += std::string(to_string(candidates[c].method)) + " over " +
             std::string(to_string(chosen->method)) + ": not testable with " + std::to_string(n) +
             " poses (at least " + std::to_string(candidates[c].params + 1) + "); ";
      break;
    }
    const double f = std::max(0.0, (chosen_ss - ss) / extra) / std::max(ss / dof, 1e-300);
    const double p_value =
        boost::math::cdf(boost::math::complement(boost::math::fisher_f(extra, dof), f));
    const std::string test = std::string(to_string(candidates[c].method)) + " over " +
                             std::string(to_string(chosen->method)) + ": F(" +
                             std::to_string(extra) + ", " + std::to_string(dof) +
                             ") = " + fmt(f, 2) + ", p " +
                             (p_value < 1e-4 ? std::string("< 0.0001") : "= " + fmt(p_value, 4));
    if (p_value < opt.model_alpha) {
      why += test + " (kept); ";
      chosen = *fit_c;
      chosen_params = candidates[c].params;
      chosen_ss = ss;
    } else {
      why += test + " (not significant at " + fmt(100 * opt.model_alpha, 1) + " %); ";
    }
  }
  if (!chosen) return outer;
  if (chosen->method != outer->method) {
    // The outliers were decided by the larger model: carry them over, by their index in `obs`.
    Calibration& cal = *chosen;
    cal.rejected = outer->rejected;
    std::vector<double> full(obs.size(), 0);
    for (size_t i = 0, k = 0; i < obs.size(); ++i)
      full[i] = rejected.count(static_cast<int>(i))
                    ? cal.apply(obs[i].field_nT).norm() - cal.field_nT
                    : cal.residuals_nT[k++];
    cal.residuals_nT = full;
    for (const auto& w : outer->warnings)
      if (w.code == "outliers_rejected" || w.code == "outliers_not_tested")
        cal.warnings.insert(cal.warnings.begin(), w);
    cal.summary.num_inliers = outer->summary.num_inliers;
    cal.summary.num_outliers = outer->summary.num_outliers;
    cal.summary.initial_rms_nT = outer->summary.initial_rms_nT;
    cal.summary.iterations += outer->summary.iterations;
  }
  if (largest < 2)
    warn(*chosen, "model_limited",
         "auto: these poses cannot determine the symmetric ellipsoid" +
             std::string(largest < 1 ? " or the diagonal model" : "") + ", so " +
             std::string(to_string(chosen->method)) +
             " was fitted: a sensor with cross-axis terms" +
             (largest < 1 ? std::string(" or unequal scale factors") : std::string()) +
             " is then mis-corrected, which only residuals above the noise show (" +
             fmt(chosen->residual_rms_nT, 2) + " nT RMS here)");
  else if (untested >= 0)
    warn(*chosen, "model_limited",
         "auto: " + std::to_string(chosen->num_poses) + " poses cannot test the " +
             std::string(to_string(candidates[untested].method)) + " model (" +
             std::to_string(candidates[untested].params) + " parameters) against " +
             std::string(to_string(chosen->method)) + ", which needs at least " +
             std::to_string(candidates[untested].params + 1) + "; " +
             std::string(to_string(chosen->method)) + " was fitted (" +
             fmt(chosen->residual_rms_nT, 2) + " nT RMS residual)");
  if (largest < 2 || untested >= 0) warn_misfit(*chosen, obs, chosen_params, opt);
  chosen->model_choice = std::string(to_string(chosen->method)) + ": " + excluded + why;
  while (!chosen->model_choice.empty() &&
         (chosen->model_choice.back() == ' ' || chosen->model_choice.back() == ';'))
    chosen->model_choice.pop_back();
  return *chosen;
}

// Linear start for the vector model: h = K·vec(R) + b is linear in K = [m_k·A]_k and b; the
// rank-one factorisation of K then gives A and the unit field direction.
Eigen::VectorXd vector_start(std::span<const Observation> obs, double scale) {
  // The normal equations of the 30 linear unknowns, accumulated pose by pose (memory does not
  // grow with the readings; in normalised units they are well conditioned for any set that
  // passed the information gate).
  // A reading's three rows: row k is vec(R)ᵀ in columns 9k…9k+8 and 1 in column 27 + k. So the
  // normal matrix is three copies of Σ vec(R)·vec(R)ᵀ, with Σ vec(R) and the count beside them,
  // and only those sums are accumulated (the 30 × 30 product per reading was 29 % of a fit).
  Eigen::Matrix<double, 9, 9> rr = Eigen::Matrix<double, 9, 9>::Zero();
  Eigen::Matrix<double, 9, 1> r_sum = Eigen::Matrix<double, 9, 1>::Zero();
  Eigen::Matrix<double, 9, 3> ry = Eigen::Matrix<double, 9, 3>::Zero();
  Vec3 y_sum = Vec3::Zero();
  for (const auto& o : obs) {
    const Mat3 r = sensor_from_lab(*o.attitude);
    const Eigen::Map<const Eigen::Matrix<double, 9, 1>> vec_r(
        r.data());  // column-major: r(j,k) at j+3k
    const Vec3 y = o.field_nT / scale;
    rr.noalias() += vec_r.lazyProduct(vec_r.transpose());
    r_sum += vec_r;
    ry.noalias() += vec_r.lazyProduct(y.transpose());
    y_sum += y;
  }
  Eigen::Matrix<double, 30, 30> normal = Eigen::Matrix<double, 30, 30>::Zero();
  Eigen::Matrix<double, 30, 1> rhs;
  for (int k = 0; k < 3; ++k) {
    normal.block<9, 9>(9 * k, 9 * k) = rr;
    normal.block<9, 1>(9 * k, 27 + k) = r_sum;
    normal.block<1, 9>(27 + k, 9 * k) = r_sum.transpose();
    normal(27 + k, 27 + k) = double(obs.size());
    rhs.segment<9>(9 * k) = ry.col(k);
    rhs[27 + k] = y_sum[k];
  }
  const Eigen::Matrix<double, 30, 1> x = normal.completeOrthogonalDecomposition().solve(rhs);
  // K(row, j + 3k) = A(row, j)·u_k; column k of z holds vec(A·u_k).
  Eigen::Matrix<double, 9, 3> z;
  for (int k = 0; k < 3; ++k)
    for (int row = 0; row < 3; ++row)
      for (int j = 0; j < 3; ++j) z(row + 3 * j, k) = x[9 * row + j + 3 * k];
  Eigen::JacobiSVD<Eigen::Matrix<double, 9, 3>> svd(z, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Vec3 u = svd.matrixV().col(0);
  Eigen::Matrix<double, 9, 1> vec_a = svd.singularValues()[0] * svd.matrixU().col(0);
  Mat3 a = Eigen::Map<Mat3>(vec_a.data());
  if (a.determinant() < 0) {
    a = -a;
    u = -u;
  }
  Eigen::VectorXd theta(model::kVectorParams);
  for (int row = 0; row < 3; ++row)
    for (int j = 0; j < 3; ++j) theta[3 * row + j] = a(row, j);
  theta.segment<3>(9) = x.tail<3>();
  theta[12] = std::asin(std::clamp(u.z(), -1.0, 1.0));
  theta[13] = std::atan2(u.y(), u.x());
  return theta;
}

Result<Calibration> fit_vector(std::span<const Observation> obs, double scale,
                               const FitOptions& opt) {
  Eigen::VectorXd theta = vector_start(obs, scale);
  RobustSolver<model::VectorResidual, 3, model::kVectorParams> solver;
  solver.family_alpha = opt.outlier_alpha;
  solver.max_iterations = opt.max_iterations;
  solver.min_inliers = min_poses(Method::vector) + 1;
  solver.noise_floor = spread_sigma_nT(obs).value_or(0) / scale;
  reserve_large(solver.functors, obs.size());
  for (const auto& o : obs)
    solver.functors.push_back({o.field_nT / scale, sensor_from_lab(*o.attitude), weight_of(o)});
  const double initial_rms = rms_nT(solver.residual_norms(theta.data()), 3, scale);
  const auto outcome = solver.solve(theta.data());
  if (!outcome.converged)
    return make_error(Errc::not_converged,
                      "vector refinement did not converge: " + outcome.message);

  const GeometryFn fn = detail::vector_geometry;
  const auto g = fn(theta);
  if (!g)
    return make_error(Errc::not_converged,
                      "vector refinement left a singular or reflected sensor matrix");

  Calibration cal;
  cal.method = Method::vector;
  cal.summary.iterations = outcome.iterations;
  cal.summary.initial_rms_nT = initial_rms;
  std::vector<double> norms = solver.residual_norms(theta.data());
  cal.summary.final_rms_nT = rms_nT(norms, 3, scale, outcome.inlier);
  if (auto e = apply_rejection(cal, obs, outcome, norms, scale)) return *e;
  set_geometry(cal, *g, scale, opt);
  reserve_large(cal.residuals_nT, obs.size());
  for (size_t i = 0; i < obs.size(); ++i)
    cal.residuals_nT.push_back(norms[i] * scale / weight_of(obs[i]));
  residual_stats(cal);

  VectorSolution v;
  const Vec3 u = model::unit_field(theta[12], theta[13]);
  v.field_vector_nT = cal.field_nT * u;
  v.inclination_deg = theta[12] * kRadToDeg;
  v.declination_deg = std::remainder(theta[13] * kRadToDeg, 360.0);
  v.sensor_matrix = cal.matrix.inverse();
  // Polar decomposition A = P·Q: P symmetric (scale, non-orthogonality, soft iron), Q the rotation
  // of the sensor axes against the turntable — from W's polar factor, W = A⁻¹ = Qᵀ·P⁻¹ (the
  // rotation factor is unique, whichever side).
  auto mount_of = [&](const Eigen::VectorXd& th) -> std::optional<Mat3> {
    const auto gk = fn(th);
    if (!gk) return std::nullopt;
    const auto pd = polar_decomposition(gk->w_unit);
    if (!pd) return std::nullopt;
    return Mat3(pd->rotation.transpose());
  };
  if (auto m = mount_of(theta)) v.mount_rotation = *m;
  const Attitude q = attitude_from_rotation(v.mount_rotation);
  v.misalignment_deg = Vec3(q.roll_deg, q.pitch_deg, q.yaw_deg);
  cal.vector = v;

  std::optional<Eigen::MatrixXd> info;
  if (auto i = solver.information(theta.data(), outcome.inlier)) info = *i;
  if (auto cov =
          refinement_uncertainty(cal, obs, info, theta, norms, outcome.inlier, 3, fn, scale, opt)) {
    cal.sd.inclination_deg = std::sqrt(std::max(0.0, (*cov)(12, 12))) * kRadToDeg;
    // The mounting's sd: its small rotation Q₀ᵀ·Q(θ) about the table's axes, differentiated by
    // central differences in each parameter and carried through the covariance.
    Eigen::Matrix<double, 3, Eigen::Dynamic> j(3, theta.size());
    bool ok = true;
    for (Eigen::Index k = 0; k < theta.size() && ok; ++k) {
      const double h = 1e-6 * std::max(1.0, std::abs(theta[k]));
      Eigen::VectorXd up = theta, down = theta;
      up[k] += h;
      down[k] -= h;
      const auto qu = mount_of(up), qd = mount_of(down);
      ok = qu && qd;
      if (!ok) break;
      const Eigen::AngleAxisd au(Mat3(v.mount_rotation.transpose() * *qu));
      const Eigen::AngleAxisd ad(Mat3(v.mount_rotation.transpose() * *qd));
      j.col(k) = (au.angle() * au.axis() - ad.angle() * ad.axis()) / (2 * h);
    }
    if (ok) {
      const Mat3 cq = j * *cov * j.transpose();
      cal.vector->mount_sd_deg = cq.diagonal().cwiseMax(0).cwiseSqrt() * kRadToDeg;
    }
  }
  warn_poorly_determined(cal, opt);
  return cal;
}

Result<Calibration> fit_method(std::span<const Observation> obs, const FitOptions& opt) {
  if (auto why = opt.validate()) return make_error(Errc::bad_input, *why);
  if (auto e = check_pose_geometry(obs, opt.method)) return *e;
  if (auto e = check_pose_information(obs, opt)) return *e;
  const double scale = [&] {
    std::vector<double> norms;  // not kept through the fit: 8 MB at 10⁶ readings
    reserve_large(norms, obs.size());
    for (const auto& o : obs) norms.push_back(o.field_nT.norm());
    return median(std::move(norms));
  }();
  switch (opt.method) {
    case Method::paper:
      return fit_paper(obs, scale, opt);
    case Method::sphere:
      return fit_shaped<4>(obs, scale, opt);
    case Method::diagonal:
      return fit_shaped<6>(obs, scale, opt);
    case Method::ellipsoid:
      return fit_shaped<model::kEllipsoidParams>(obs, scale, opt);
    case Method::automatic:
      return fit_auto(obs, scale, opt);
    case Method::vector:
      return fit_vector(obs, scale, opt);
  }
  return make_error(Errc::unsupported, "unknown method");
}

// The sanity bounds of FitOptions: each failure a coded warning and a reason the result is not
// usable.
void check_sanity(Calibration& cal, const FitOptions& opt) {
  auto fail = [&](const std::string& code, const std::string& why) {
    warn(cal, code, why);
    cal.summary.reasons.push_back(why);
  };
  const Vec3 scales = Eigen::SelfAdjointEigenSolver<Mat3>(cal.matrix.transpose() * cal.matrix)
                          .eigenvalues()
                          .cwiseMax(0)
                          .cwiseSqrt();  // the singular values
  if (scales.minCoeff() < opt.min_scale || scales.maxCoeff() > opt.max_scale)
    fail("scale_out_of_range",
         "scale factors " + fmt(scales.minCoeff(), 3) + "–" + fmt(scales.maxCoeff(), 3) +
             " are outside " + fmt(opt.min_scale, 2) + "–" + fmt(opt.max_scale, 2) +
             ": the readings are not a magnetometer's, or the units are wrong");
  double cross = 0;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      if (r != c)
        cross = std::max(cross, std::abs(cal.matrix(r, c)) /
                                    std::max(1e-300, std::min(std::abs(cal.matrix(r, r)),
                                                              std::abs(cal.matrix(c, c)))));
  if (cross > opt.max_cross_axis)
    fail("cross_axis_large", "a cross-axis term is " + fmt(cross, 2) + "× its axes' scale (limit " +
                                 fmt(opt.max_cross_axis, 2) +
                                 "): the axes are swapped or the sensor is mounted wrongly");
  if (opt.expected_field_nT && !opt.reference_field_nT) {
    const double ratio = cal.field_nT / *opt.expected_field_nT;
    if (std::abs(ratio - 1) > opt.field_tolerance)
      fail("field_out_of_range", "the fitted total field " + fmt(cal.field_nT) + " nT is " +
                                     fmt(100 * (ratio - 1)) + " % from the site's " +
                                     fmt(*opt.expected_field_nT) + " nT (limit ±" +
                                     fmt(100 * opt.field_tolerance, 0) +
                                     " %): a disturbance, iron near the rig, or "
                                     "the wrong units");
  }
  cal.summary.usable = cal.summary.reasons.empty();
}

}  // namespace

std::string FitSummary::brief() const {
  std::ostringstream os;
  os << termination << ", " << iterations << " iterations, residual RMS " << fmt(initial_rms_nT, 2)
     << " → " << fmt(final_rms_nT, 2) << " nT, " << num_inliers << " inliers, " << num_outliers
     << " outliers, " << fmt(time_s * 1000, 1) << " ms: "
     << (usable ? std::string("usable") : "NOT usable (" + std::to_string(reasons.size()) + ")");
  return os.str();
}

Result<Calibration> fit(std::span<const Observation> obs, const FitOptions& opt) {
  const auto start = std::chrono::steady_clock::now();
  auto cal = fit_method(obs, opt);
  if (!cal) return cal;
  FitSummary& s = cal->summary;
  if (s.termination == "not run") s.termination = "converged";
  s.num_outliers = static_cast<int>(cal->rejected.size());
  s.num_inliers = static_cast<int>(obs.size()) - s.num_outliers;
  check_sanity(*cal, opt);
  s.time_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return cal;
}

}  // namespace magrig
