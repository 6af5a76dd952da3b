// Fits on data with the disturbances of a real rig — a few poses displaced (a bumped probe, keys
// walking past), radially or in any direction, by 10 to 1 000 σ — against an independent
// oracle: a maximum-likelihood fit written here (Gauss–Newton with numerical derivatives, no
// Ceres, no calib/ model code) on the true inliers only. The calibration must come within 1.25×
// the oracle's validation error, whatever the displacement; on clean data it may lose a pose
// in at most 1 % of fits, and its sd must still match the Cramér–Rao bound.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <numeric>
#include <random>

#include "calib/attitude.hpp"
#include "calib/calibration.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/fit_support.hpp"
#include "calib/pose_planning.hpp"
#include "calib/robust_solver.hpp"
#include "ml_oracle.hpp"
#include "sim/physics.hpp"

using namespace magrig;
using magrig::testing::EllipsoidOracle;
using magrig::testing::gauss_newton;
using magrig::testing::numerical_jacobian;
using magrig::testing::sym;

namespace {

constexpr double kSigma = 1.0;  // nT per axis, one reading
constexpr int kReadings = 4;
const double kPoseSigma = kSigma / std::sqrt(double(kReadings));

// With `jacobian`, also the residuals and their Jacobian at the optimum (for the
// best-subset test below).
EllipsoidOracle fit_ellipsoid_oracle(const std::vector<Observation>& obs, const sim::SensorModel& s,
                                     double field, Eigen::MatrixXd* jacobian = nullptr,
                                     Eigen::VectorXd* residual = nullptr) {
  return magrig::testing::fit_ellipsoid_oracle(obs, s.sensor_matrix, s.offset_nT, field, jacobian,
                                               residual);
}

using magrig::testing::VectorOracle;
VectorOracle fit_vector_oracle(const std::vector<Observation>& obs, const sim::SensorModel& s,
                               const Vec3& m, Eigen::MatrixXd* jacobian = nullptr,
                               Eigen::VectorXd* residual = nullptr) {
  return magrig::testing::fit_vector_oracle(obs, s.sensor_matrix, s.offset_nT, m, jacobian,
                                            residual);
}

double calibration_error(const Calibration& cal, const Vec3& h, const Attitude& att) {
  if (cal.method == Method::vector)
    return (cal.apply(h) - sensor_from_lab(att) * cal.vector->field_vector_nT).norm();
  return cal.apply(h).norm() - cal.field_nT;
}

enum class Direction { radial, random };

struct Case {
  Method method;
  int poses;
  int displaced;
  double displacement_sigma;  // in sd of one pose's mean
  Direction direction;
};

struct Outcome {
  double ratio = 0;  // validation RMS / the oracle's on the true inliers
  int failures = 0, trials = 0;
  double rejected_true = 0, rejected_false = 0;  // per fit
  double worst_trial = 0;                        // the largest ratio of one trial
};

// One trial of a case: a random sensor, its poses, `displaced` of them moved.
struct Trial {
  sim::SensorModel sensor;
  std::vector<Observation> obs, inliers;
  std::vector<bool> displaced;
};
Trial make_trial(const Case& c, const std::vector<Attitude>& attitudes, const Vec3& m,
                 std::mt19937_64& rng) {
  Trial t;
  t.sensor = sim::random_sensor(rng);
  for (int i = 0; i < c.poses; ++i)
    t.obs.push_back(sim::measure_pose(t.sensor, m, attitudes[static_cast<size_t>(i)], kSigma,
                                      kReadings, rng, i));
  std::vector<int> order(static_cast<size_t>(c.poses));
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  t.displaced.assign(static_cast<size_t>(c.poses), false);
  std::normal_distribution<double> g(0, 1);
  for (int k = 0; k < c.displaced; ++k) {
    const auto i = static_cast<size_t>(order[static_cast<size_t>(k)]);
    Vec3 dir = c.direction == Direction::radial ? (t.obs[i].field_nT - t.sensor.offset_nT)
                                                : sim::draw_xyz([&] { return g(rng); });
    // Away from or towards the centre, as a nearby magnet would either way.
    const double sign = c.direction == Direction::radial && (k % 2) ? -1 : 1;
    t.obs[i].field_nT += sign * c.displacement_sigma * kPoseSigma * dir.normalized();
    t.displaced[i] = true;
  }
  for (size_t i = 0; i < t.obs.size(); ++i)
    if (!t.displaced[i]) t.inliers.push_back(t.obs[i]);
  return t;
}

Outcome run(const Case& c, int trials, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  const auto attitudes = spread_attitudes(c.poses, {60, 60}, m, seed);
  const auto validation = spread_attitudes(36, {60, 60}, m, seed + 1);
  double ss_fit = 0, ss_oracle = 0;
  Outcome out;
  for (int t = 0; t < trials; ++t) {
    auto [sensor, obs, inliers, displaced] = make_trial(c, attitudes, m, rng);
    FitOptions opt;
    opt.method = c.method;
    opt.reference_field_nT = m.norm();
    ++out.trials;
    auto cal = fit(obs, opt);
    if (!cal) {
      ++out.failures;
      continue;
    }
    for (int r : cal->rejected)
      (displaced[static_cast<size_t>(r)] ? out.rejected_true : out.rejected_false) += 1;
    const auto e_oracle = fit_ellipsoid_oracle(inliers, sensor, m.norm());
    const auto v_oracle = fit_vector_oracle(inliers, sensor, m);
    double trial_fit = 0, trial_oracle = 0;
    for (const auto& a : validation) {
      const Vec3 h = sim::true_reading(sensor, m, a);
      trial_fit += std::pow(calibration_error(*cal, h, a), 2);
      trial_oracle += std::pow(c.method == Method::vector ? v_oracle.validation_error(h, a)
                                                          : e_oracle.validation_error(h, a),
                               2);
    }
    ss_fit += trial_fit;
    ss_oracle += trial_oracle;
    out.worst_trial = std::max(out.worst_trial, std::sqrt(trial_fit / trial_oracle));
  }
  out.ratio = std::sqrt(ss_fit / ss_oracle);
  out.rejected_true /= trials;
  out.rejected_false /= trials;
  return out;
}

const char* name(Direction d) {
  return d == Direction::radial ? "radial" : "random";
}

}  // namespace

