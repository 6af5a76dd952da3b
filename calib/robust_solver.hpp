#pragma once
// The robust solver the ellipsoid and vector fits share: a Cauchy pass from a given start, then
// outliers decided by F tests against plain fits (the rule is in docs/method.md), then the plain
// maximum-likelihood solve on the inliers (the covariance then comes from information()).
// Internal to calib/.
#include <ceres/ceres.h>

#include <Eigen/Dense>
#include <algorithm>
#include <boost/math/distributions/fisher_f.hpp>
#include <cmath>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "calib/fit_support.hpp"
#include "calib/models.hpp"

namespace magrig::detail {

// What the robust solver decided, observation by observation.
struct SolveOutcome {
  std::vector<bool> inlier;
  std::vector<double> statistic;  // per observation, in sd: sqrt(F) of its outlier test
  double threshold = 0;           // the same units, for the named poses' messages
  std::string skipped;            // why no observation could be tested ("" when tested)
  int iterations = 0;
  bool converged = false;
  std::string message;
};

// Two-stage robust least squares: a Cauchy loss first so that an outlier pose cannot drag the fit,
// then rejection of poses beyond the threshold and a plain (maximum-likelihood) solve on the rest.
template <typename Functor, int kResiduals, int kParams>
struct RobustSolver {
  std::vector<Functor> functors;
  double sigma_floor = 1e-9;   // normalised units; keeps exact synthetic data from rejecting itself
  double family_alpha = 0.01;  // chance that a clean set loses an observation
  int max_iterations = 200;
  int min_inliers = 9;  // never reject below this many observations
  // Fewer denominator degrees of freedom than this and a deletion residual says nothing.
  static constexpr int kMinTestDof = 2;
  // Robust-fit residuals beyond this many robust sd are only candidates: each is then tested.
  static constexpr double kCandidateSd = 3.5;
  // Observations per Ceres residual block.
  static constexpr size_t kChunk = 256;

  std::vector<double> residual_norms(const double* theta) const {
    std::vector<double> out;
    out.reserve(functors.size());
    for (const auto& f : functors) {
      double r[kResiduals];
      f(theta, r);
      out.push_back(Eigen::Map<Eigen::Matrix<double, kResiduals, 1>>(r).norm());
    }
    return out;
  }
  // Components of all residuals, for a per-axis robust sd.
  std::vector<double> residual_components(const double* theta) const {
    std::vector<double> out;
    for (const auto& f : functors) {
      double r[kResiduals];
      f(theta, r);
      out.insert(out.end(), r, r + kResiduals);
    }
    return out;
  }

  // Robust per-component sd, corrected for the degrees of freedom the fit takes up (fitted
  // residuals are smaller than the noise by about sqrt((N − p)/N)).
  double dof_corrected_sd(const double* theta) const {
    const double n = double(functors.size()) * kResiduals;
    const double dof = std::max(1.0, n - kParams);
    return robust_sd(residual_components(theta)) * std::sqrt(n / dof);
  }

  // One Ceres solve of the observations in `use` from θ (updated), with a Cauchy loss of this
  // scale, or none when it is 0.
  ceres::Solver::Summary run(double* theta, const std::vector<bool>& use,
                             double cauchy_scale) const {
    ceres::Problem problem;
    std::vector<int> chunk;
    for (size_t i = 0; i <= functors.size(); ++i) {
      if (i < functors.size() && use[i]) chunk.push_back(static_cast<int>(i));
      if (chunk.size() == kChunk || (i == functors.size() && !chunk.empty())) {
        problem.AddResidualBlock(new model::ChunkCost<Functor, kResiduals, kParams>(
                                     functors.data(), std::move(chunk), cauchy_scale),
                                 nullptr, theta);
        chunk.clear();
      }
    }
    ceres::Solver::Options options;
    options.linear_solver_type = ceres::DENSE_QR;
    options.max_num_iterations = max_iterations;
    options.function_tolerance = 1e-12;
    options.parameter_tolerance = 1e-12;
    options.gradient_tolerance = 1e-14;
    options.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    // Keep the last accepted step in θ even if Ceres ends in FAILURE (see converged()).
    options.update_state_every_iteration = true;
    ceres::Solve(options, &problem, &summary);
    return summary;
  }

  using Outcome = SolveOutcome;

  // Whether a solve ended at a solution. At the minimum the trust-region model's predicted
  // decrease is round-off and may come out negative; Ceres then counts "invalid steps" and ends
  // in FAILURE although the point reached is the solution (its own comment says the value is
  // then usually usable): accepted when nothing got worse.
  static bool converged(const ceres::Solver::Summary& s) {
    if (s.IsSolutionUsable()) return s.termination_type != ceres::NO_CONVERGENCE;
    return s.termination_type == ceres::FAILURE &&
           s.message.find("consecutive invalid steps") != std::string::npos &&
           std::isfinite(s.final_cost) && s.final_cost <= s.initial_cost;
  }

