#pragma once
// The robust solver the ellipsoid and vector fits share: a Cauchy pass from a given start, then
// outliers decided by F tests against plain fits (the rule is in docs/method.md), then the plain
// maximum-likelihood solve on the inliers (the covariance then comes from information()).
// Internal to calib/.
#include <ceres/ceres.h>

#include <Eigen/Dense>
#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/fisher_f.hpp>
#include <cmath>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "calib/fit_support.hpp"
#include "calib/large_buffer.hpp"
#include "calib/models.hpp"
#include "calib/subset_search.hpp"

namespace magrig::detail {

// What the robust solver decided, observation by observation.
struct SolveOutcome {
  std::vector<bool> inlier;
  std::vector<double> statistic;  // per observation, in sd: sqrt(F) of its outlier test
  double threshold = 0;           // the same units, for the named poses' messages
  double kept_threshold = 0;      // the limit of a kept one's deletion test (α/n)
  std::string skipped;            // why no observation could be tested ("" when tested)
  int iterations = 0;
  bool converged = false;  // of the last solve
  std::string message;
  bool fitted = false;  // θ is the last solve's plain fit of `inlier`: nothing left to solve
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
  // The readings' own noise in one observation's residual (solver units), from the spread
  // within poses; 0 when not known. Pose means scatter at least this much (attitude errors and
  // drift only add), so a fit far below it was deflated by the choice of what it left out.
  double noise_floor = 0;
  // Below this quantile of its χ² the fit on the rest of step 5's set is too good for the
  // noise floor: deflated by the search (docs/method.md; at 5 % a rider design stayed 2.31×, at
  // 20 % a cell of DisplacedPoses lost ground).
  static constexpr double kDeflatedQuantile = 0.1;
  // Fewer denominator degrees of freedom than this and a deletion residual says nothing.
  static constexpr int kMinTestDof = 2;
  // Robust-fit residuals beyond this many robust sd are only candidates: each is then tested.
  static constexpr double kCandidateSd = 3.5;
  // Observations per Ceres residual block (each handed over as kParams + 1 rows: at 10⁶
  // readings and 256 a block, Ceres' dense Jacobian and its QR held 13 MB; 1 024, 3).
  static constexpr size_t kChunk = 1024;