class DisplacedPoses : public ::testing::TestWithParam<Method> {};

TEST_P(DisplacedPoses, WithinAQuarterOfTheOracleOnTheTrueInliers) {
  const Method method = GetParam();
  std::uint64_t seed = 100;
  for (int poses : {18, 30, 60})
    for (int displaced : {2, poses / 5})
      for (double amount : {10.0, 30.0, 100.0, 1000.0})
        for (Direction d : {Direction::radial, Direction::random}) {
          const Case c{method, poses, displaced, amount, d};
          const auto r = run(c, 12, ++seed);
          std::printf(
              "%-9s %2d poses, %2d displaced %6.0f σ %-6s: RMS %.3f× oracle (worst trial "
              "%.2f×), %.2f of %d rejected, %.2f false, %d failed\n",
              std::string(to_string(method)).c_str(), poses, displaced, amount, name(d), r.ratio,
              r.worst_trial, r.rejected_true, displaced, r.rejected_false, r.failures);
          EXPECT_EQ(r.failures, 0) << poses << " poses, " << displaced << " displaced";
          // Where the 1.25× is met today (docs/method.md has the whole table): `vector`
          // everywhere; `ellipsoid` from 30 σ radially and radially from 30 poses, from 30 σ in
          // any direction from 30 poses, everything at 60 poses and at 1 000 σ. Below,
          // DisplacedPosesLimit shows that no rule at 1 % false rejections meets it either (the
          // total field sees only the radial part of a displacement: in a random direction, any
          // size from 0 up).
          const bool claimed = method == Method::vector || poses >= 60 || amount >= 1000 ||
                               (amount >= 30 && (d == Direction::radial || poses >= 30)) ||
                               (d == Direction::radial && poses >= 30);
          if (claimed) {
            EXPECT_LT(r.ratio, 1.25) << to_string(method) << ", " << poses << " poses, "
                                     << displaced << " displaced by " << amount << " σ " << name(d);
          }
          // Everywhere: never the 100× of a fit that did not reject.
          EXPECT_LT(r.ratio, 6.0) << to_string(method) << ", " << poses << " poses, " << displaced
                                  << " displaced by " << amount << " σ " << name(d);
        }
}

INSTANTIATE_TEST_SUITE_P(Methods, DisplacedPoses,
                         ::testing::Values(Method::ellipsoid, Method::vector),
                         [](const auto& info) { return std::string(to_string(info.param)); });