  // The information JᵀJ of the observations in `use` at θ (the inverse of the covariance per
  // unit variance), accumulated in the parameters' size.
  std::optional<Eigen::Matrix<double, kParams, kParams>> information(
      const double* theta, const std::vector<bool>& use) const {
    Eigen::Matrix<double, kParams, kParams> info = Eigen::Matrix<double, kParams, kParams>::Zero();
    Eigen::Matrix<double, kResiduals, 1> r;
    Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor> j;
    for (size_t i = 0; i < functors.size(); ++i) {
      if (!use[i]) continue;
      if (!model::evaluate<Functor, kResiduals, kParams>(functors[i], theta, r, j))
        return std::nullopt;
      info += j.transpose() * j;
    }
    return info;
  }

  // The outlier test of each observation against a plain fit on `use` (at θ, linearised):
  // an observation in the fit by its deletion residual (judged against the fit made without
  // it, so that it cannot hide by bending the fit towards itself), one outside by its
  // prediction residual. Both are F(k, d)-distributed for an inlier under Gaussian noise
  // (k = residuals per observation; t² for k = 1). Returns sqrt(F) per observation and each
  // one's denominator degrees of freedom; empty when the fit leaves too few to test.
  struct Tests {
    std::vector<double> f;
    std::vector<int> dof;
  };
  std::optional<Tests> outlier_tests(const double* theta, const std::vector<bool>& use) const {
    using Block = Eigen::Matrix<double, kResiduals, 1>;
    using Jac = Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>;
    using Small = Eigen::Matrix<double, kResiduals, kResiduals>;
    // Two passes, the second re-evaluating, so that memory does not grow with the readings.
    Block r;
    Jac j;
    Eigen::Matrix<double, kParams, kParams> info = Eigen::Matrix<double, kParams, kParams>::Zero();
    double ss = 0;
    int used = 0;
    for (size_t i = 0; i < functors.size(); ++i) {
      if (!model::evaluate<Functor, kResiduals, kParams>(functors[i], theta, r, j))
        return std::nullopt;
      if (!use[i]) continue;
      info += j.transpose() * j;
      ss += r.squaredNorm();
      ++used;
    }
    const int dof = used * kResiduals - kParams;
    if (dof - kResiduals < kMinTestDof) return std::nullopt;
    Eigen::LDLT<Eigen::Matrix<double, kParams, kParams>> ldlt(info);
    if (ldlt.info() != Eigen::Success) return std::nullopt;
    Tests out;
    out.f.reserve(functors.size());
    out.dof.reserve(functors.size());
    for (size_t i = 0; i < functors.size(); ++i) {
      model::evaluate<Functor, kResiduals, kParams>(functors[i], theta, r, j);
      const Small h = j * ldlt.solve(j.transpose());
      if (use[i]) {
        const double d2 = r.dot((Small::Identity() - h).ldlt().solve(r));
        const int d = dof - kResiduals;
        const double s2 = std::max(ss - d2, 1e-300) / d;  // σ² without observation i
        out.f.push_back(std::sqrt(std::max(0.0, d2) / (kResiduals * s2)));
        out.dof.push_back(d);
      } else {
        const double d2 = r.dot((Small::Identity() + h).ldlt().solve(r));
        out.f.push_back(std::sqrt(std::max(0.0, d2) / (kResiduals * std::max(ss, 1e-300) / dof)));
        out.dof.push_back(dof);
      }
    }
    return out;
  }

  // The test's threshold in sd: sqrt of the F(k, d) quantile at 1 − α/n (Bonferroni over the
  // n observations tested, so that a clean set loses a pose in at most α of fits).
  double threshold_for(int d) const {
    const boost::math::fisher_f dist(kResiduals, d);
    const double per_test = family_alpha / double(functors.size());
    return std::sqrt(boost::math::quantile(boost::math::complement(dist, per_test)));
  }

  // Sum of squared residuals of the plain fit on `use` (θ updated to it).
  double plain_ss(double* theta, const std::vector<bool>& use, SolveOutcome& out) const {
    const auto s = run(theta, use, 0);
    out.iterations += static_cast<int>(s.iterations.size());
    double ss = 0;
    const auto norms = residual_norms(theta);
    for (size_t i = 0; i < norms.size(); ++i)
      if (use[i]) ss += norms[i] * norms[i];
    return ss;
  }