  std::vector<double> residual_norms(const double* theta) const {
    std::vector<double> out;
    reserve_large(out, functors.size());
    const model::Pass<Functor> pass(theta);
    for (const auto& f : functors) {
      double r[kResiduals];
      pass.residual(f, r);
      out.push_back(Eigen::Map<Eigen::Matrix<double, kResiduals, 1>>(r).norm());
    }
    return out;
  }
  // Components of all residuals, for a per-axis robust sd.
  std::vector<double> residual_components(const double* theta) const {
    std::vector<double> out;
    reserve_large(out, functors.size() * kResiduals);
    const model::Pass<Functor> pass(theta);
    for (const auto& f : functors) {
      double r[kResiduals];
      pass.residual(f, r);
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

  using Jac = Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>;
  using Square = Eigen::Matrix<double, kParams, kParams>;
  using Small = Eigen::Matrix<double, kResiduals, kResiduals>;

  // One reading's JᵀJ added to `info`, and its leverage J·M⁻¹·Jᵀ: over the non-zero columns
  // only where the functor names them (the vector model: 6 of 14 a row, a third of the work).
  static void add_gram(Square& info, const Jac& j) {
    if constexpr (model::SparseRows<Functor>) {
      for (int a = 0; a < kResiduals; ++a)
        for (const int p : Functor::kRowColumns[a])
          for (const int q : Functor::kRowColumns[a]) info(p, q) += j(a, p) * j(a, q);
    } else {
      info += j.transpose().lazyProduct(j);  // not Eigen's GEMM: per reading, fixed size
    }
  }
  static Small leverage(const Jac& j, const Square& inv) {
    if constexpr (model::SparseRows<Functor>) {
      Small h;
      for (int a = 0; a < kResiduals; ++a)
        for (int b = 0; b <= a; ++b) {
          double sum = 0;
          for (const int p : Functor::kRowColumns[a]) {
            double row = 0;
            for (const int q : Functor::kRowColumns[b]) row += inv(p, q) * j(b, q);
            sum += j(a, p) * row;
          }
          h(a, b) = h(b, a) = sum;
        }
      return h;
    } else {
      return j.lazyProduct(inv.lazyProduct(j.transpose()).eval());
    }
  }

  // The information JᵀJ of the observations in `use` at θ (the inverse of the covariance per
  // unit variance), accumulated in the parameters' size.
  std::optional<Eigen::Matrix<double, kParams, kParams>> information(
      const double* theta, const std::vector<bool>& use) const {
    Eigen::Matrix<double, kParams, kParams> info = Eigen::Matrix<double, kParams, kParams>::Zero();
    Eigen::Matrix<double, kResiduals, 1> r;
    Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor> j;
    const model::Pass<Functor> pass(theta);
    for (size_t i = 0; i < functors.size(); ++i) {
      if (!use[i]) continue;
      if (!model::evaluate<Functor, kResiduals, kParams>(pass, functors[i], r, j))
        return std::nullopt;
      add_gram(info, j);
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
    // Two passes, the second re-evaluating, so that memory does not grow with the readings.
    Block r;
    Jac j;
    const model::Pass<Functor> pass(theta);
    Eigen::Matrix<double, kParams, kParams> info = Eigen::Matrix<double, kParams, kParams>::Zero();
    double ss = 0;
    int used = 0;
    for (size_t i = 0; i < functors.size(); ++i) {
      if (!model::evaluate<Functor, kResiduals, kParams>(pass, functors[i], r, j))
        return std::nullopt;
      if (!use[i]) continue;
      add_gram(info, j);
      ss += r.squaredNorm();
      ++used;
    }
    const int dof = used * kResiduals - kParams;
    if (dof - kResiduals < kMinTestDof) return std::nullopt;
    Eigen::LDLT<Eigen::Matrix<double, kParams, kParams>> ldlt(info);
    if (ldlt.info() != Eigen::Success) return std::nullopt;
    // M⁻¹ once, then each reading's leverage J·M⁻¹·Jᵀ as a product (a solve per reading cost a
    // fifth of a fit of 10⁶).
    const Eigen::Matrix<double, kParams, kParams> inv =
        ldlt.solve(Eigen::Matrix<double, kParams, kParams>::Identity());
    Tests out;
    reserve_large(out.f, functors.size());
    reserve_large(out.dof, functors.size());
    for (size_t i = 0; i < functors.size(); ++i) {
      model::evaluate<Functor, kResiduals, kParams>(pass, functors[i], r, j);
      const Small h = leverage(j, inv);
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
  double threshold_for(int d, double tests = 0) const {
    const boost::math::fisher_f dist(kResiduals, d);
    const double per_test = family_alpha / (tests > 0 ? tests : double(functors.size()));
    return std::sqrt(boost::math::quantile(boost::math::complement(dist, per_test)));
  }

  static void note(SolveOutcome& out, const ceres::Solver::Summary& s) {
    out.iterations += static_cast<int>(s.iterations.size());
    out.converged = converged(s);
    out.message = s.message;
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
    out.fitted = false;
    for (int round = 0; round < 6; ++round) {
      note(out, run(theta, set, 0));
      const auto tests = outlier_tests(theta, set);
      if (!tests) {
        out.skipped = "the fit on the remaining observations cannot test them";
        return std::vector<bool>(n, true);
      }
      std::vector<bool> next(n);
      // The quantile takes microseconds and the tests have two degrees of freedom between them.
      std::map<int, double> limits;
      const auto limit_for = [&](int dof) {
        auto [it, added] = limits.try_emplace(dof, 0.0);
        if (added) it->second = threshold_for(dof);
        return it->second;
      };
      for (size_t i = 0; i < n; ++i) {
        next[i] = tests->f[i] <= limit_for(tests->dof[i]);
        out.statistic[i] = tests->f[i];
      }
      int kept = static_cast<int>(std::count(next.begin(), next.end(), true));
      if (kept < min_inliers) {
        std::vector<std::pair<double, size_t>> by_excess;
        for (size_t i = 0; i < n; ++i)
          if (!next[i]) by_excess.push_back({tests->f[i] / limit_for(tests->dof[i]), i});
        std::sort(by_excess.begin(), by_excess.end());
        for (const auto& [excess, i] : by_excess)
          if (kept < min_inliers) {
            next[i] = true;
            ++kept;
          }
      }
      out.threshold = threshold_for(std::max(1, kept * kResiduals - kParams));
      out.kept_threshold = threshold_for(std::max(1, kept * kResiduals - kParams - kResiduals));
      if (next == set) {
        out.fitted = out.converged;  // θ is the plain fit of the set that stood
        return set;
      }
      set = next;
    }
    return set;
  }

  // Step 5's search and its null replicates (calib/subset_search.hpp).
  using Search = SubsetSearch<kResiduals, kParams>;
  using NullReplicates = typename Search::NullReplicates;
  static constexpr size_t kMaxSubsetObservations = Search::kMaxSubsetObservations;
  static double log_choose(int n, int k) { return Search::log_choose(n, k); }

  // The most observations step 5 deletes together: a fifth, never leaving fewer than min_inliers.
  static int joint_k_max(int n, int min_inliers) { return std::min(n / 5, n - min_inliers); }
  // The sizes k step 5 tests, ascending, above the `found` the one-at-a-time tests took, each
  // leaving the fit the degrees of freedom to test a member. From two: one observation is step
  // 3's test already. And at one the Bonferroni bound is nearly exact, P(score > s) ≈ e^-s, so
  // with k = 1 among the sizes their largest score's 1 − α percentile was about log(1/α)
  // whatever the larger sets did: a set of six at 10 σ among 30 (score 5.1) was reached by the
  // 105th of 199 replicates, and is taken without.
  static std::vector<int> joint_sizes(int n, int min_inliers, int found) {
    std::vector<int> sizes;
    for (int k = std::max(found + 1, 2); k <= joint_k_max(n, min_inliers); ++k)
      if ((n - k) * kResiduals - kParams - kResiduals >= kMinTestDof) sizes.push_back(k);
    return sizes;
  }
  // Observations up to which the joint test is made against null replicates (a replicate
  // costs one search: 1 ms at 18 observations of the vector; docs/method.md).
  static constexpr int kMaxReplicatedObservations = 40;
  // Nor for an α below 1/2 000 (FitOptions::outlier_alpha): 1/α − 1 replicates would be more
  // than a fit is worth; the Bonferroni bound then decides alone.
  static constexpr size_t kMaxReplicates = 1999;
  // A score at most this is not replicated (no rejection): beyond all 199 replicates it would
  // need each one's largest score below it, and at least 5 % of them are above
  // (NullReplicates.LargestScoreIsAboveThePrescreenOften), so 0.95¹⁹⁹ < 4·10⁻⁵. Most clean
  // sets score below it and pay for no replicate (at 2, 18 of 400 replicates of a 40-pose
  // ellipsoid were above).
  static constexpr double kLeastReplicatedScore = 1.5;

  // Where it is affordable, the likelihood-ratio test for k outlying observations (step 5 of
  // docs/method.md): the best set of k to delete, for each k above what the tests found, from
  // the most; taken when deleting it jointly passes the F test and each of its members, against
  // the fit on the rest, fails its own prediction test at α/k. The joint test: up to
  // kMaxReplicatedObservations, its score beyond the largest score over all sizes of every one
  // of 1/α − 1 null replicates of the search (a Monte Carlo test at α for all sizes together);
  // beyond, or when the score is beyond even the Bonferroni bound α/(C(n, k)·k_max) (no need to
  // replicate), that bound. The bound counts the C(n, k) overlapping sets as if independent:
  // at 30 observations six outliers at 10 σ passed the search's own 99th percentile and not
  // it. Three equal outliers inflate the noise of every fit that keeps one of them, and a
  // one-at-a-time rule can then stop at two; the joint search cannot be masked that way.
  void best_subset(double* theta, const Eigen::VectorXd& with_all, double ss_all,
                   SolveOutcome& out) const {
    const int n = static_cast<int>(functors.size());
    const int found = static_cast<int>(std::count(out.inlier.begin(), out.inlier.end(), false));
    const int k_max = joint_k_max(n, min_inliers);
    if (functors.size() > kMaxSubsetObservations || k_max <= found) return;
    Eigen::MatrixXd j(n * kResiduals, kParams);
    Eigen::VectorXd r(n * kResiduals);
    Eigen::Matrix<double, kResiduals, 1> ri;
    Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor> ji;
    for (int i = 0; i < n; ++i) {
      if (!model::evaluate<Functor, kResiduals, kParams>(functors[static_cast<size_t>(i)],
                                                         with_all.data(), ri, ji))
        return;
      j.middleRows(i * kResiduals, kResiduals) = ji;
      r.segment(i * kResiduals, kResiduals) = ri;
    }
    const Eigen::LDLT<Eigen::MatrixXd> info(j.transpose() * j);
    if (info.info() != Eigen::Success) return;
    const Eigen::MatrixXd h = j * info.solve(j.transpose());
    const std::vector<int> sizes = joint_sizes(n, min_inliers, found);
    if (sizes.empty()) return;
    // Two families of sets: first those forward selection grows (each size from the last, by
    // the member that adds most, then exchanges), then, where none of those is taken, the best the
    // search reaches (with concentration from random starts, which escapes masking: 30 poses,
    // six at 10 σ radially). Not the best alone: it can hold clean poses at the rim whose
    // deletion lets the fit bend towards outliers kept (60 poses, 12 at 10 σ in random
    // directions: a set of 11 with three clean ones scored above the nine true ones the
    // forward family took, 4.2× the oracle where they gave 1.01×). Either set of k drops the
    // sum of squares no more than the best, which the replicates search for, so the test
    // stays at α.
    std::vector<std::vector<int>> forward;
    const auto sets = Search::best_deletions(j, h, r, n, k_max, &forward);
    NullReplicates null(j, h, n, sizes);
    // 1/α − 1 replicates: a clean set's largest score beyond all of them in α of fits.
    const size_t replicates = static_cast<size_t>(std::ceil(1 / family_alpha - 1e-9)) - 1;
    const double ss_lin = r.squaredNorm();
    const auto take = [&](int k, const std::vector<int>& set) {
      const double log_choices = log_choose(n, k);
      const int dof = (n - k) * kResiduals - kParams;
      std::vector<bool> use(functors.size(), true);
      for (int i : set) use[static_cast<size_t>(i)] = false;
      Eigen::VectorXd candidate = with_all;
      SolveOutcome scratch;
      const double ss = plain_ss(candidate.data(), use, scratch);
      const double f = ((ss_all - ss) / (k * kResiduals)) / (ss / dof);
      const boost::math::fisher_f dist(k * kResiduals, dof);
      // Bonferroni over the C(n, k) sets and the k_max sizes tried.
      const double level = std::max(family_alpha * std::exp(-log_choices) / k_max, 1e-300);
      bool joint = f > boost::math::quantile(boost::math::complement(dist, level));
      if (!joint && n <= kMaxReplicatedObservations && replicates <= kMaxReplicates) {
        // Stops at the first replicate that reaches the data's score: a clean set's is reached
        // within a few, so only a set that stands out pays for all of them.
        const double score = Search::joint_score(Search::deletion_f(h, r, ss_lin, n, set), n, k);
        joint = score > kLeastReplicatedScore;
        for (size_t b = 0; joint && b < replicates; ++b) joint = null.at(b) < score;
      }
      if (!joint) return false;
      // Each member at α/k: the k are tested, not the n (that the set as a whole stands out
      // was the joint test's to say). Not more lenient: the set was chosen for its large
      // residuals, so the rest fit too well and a good pose in it looks worse than it is
      // (at 5 % per member, 60 poses with 2 displaced lost 9 good ones).
      const double limit = threshold_for(dof, k);
      const auto tests = outlier_tests(candidate.data(), use);
      if (!tests) return false;
      // Riders: where steps 3–4 found a set and this one adds poses to it, the search chose
      // the additions for their large residuals, so the rest can fit far better than the
      // readings' own noise allows, and a good pose then passes its test at α/k (30 poses with
      // 3 displaced by 30 σ: two good ones at 5.1 and 6.7 sd against an s² of 0.36 σ²). Where
      // the rest's s is below what the noise floor gives by chance (its χ² quantile), the
      // additions are judged against the floor instead. Not where step 5 found all of the set:
      // there a low s is the fit's luck with few degrees of freedom (18 poses, 7), and the
      // masked outliers it holds must still be taken.
      double deflated = 1;
      if (found > 0 && noise_floor > 0) {
        const boost::math::chi_squared chi(dof);
        const double s_rest = std::sqrt(ss / dof);
        if (s_rest < noise_floor * std::sqrt(boost::math::quantile(chi, kDeflatedQuantile) / dof))
          deflated = s_rest / noise_floor;
      }
      if (!std::all_of(set.begin(), set.end(), [&](int i) {
            const auto u = static_cast<size_t>(i);
            return tests->f[u] * (out.inlier[u] ? deflated : 1.0) > limit;  // an addition
          }))
        return false;
      out.iterations += scratch.iterations;
      out.inlier = use;
      for (int i = 0; i < n; ++i)
        out.statistic[static_cast<size_t>(i)] = tests->f[static_cast<size_t>(i)];
      out.threshold = limit;
      out.kept_threshold = threshold_for(std::max(1, dof - kResiduals));
      Eigen::Map<Eigen::VectorXd>(theta, kParams) = candidate;
      return true;
    };
    for (auto k = sizes.rbegin(); k != sizes.rend(); ++k)
      if (take(*k, forward[static_cast<size_t>(*k)])) return;
    for (auto k = sizes.rbegin(); k != sizes.rend(); ++k) {
      const auto& set = sets[static_cast<size_t>(*k)];
      if (set != forward[static_cast<size_t>(*k)] && take(*k, set)) return;
    }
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
      // Beyond the observations an exhaustive search covers, candidates are those beyond the
      // tests' own threshold where that is higher: a candidate within it passes its prediction
      // test and comes straight back, and that round (a plain fit and two passes of tests)
      // was a fifth of a fit of 10⁶ readings, where 460 clean ones lie beyond 3.5 sd.
      const double candidate_sd = n > kMaxSubsetObservations
                                      ? std::max(kCandidateSd, threshold_for(dof_all))
                                      : kCandidateSd;
      std::vector<bool> candidates(n);
      {
        const std::vector<double> norms = residual_norms(theta);  // not kept through the rounds
        for (size_t i = 0; i < n; ++i)
          candidates[i] = norms[i] <= candidate_sd * sigma * std::sqrt(double(kResiduals));
      }
      if (std::count(candidates.begin(), candidates.end(), true) < min_inliers)
        candidates.assign(n, true);
      out.inlier = settle(candidates, theta, out);
      const int k = static_cast<int>(std::count(out.inlier.begin(), out.inlier.end(), false));
      // A set found from the robust start must also explain the data jointly better than
      // keeping every observation: the F test of deleting those k together, at the level
      // Bonferroni-corrected for the C(n, k) sets of k that could have been chosen. Spurious
      // candidates of a clean set fail it; a masked group of outliers passes it by far. When it
      // fails, the classical procedure from all observations decides.
      Eigen::VectorXd with_all = robust_theta;
      double ss_all = 0;
      if (k > 0 || n <= kMaxSubsetObservations)
        ss_all = plain_ss(with_all.data(), std::vector<bool>(n, true), out);
      if (k > 0) {
        const double ss_set = plain_ss(theta, out.inlier, out);
        out.fitted = false;
        const int dof_set = (static_cast<int>(n) - k) * kResiduals - kParams;
        const double f = ((ss_all - ss_set) / (k * kResiduals)) / (ss_set / dof_set);
        const double log_choices = log_choose(static_cast<int>(n), k);
        const double level = std::max(family_alpha * std::exp(-log_choices), 1e-300);
        const boost::math::fisher_f dist(k * kResiduals, dof_set);
        if (!(f > boost::math::quantile(boost::math::complement(dist, level)))) {
          theta_vec = robust_theta;
          out.inlier = settle(std::vector<bool>(n, true), theta, out);
        }
      }
      if (n <= kMaxSubsetObservations) {
        best_subset(theta, with_all, ss_all, out);
        out.fitted = false;
      }
    }
    // The plain fit of the inliers, unless the last solve was just that (10⁶ readings: a pass
    // of two evaluations saved).
    if (!out.fitted) note(out, run(theta, out.inlier, 0));
    return out;
  }
};

}  // namespace magrig::detail