// Swamping (issue 23): `ellipsoid` at 30 poses with 3 displaced by 30 σ radially, over 400 random
// designs (one trial each) against the oracle on the true inliers: pooled within 1.25× and no
// single design above 2× — the rule must not trade good poses for bad. The same designs' clean
// sets (the same sensor and noise, nothing displaced) set the floor of what false rejections
// alone lose: the displaced three may cost at most twice as many good poses (before step 5's
// additions were judged against the noise floor: 31 against 5). MAGRIG_DESIGNS and MAGRIG_SEED0
// (5000) choose others; docs/method.md has 1 600 of them.
TEST(Swamping, ThreeDisplacedOfThirtyNoDesignAboveTwiceNorGoodPosesLostBeyondTheCleanFloor) {
  const int designs =
      std::getenv("MAGRIG_DESIGNS") ? std::atoi(std::getenv("MAGRIG_DESIGNS")) : 400;
  const int seed0 = std::getenv("MAGRIG_SEED0") ? std::atoi(std::getenv("MAGRIG_SEED0")) : 5000;
  const Case c{Method::ellipsoid, 30, 3, 30.0, Direction::radial};
  Case clean_case = c;
  clean_case.displaced = 0;
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  FitOptions opt;
  opt.reference_field_nT = m.norm();
  double worst = 0, pooled_fit = 0, pooled_oracle = 0;
  int kept_displaced = 0, lost_good = 0, lost_clean = 0;
  for (int k = 0; k < designs; ++k) {
    const auto seed = static_cast<std::uint64_t>(seed0 + k);
    const auto attitudes = spread_attitudes(c.poses, {60, 60}, m, seed);
    const auto validation = spread_attitudes(36, {60, 60}, m, seed + 1);
    std::mt19937_64 rng(seed), clean_rng(seed);
    const Trial t = make_trial(c, attitudes, m, rng);
    const auto cal = fit(t.obs, opt);
    ASSERT_TRUE(cal) << cal.error().message;
    const auto oracle = fit_ellipsoid_oracle(t.inliers, t.sensor, m.norm());
    double ss_fit = 0, ss_oracle = 0;
    for (const auto& a : validation) {
      const Vec3 h = sim::true_reading(t.sensor, m, a);
      ss_fit += std::pow(calibration_error(*cal, h, a), 2);
      ss_oracle += std::pow(oracle.validation_error(h, a), 2);
    }
    pooled_fit += ss_fit;
    pooled_oracle += ss_oracle;
    const double ratio = std::sqrt(ss_fit / ss_oracle);
    int rejected_good = 0, rejected_displaced = 0;
    for (int r : cal->rejected)
      (t.displaced[static_cast<size_t>(r)] ? rejected_displaced : rejected_good)++;
    kept_displaced += c.displaced - rejected_displaced;
    lost_good += rejected_good;
    const Trial clean = make_trial(clean_case, attitudes, m, clean_rng);
    const auto clean_cal = fit(clean.obs, opt);
    ASSERT_TRUE(clean_cal) << clean_cal.error().message;
    lost_clean += static_cast<int>(clean_cal->rejected.size());
    if (ratio > 1.5 || std::getenv("MAGRIG_DESIGNS"))
      std::printf(
          "design %d: %.2f× the oracle, %d of %d displaced rejected, %d good lost (%zu "
          "clean)\n",
          k, ratio, rejected_displaced, c.displaced, rejected_good, clean_cal->rejected.size());
    worst = std::max(worst, ratio);
    EXPECT_LE(ratio, 2.0) << "design " << k << ": " << rejected_displaced << " of " << c.displaced
                          << " displaced rejected, " << rejected_good << " good lost";
  }
  const double pooled = std::sqrt(pooled_fit / pooled_oracle);
  std::printf(
      "%d designs: pooled %.3f× the oracle, worst %.2f×; %d displaced kept, %d good lost "
      "(their clean sets: %d)\n",
      designs, pooled, worst, kept_displaced, lost_good, lost_clean);
  EXPECT_LE(pooled, 1.25);
  EXPECT_EQ(kept_displaced, 0);
  EXPECT_LE(lost_good, 2 * lost_clean + 2);
}