  // From `start`, each observation tested against the plain fit on the current set (a deletion
  // residual inside it, a prediction residual outside) and the set updated, until it stands
  // (each round is one plain fit). Never below min_inliers: the least extreme are kept.
  std::vector<bool> settle(std::vector<bool> set, double* theta, SolveOutcome& out) const {
    const size_t n = functors.size();
    for (int round = 0; round < 6; ++round) {
      const auto s = run(theta, set, 0);
      out.iterations += static_cast<int>(s.iterations.size());
      const auto tests = outlier_tests(theta, set);
      if (!tests) {
        out.skipped = "the fit on the remaining observations cannot test them";
        return std::vector<bool>(n, true);
      }
      std::vector<bool> next(n);
      std::vector<std::pair<double, size_t>> by_excess;
      // The quantile takes microseconds and the tests have two degrees of freedom between them.
      std::map<int, double> limits;
      for (size_t i = 0; i < n; ++i) {
        auto [it, added] = limits.try_emplace(tests->dof[i], 0.0);
        if (added) it->second = threshold_for(tests->dof[i]);
        const double limit = it->second;
        next[i] = tests->f[i] <= limit;
        out.statistic[i] = tests->f[i];
        by_excess.push_back({tests->f[i] / limit, i});
      }
      int kept = static_cast<int>(std::count(next.begin(), next.end(), true));
      std::sort(by_excess.begin(), by_excess.end());
      for (const auto& [excess, i] : by_excess)
        if (!next[i] && kept < min_inliers) {
          next[i] = true;
          ++kept;
        }
      out.threshold = threshold_for(std::max(1, kept * kResiduals - kParams));
      if (next == set) break;
      set = next;
    }
    return set;
  }

  Outcome solve(double* theta) const {
    Outcome out;
    const size_t n = functors.size();
    // Graduated robust pass: a Cauchy loss whose scale follows the robust sd of the residuals,
    // so that outliers cannot drag the fit from which they are judged.
    double sigma = std::max(dof_corrected_sd(theta), sigma_floor);
    for (int round = 0; round < 12; ++round) {
      const auto s1 = run(theta, std::vector<bool>(n, true), 3 * sigma);
      out.iterations += static_cast<int>(s1.iterations.size());
      const double next = std::max(dof_corrected_sd(theta), sigma_floor);
      const bool settled = next > 0.9 * sigma;
      sigma = std::min(sigma, next);
      if (settled) break;
    }
    out.inlier.assign(n, true);
    out.statistic.assign(n, 0);
    const int dof_all = static_cast<int>(n) * kResiduals - kParams;
    if (dof_all - kResiduals < kMinTestDof) {
      out.skipped = std::to_string(n) + " observations leave " + std::to_string(dof_all) +
                    " degrees of freedom, too few to tell an outlier from the fit; none tested";
    } else {
      Eigen::Map<Eigen::VectorXd> theta_vec(theta, kParams);
      const Eigen::VectorXd robust_theta = theta_vec;
      // Candidates from the robust fit and its robust scale: a group of equal outliers cannot
      // mask each other there, as they can in a plain fit that they have bent.
      const std::vector<double> norms = residual_norms(theta);
      std::vector<bool> candidates(n);
      for (size_t i = 0; i < n; ++i)
        candidates[i] = norms[i] <= kCandidateSd * sigma * std::sqrt(double(kResiduals));
      if (std::count(candidates.begin(), candidates.end(), true) < min_inliers)
        candidates.assign(n, true);
      out.inlier = settle(candidates, theta, out);
      const int k = static_cast<int>(std::count(out.inlier.begin(), out.inlier.end(), false));
      // A set found from the robust start must also explain the data jointly better than
      // keeping every observation: the F test of deleting those k together, at the level
      // Bonferroni-corrected for the C(n, k) sets of k that could have been chosen. Spurious
      // candidates of a clean set fail it; a masked group of outliers passes it by far. When it
      // fails, the classical procedure from all observations decides.
      if (k > 0) {
        Eigen::VectorXd with_all = robust_theta;
        const double ss_all = plain_ss(with_all.data(), std::vector<bool>(n, true), out);
        const double ss_set = plain_ss(theta, out.inlier, out);
        const int dof_set = (static_cast<int>(n) - k) * kResiduals - kParams;
        const double f = ((ss_all - ss_set) / (k * kResiduals)) / (ss_set / dof_set);
        double log_choices = std::lgamma(n + 1.0) - std::lgamma(k + 1.0) - std::lgamma(n - k + 1.0);
        const double level = std::max(family_alpha * std::exp(-log_choices), 1e-300);
        const boost::math::fisher_f dist(k * kResiduals, dof_set);
        if (!(f > boost::math::quantile(boost::math::complement(dist, level)))) {
          theta_vec = robust_theta;
          out.inlier = settle(std::vector<bool>(n, true), theta, out);
        }
      }
    }
    const auto s2 = run(theta, out.inlier, 0);
    out.iterations += static_cast<int>(s2.iterations.size());
    out.converged = converged(s2);
    out.message = s2.message;
    return out;
  }
};

}  // namespace magrig::detail