// The rider rule's own evidence is the spread within poses: the design of the 1 600 that was
// 2.48× (S = 20000, design 49: two good poses deleted beside the three displaced) keeps its
// good poses with the spreads, and without them (a CSV of pose means) is fitted as before.
TEST(Swamping, RidersAreKeptOnlyWhereTheSpreadWithinPosesSaysTheRestFitsTooWell) {
  const Case c{Method::ellipsoid, 30, 3, 30.0, Direction::radial};
  const std::uint64_t seed = 20049;
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  std::mt19937_64 rng(seed);
  const Trial t = make_trial(c, spread_attitudes(c.poses, {60, 60}, m, seed), m, rng);
  FitOptions opt;
  opt.reference_field_nT = m.norm();
  const auto good_lost = [&](const std::vector<Observation>& obs) {
    const auto cal = fit(obs, opt);
    EXPECT_TRUE(cal) << cal.error().message;
    int displaced = 0, good = 0;
    for (int r : cal->rejected) (t.displaced[static_cast<size_t>(r)] ? displaced : good)++;
    EXPECT_EQ(displaced, 3);
    return good;
  };
  EXPECT_EQ(good_lost(t.obs), 0);
  std::vector<Observation> means = t.obs;
  for (auto& o : means) o.spread_nT.reset();
  EXPECT_EQ(good_lost(means), 2);
}

// Clean data: a pose lost in at most 1 % of fits (the Bonferroni level), from 12 poses up.
// MAGRIG_TRIALS=4000 measures it more closely than the 400 the suite runs.
TEST(CleanPoses, FalseRejectionsAtMostOnePercent) {
  for (Method method : {Method::ellipsoid, Method::vector})
    for (int poses : {12, 18, 30}) {
      std::mt19937_64 rng(7 + poses);
      const sim::SiteField site;
      const Vec3 m = site.vector_lab_nT();
      const auto attitudes = spread_attitudes(poses, {60, 60}, m, 3);
      int lost = 0, close_calls = 0;
      const int trials =
          std::getenv("MAGRIG_TRIALS") ? std::atoi(std::getenv("MAGRIG_TRIALS")) : 400;
      for (int t = 0; t < trials; ++t) {
        const auto sensor = sim::random_sensor(rng);
        std::vector<Observation> obs;
        for (int i = 0; i < poses; ++i)
          obs.push_back(sim::measure_pose(sensor, m, attitudes[static_cast<size_t>(i)], kSigma,
                                          kReadings, rng, i));
        FitOptions opt;
        opt.method = method;
        opt.reference_field_nT = m.norm();
        auto cal = fit(obs, opt);
        ASSERT_TRUE(cal) << cal.error().message;
        lost += !cal->rejected.empty();
        close_calls += std::any_of(cal->warnings.begin(), cal->warnings.end(),
                                   [](const auto& w) { return w.code == "outlier_close_calls"; });
      }
      std::printf("%-9s clean, %2d poses: a pose rejected in %d of %d fits, a close call in %d\n",
                  std::string(to_string(method)).c_str(), poses, lost, trials, close_calls);
      // At p = 0.01 the binomial's 99th percentile: 9 of 400; for other counts its normal
      // approximation, np + 2.33·sqrt(np(1 − p)) + 1.
      const double np = 0.01 * trials;
      const int limit = trials == 400 ? 9 : static_cast<int>(np + 2.33 * std::sqrt(np * 0.99) + 1);
      EXPECT_LE(lost, limit) << to_string(method) << ", " << poses << " poses";
    }
}

// A decision that noise could have turned is named: one pose of 18 pushed out radially in steps
// of a tenth of its σ, the warning names it, with its statistic, on both sides of the step where
// it is first rejected, and neither when it is where it belongs nor far beyond.
TEST(CloseCalls, APoseNearItsLimitIsNamedOnEitherSideOfTheDecision) {
  std::mt19937_64 rng(41);
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  const auto sensor = sim::random_sensor(rng);
  std::vector<Observation> clean;
  int i = 0;
  for (const auto& a : spread_attitudes(18, {60, 60}, m, 3))
    clean.push_back(sim::measure_pose(sensor, m, a, kSigma, kReadings, rng, i++));
  constexpr int kPose = 5;
  const Vec3 radial = (clean[kPose].field_nT - sensor.offset_nT).normalized();
  const auto at = [&](double displaced_sd) {
    auto obs = clean;
    obs[kPose].field_nT += displaced_sd * kPoseSigma * radial;
    FitOptions opt;
    opt.reference_field_nT = m.norm();
    auto cal = fit(obs, opt);
    EXPECT_TRUE(cal) << cal.error().message;
    struct {
      bool rejected = false, named = false;
      std::string message;
    } seen;
    if (!cal) return seen;
    seen.rejected = std::count(cal->rejected.begin(), cal->rejected.end(), kPose) > 0;
    for (const auto& w : cal->warnings)
      if (w.code == "outlier_close_calls") {
        seen.message = w.message;
        seen.named = w.message.find("(pose " + std::to_string(kPose) + ")") != std::string::npos;
      }
    return seen;
  };
  double first_rejected = -1;
  for (int step = 0; step <= 200 && first_rejected < 0; ++step)
    if (at(0.1 * step).rejected) first_rejected = 0.1 * step;
  ASSERT_GT(first_rejected, 2.0) << "never rejected, or at once";
  const auto before = at(first_rejected - 0.1), after = at(first_rejected);
  EXPECT_FALSE(before.rejected);
  EXPECT_TRUE(before.named) << "kept at " << first_rejected - 0.1 << " σ: " << before.message;
  EXPECT_TRUE(after.named) << "rejected at " << first_rejected << " σ: " << after.message;
  EXPECT_NE(after.message.find("rejected at"), std::string::npos) << after.message;
  EXPECT_FALSE(at(0).named) << at(0).message;
  EXPECT_FALSE(at(2 * first_rejected).named) << at(2 * first_rejected).message;
  std::printf("pose %d first rejected at %.1f σ; just before: %s\n", kPose, first_rejected,
              before.message.c_str());
}

// The reported sd still matches the Cramér–Rao bound (not collapsed by false rejections).
TEST(CleanPoses, ReportedSdMatchesTheBound) {
  for (int poses : {12, 18}) {
    std::mt19937_64 rng(21 + poses);
    const sim::SiteField site;
    const Vec3 m = site.vector_lab_nT();
    const auto sensor = sim::random_sensor(rng);
    const auto attitudes = spread_attitudes(poses, {60, 60}, m, 5);
    PoseSetTruth truth{m, sensor.sensor_matrix, sensor.offset_nT, kSigma, kReadings};
    const auto crb = predict_uncertainty(attitudes, truth, Method::ellipsoid, m.norm());
    ASSERT_TRUE(crb);
    Vec3 sum_sq = Vec3::Zero();
    int n = 0;
    for (int t = 0; t < 300; ++t) {
      std::vector<Observation> obs;
      for (int i = 0; i < poses; ++i)
        obs.push_back(sim::measure_pose(sensor, m, attitudes[static_cast<size_t>(i)], kSigma,
                                        kReadings, rng, i));
      FitOptions opt;
      opt.reference_field_nT = m.norm();
      auto cal = fit(obs, opt);
      ASSERT_TRUE(cal);
      if (!cal->sd.available) continue;
      sum_sq += cal->sd.offset_nT.cwiseProduct(cal->sd.offset_nT);
      ++n;
    }
    const Vec3 rms_sd = (sum_sq / n).cwiseSqrt();
    for (int k = 0; k < 3; ++k) {
      const double ratio = rms_sd[k] / crb->offset_nT[k];
      std::printf("%2d poses: reported sd(offset %c) / CRB = %.3f\n", poses, "xyz"[k], ratio);
      EXPECT_GT(ratio, 1 / 1.1);
      EXPECT_LT(ratio, 1.1);
    }
  }
}

namespace {

// The best that any rule can do at the 10 σ with 3 of 18 poses displaced, given the
// clean-data bound of 1 % false rejections: the likelihood-ratio test for k outlying poses
// (mean shifts), told k. For every set S of k poses, the drop in the ML fit's sum of squares
// when S is deleted (linearised at the fit on all: r_Sᵀ(I − H_SS)⁻¹r_S) as an F ratio; the
// largest over the C(n, k) sets; a threshold set at the 99th percentile of that largest F over
// clean trials (so the rule loses a pose in exactly 1 % of clean fits, whatever its
// distribution); above it S is deleted and the ML fit made on the rest.
struct BestSubset {
  double f = 0;
  std::vector<int> set;
};
BestSubset best_subset(const Eigen::MatrixXd& j, const Eigen::VectorXd& r, int per_pose, int k) {
  const int n = static_cast<int>(r.size()) / per_pose;
  const long p = j.cols();
  const Eigen::MatrixXd h = j * (j.transpose() * j).ldlt().solve(j.transpose());
  const double ss = r.squaredNorm();
  const double dof_rest = double(r.size() - p - k * per_pose);
  BestSubset best;
  std::vector<int> set(static_cast<size_t>(k));
  std::iota(set.begin(), set.end(), 0);
  const long rows = k * per_pose;
  // Storage of fixed largest size (up to 6 poses of 3 residuals): no allocation per set, of
  // which 30 poses have 593 775 of 6.
  constexpr int kMaxRows = 18;
  if (rows > kMaxRows) {
    ADD_FAILURE() << "best_subset holds at most " << kMaxRows << " rows";
    return {};
  }
  using Block = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxRows, kMaxRows>;
  Block hs(rows, rows);
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxRows, 1> rs(rows);
  do {
    for (long a = 0; a < rows; ++a) {
      const long ia = set[static_cast<size_t>(a / per_pose)] * per_pose + a % per_pose;
      rs[a] = r[ia];
      for (long b = 0; b < rows; ++b)
        hs(a, b) = h(ia, set[static_cast<size_t>(b / per_pose)] * per_pose + b % per_pose);
    }
    const Block i_minus_h = Block::Identity(rows, rows) - hs;
    const double drop = rs.dot(i_minus_h.ldlt().solve(rs));
    const double f = (drop / double(rows)) / (std::max(ss - drop, 1e-300) / dof_rest);
    if (f > best.f) best = {f, set};
  } while (magrig::detail::next_subset(set, n));
  return best;
}

// The largest F over the sets of c.displaced poses, at the ML fit on all of the trial's poses.
BestSubset largest_f(const Case& c, const Trial& t, const Vec3& m) {
  Eigen::MatrixXd j;
  Eigen::VectorXd r;
  if (c.method == Method::vector)
    fit_vector_oracle(t.obs, t.sensor, m, &j, &r);
  else
    fit_ellipsoid_oracle(t.obs, t.sensor, m.norm(), &j, &r);
  return best_subset(j, r, c.method == Method::vector ? 3 : 1, c.displaced);
}

// The rule's threshold: the 99th percentile of the largest F over clean sets of this case's
// method, poses and attitudes (seeded by the case, so the same for every displacement).
double clean_threshold(const Case& c, int clean_trials, std::uint64_t design) {
  std::mt19937_64 rng(7000 + c.poses * 10 + c.displaced + (c.method == Method::vector ? 1 : 0));
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  const auto attitudes = spread_attitudes(c.poses, {60, 60}, m, design);
  Case clean = c;
  clean.displaced = 0;
  std::vector<double> f;
  for (int t = 0; t < clean_trials; ++t)
    f.push_back(largest_f(c, make_trial(clean, attitudes, m, rng), m).f);
  std::sort(f.begin(), f.end());
  return f[static_cast<size_t>(0.99 * clean_trials)];
}

struct LimitOutcome {
  double ideal = 0, ours = 0;  // validation RMS / the oracle's on the true inliers
  int caught = 0;              // trials where the rule deleted exactly the displaced poses
};

// On the same displaced sets: that rule's validation RMS and the calibration's, each over the
// oracle's on the true inliers.
LimitOutcome compare_with_best_subset(const Case& c, double threshold, int trials,
                                      std::uint64_t seed, std::uint64_t design) {
  std::mt19937_64 rng(seed);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  const auto attitudes = spread_attitudes(c.poses, {60, 60}, m, design);
  const auto validation = spread_attitudes(36, {60, 60}, m, design + 1);
  const bool vector = c.method == Method::vector;
  double ss_rule = 0, ss_ours = 0, ss_oracle = 0;
  LimitOutcome out;
  for (int t = 0; t < trials; ++t) {
    const Trial trial = make_trial(c, attitudes, m, rng);
    const BestSubset s = largest_f(c, trial, m);
    std::vector<Observation> kept;
    for (size_t i = 0; i < trial.obs.size(); ++i)
      if (s.f <= threshold ||
          std::find(s.set.begin(), s.set.end(), static_cast<int>(i)) == s.set.end())
        kept.push_back(trial.obs[i]);
    out.caught += s.f > threshold && std::all_of(s.set.begin(), s.set.end(), [&](int i) {
                    return trial.displaced[static_cast<size_t>(i)];
                  });
    FitOptions opt;
    opt.method = c.method;
    opt.reference_field_nT = m.norm();
    const auto cal = fit(trial.obs, opt);
    if (!cal) {
      ADD_FAILURE() << cal.error().message;
      continue;
    }
    const auto rule_v = fit_vector_oracle(kept, trial.sensor, m);
    const auto rule_e = fit_ellipsoid_oracle(kept, trial.sensor, m.norm());
    const auto true_v = fit_vector_oracle(trial.inliers, trial.sensor, m);
    const auto true_e = fit_ellipsoid_oracle(trial.inliers, trial.sensor, m.norm());
    for (const auto& a : validation) {
      const Vec3 h = sim::true_reading(trial.sensor, m, a);
      ss_rule +=
          std::pow(vector ? rule_v.validation_error(h, a) : rule_e.validation_error(h, a), 2);
      ss_oracle +=
          std::pow(vector ? true_v.validation_error(h, a) : true_e.validation_error(h, a), 2);
      ss_ours += std::pow(calibration_error(*cal, h, a), 2);
    }
  }
  out.ideal = std::sqrt(ss_rule / ss_oracle);
  out.ours = std::sqrt(ss_ours / ss_oracle);
  return out;
}

}  // namespace

// Where the 1.25× is not met (docs/method.md), whether any rule could meet it: the
// likelihood-ratio rule above, told how many poses are displaced and with its threshold set on
// clean sets to the 1 % false rejections allowed, on the same displaced sets as the
// calibration. Where the calibration misses 1.25×, that rule must miss it too (the data cannot
// tell the displaced poses apart), and the calibration must stay within 1.7× of it (the gap
// left, at 30 σ in random directions: the rule knows how many to delete and has 1 % for that
// size, where the calibration spends its 0.5 % over every size).
TEST(DisplacedPosesLimit, WhereTheTargetIsMissedNoRuleAtOnePercentMeetsIt) {
  struct Cell {
    Method method;
    int poses, displaced;
    double amount;
    Direction d;
    std::uint64_t design = 900;  // the attitudes' seed (validation: the next)
    std::uint64_t sets = 0;      // the displaced sets' seed, 0: the next of this test's
    int trials = 24;
  };
  std::vector<Cell> cells;
  for (int displaced : {2, 3})
    for (double amount : {10.0, 30.0, 100.0})
      for (Direction d : {Direction::radial, Direction::random})
        cells.push_back({Method::ellipsoid, 18, displaced, amount, d});
  for (Direction d : {Direction::radial, Direction::random})
    cells.push_back({Method::ellipsoid, 30, 2, 10, d});
  cells.push_back({Method::vector, 18, 3, 10, Direction::random});
  // 30 poses with 6 at 10 σ: the rule searches C(30, 6) = 593 775 sets a fit, 4 minutes for
  // these three cells' 1 048 fits; measured on request (MAGRIG_LIMIT_WIDE=1; docs/method.md
  // has the figures: the suite's own 12 radial sets still fail, as they should).
  // And the 12 sets of the radial cell that DisplacedPoses fits (its attitudes and seeds).
  if (std::getenv("MAGRIG_LIMIT_WIDE")) {
    for (Direction d : {Direction::radial, Direction::random})
      cells.push_back({Method::ellipsoid, 30, 6, 10, d});
    cells.push_back({Method::ellipsoid, 30, 6, 10, Direction::radial, 125, 125, 12});
  }
  std::map<std::pair<int, int>, double> thresholds;
  std::uint64_t seed = 950;
  for (const Cell& cell : cells) {
    const Case c{cell.method, cell.poses, cell.displaced, cell.amount, cell.d};
    auto [it, added] = thresholds.try_emplace(
        {cell.poses * 10 + cell.displaced, cell.design * 2 + (cell.method == Method::vector)}, 0.0);
    if (added) it->second = clean_threshold(c, 500, cell.design);
    const std::uint64_t sets = cell.sets ? cell.sets : ++seed;
    const auto r = compare_with_best_subset(c, it->second, cell.trials, sets, cell.design);
    std::printf(
        "%-9s %2d poses, %d displaced %4.0f σ %-6s (attitudes %llu): best-subset rule at 1 %% "
        "(F > %.1f) finds them in %2d of %d, RMS %.2f× oracle; the calibration %.2f×\n",
        std::string(to_string(c.method)).c_str(), c.poses, c.displaced, c.displacement_sigma,
        name(c.direction), static_cast<unsigned long long>(cell.design), it->second, r.caught,
        cell.trials, r.ideal, r.ours);
    const auto what = [&] {
      return std::string(to_string(c.method)) + ", " + std::to_string(c.poses) + " poses, " +
             std::to_string(c.displaced) + " displaced by " + std::to_string(c.displacement_sigma) +
             " σ " + name(c.direction);
    };
    EXPECT_TRUE(r.ours < 1.25 || r.ideal > 1.25) << what();
    EXPECT_LT(r.ours, 1.7 * std::max(1.0, r.ideal)) << what();
  }
}

// The best-subset search's null replicates (calib/robust_solver.hpp): a set's joint score at
// most kLeastReplicatedScore is taken as no rejection without replicating, which can change a
// decision only if all 199 replicates' largest scores were below it. Here, for designs of both
// models' sizes (random Jacobians, 18–40 observations, the sizes of k that best_subset tests),
// at least 5 % of replicates' largest scores are above it, so that chance is below 0.95¹⁹⁹.
template <typename Solver, int kResiduals, int kParams>
void expect_replicates_often_above_prescreen(int min_inliers) {
  std::mt19937_64 rng(41);
  std::normal_distribution<double> g(0, 1);
  for (int n : {18, 24, 30, 40}) {
    Eigen::MatrixXd j(n * kResiduals, kParams);
    for (long a = 0; a < j.rows(); ++a)
      for (long b = 0; b < j.cols(); ++b) j(a, b) = g(rng);
    const Eigen::MatrixXd h = j * (j.transpose() * j).ldlt().solve(j.transpose());
    const std::vector<int> sizes = Solver::joint_sizes(n, min_inliers, 0);
    if (sizes.empty()) continue;
    typename Solver::NullReplicates null(j, h, n, sizes);
    // 250 (MAGRIG_REPLICATES=2000 measures the fractions more closely): at the smallest fraction
    // seen, 7.5 %, 19 expected against the 13 the check needs.
    const int replicates =
        std::getenv("MAGRIG_REPLICATES") ? std::atoi(std::getenv("MAGRIG_REPLICATES")) : 250;
    int above = 0;
    for (int b = 0; b < replicates; ++b)
      above += null.at(static_cast<size_t>(b)) > Solver::kLeastReplicatedScore;
    std::printf(
        "%d residual(s) a pose, %d parameters, %2d poses: %3d of %d replicates' largest "
        "score above %.1f\n",
        kResiduals, kParams, n, above, replicates, Solver::kLeastReplicatedScore);
    EXPECT_GE(above, 0.05 * replicates) << n << " poses, " << kParams << " parameters";
  }
}

TEST(NullReplicates, LargestScoreIsAboveThePrescreenOften) {
  using Ellipsoid = detail::RobustSolver<model::EllipsoidResidual, 1, model::kEllipsoidParams>;
  using Vector = detail::RobustSolver<model::VectorResidual, 3, model::kVectorParams>;
  expect_replicates_often_above_prescreen<Ellipsoid, 1, model::kEllipsoidParams>(10);
  expect_replicates_often_above_prescreen<Vector, 3, model::kVectorParams>(7);
}

// The `ellipsoid` fit's robust start alone (step 1 of docs/method.md): how large a fraction of
// grossly displaced poses (10⁴ σ, random directions) its 300 random subsets of 12 survive. It
// holds when its offset is within 50 nT of the sensor's (the displacements are 5 000 nT; a
// start from a clean subset is within a few nT). Prints the table method.md quotes.
TEST(LeastMedianStart, SurvivesAQuarterOfGrossOutliersNotAsMuchAsTheExactEstimatorsHalf) {
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  constexpr int kTrials = 60;
  std::map<std::pair<int, int>, double> held;  // (poses, percent) → fraction
  for (int poses : {30, 60})
    for (int percent : {10, 20, 25, 30, 35, 40}) {
      const int displaced = poses * percent / 100;
      const Case c{Method::ellipsoid, poses, displaced, 1e4, Direction::random};
      std::mt19937_64 rng(static_cast<std::uint64_t>(1000 * poses + percent));
      int ok = 0;
      for (int t = 0; t < kTrials; ++t) {
        const auto attitudes =
            spread_attitudes(poses, {60, 60}, m, static_cast<std::uint64_t>(t + 17 * percent));
        const Trial trial = make_trial(c, attitudes, m, rng);
        const double scale = m.norm();
        const auto start = detail::least_median_start(trial.obs, scale);
        ASSERT_TRUE(start);
        const Vec3 offset_nT = start->head<3>() * scale;
        ok += (offset_nT - trial.sensor.offset_nT).norm() < 50;
      }
      held[{poses, percent}] = double(ok) / kTrials;
      std::printf("%2d poses, %2d %% (%2d) displaced by 10⁴ σ: the start holds in %2d of %d\n",
                  poses, percent, displaced, ok, kTrials);
    }
  for (int poses : {30, 60}) {
    // Up to a fifth: as good as certain; the exact estimator's half is out of its reach.
    EXPECT_GE(held[std::pair(poses, 10)], 0.95) << poses;
    EXPECT_GE(held[std::pair(poses, 20)], 0.9) << poses;
    EXPECT_LE(held[std::pair(poses, 40)], 0.5) << poses;
  }
}
