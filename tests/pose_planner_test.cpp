// The pose planner (issue 12, item 1) against independent expectations: the seed's 18 attitudes
// and today's spread_attitudes on the same Cramér–Rao footing, the D-optimal equivalence
// theorem as a certificate of optimality, many random restarts as the best known design, and
// the rig's reach respected to the letter.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <random>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/pose_planner.hpp"
#include "calib/pose_planning.hpp"

using namespace magrig;

namespace {

// The seed's laboratory (sim::SiteField): inclination 57.4°, declination −6.5°.
PlanRequest seed_site(Method model) {
  PlanRequest r;
  r.model = model;
  r.inclination_deg = 57.4;
  r.declination_deg = -6.5;
  r.total_field_nT = 46520;
  return r;
}

Vec3 offset_sd(const std::vector<Attitude>& att, const PlanRequest& r) {
  PoseSetTruth truth;  // the ideal sensor, 1 nT, one reading per pose
  truth.field_lab_nT = field_vector_lab(r.total_field_nT, r.inclination_deg, r.declination_deg);
  auto p = predict_uncertainty(att, truth, r.model);
  EXPECT_TRUE(p) << p.error().message;
  return p ? p->offset_nT : Vec3::Constant(INFINITY);
}

// Jacobian row of the ellipsoid residual for an ideal sensor, written here from its derivative
// (not calib/models.hpp): r = |h − b| − 1 at W = I, b = 0, h = u, so ∂r/∂b = −u and
// ∂r/∂W = u uᵀ (symmetric parameters: diagonal u_k², off-diagonal 2 u_i u_j).
Eigen::Matrix<double, 1, 9> ellipsoid_row(const Attitude& a, const Vec3& u_lab) {
  const Vec3 u = sensor_from_lab(a) * u_lab;
  Eigen::Matrix<double, 1, 9> j;
  j << -u.x(), -u.y(), -u.z(), u.x() * u.x(), u.y() * u.y(), u.z() * u.z(), 2 * u.x() * u.y(),
      2 * u.x() * u.z(), 2 * u.y() * u.z();
  return j;
}

double ellipsoid_log_det(const std::vector<Attitude>& att, const Vec3& u_lab) {
  Eigen::Matrix<double, 9, 9> m = Eigen::Matrix<double, 9, 9>::Zero();
  for (const auto& a : att) m += ellipsoid_row(a, u_lab).transpose() * ellipsoid_row(a, u_lab);
  return std::log(m.determinant());
}

}  // namespace

// Issue 12's target: 18 planned poses within ±60° at the seed's site, three-axis table, offset
// sd per nT of noise at least 45×, 22×, 65× lower than paper-18 on x, y, z.
TEST(PosePlanner, EighteenPosesBeatPaper18AsTheIssueAsks) {
  const PlanRequest req = seed_site(Method::ellipsoid);
  auto plan = plan_attitudes(req);
  ASSERT_TRUE(plan) << plan.error().message;
  ASSERT_EQ(plan->attitudes.size(), 18u);
  const Vec3 planned = offset_sd(plan->attitudes, req);
  const Vec3 paper = offset_sd(paper_18_attitudes(), req);
  const Vec3 spread =
      offset_sd(spread_attitudes(18, {60, 60}, field_vector_lab(1, 57.4, -6.5), 1), req);
  const Vec3 gain = paper.cwiseQuotient(planned);
  std::printf(
      "offset sd per nT: plan (%.3f, %.3f, %.3f), paper-18 (%.2f, %.2f, %.2f), spread "
      "(%.2f, %.2f, %.2f); gain over paper-18 %.1f×, %.1f×, %.1f×\n",
      planned.x(), planned.y(), planned.z(), paper.x(), paper.y(), paper.z(), spread.x(),
      spread.y(), spread.z(), gain.x(), gain.y(), gain.z());
  EXPECT_GE(gain.x(), 45);
  EXPECT_GE(gain.y(), 22);
  EXPECT_GE(gain.z(), 65);
  // And the plan's own report is that prediction.
  EXPECT_NEAR(plan->sd_per_noise.offset_nT.z(), planned.z(), 1e-9 * planned.z());
  // Better than today's farthest-point spread, in every axis and in log det (computed here).
  const Vec3 u = field_vector_lab(1, req.inclination_deg, req.declination_deg);
  EXPECT_GT(ellipsoid_log_det(plan->attitudes, u),
            ellipsoid_log_det(spread_attitudes(18, {60, 60}, u, 1), u));
  for (int k = 0; k < 3; ++k) EXPECT_LT(planned[k], spread[k]);
}

// Kiefer–Wolfowitz: at the D-optimal design measure, n·J(x)M⁻¹J(x)ᵀ ≤ p for every reachable x,
// with equality at the design's points. An exact design of 18 is close to it: nowhere within
// the reach may the variance of prediction exceed p by more than a few tens of percent (a poor
// design exceeds it several times: checked on paper-18).
TEST(PosePlanner, EquivalenceTheoremCertifiesTheDesign) {
  const PlanRequest req = seed_site(Method::ellipsoid);
  auto plan = plan_attitudes(req);
  ASSERT_TRUE(plan);
  const Vec3 u = field_vector_lab(1, req.inclination_deg, req.declination_deg);
  const auto worst = [&](const std::vector<Attitude>& att) {
    Eigen::Matrix<double, 9, 9> m = Eigen::Matrix<double, 9, 9>::Zero();
    for (const auto& a : att) m += ellipsoid_row(a, u).transpose() * ellipsoid_row(a, u);
    const Eigen::Matrix<double, 9, 9> inv = m.inverse();
    double out = 0;
    for (double y = 0; y < 360; y += 5)
      for (double p = -60; p <= 60; p += 5)
        for (double r = -60; r <= 60; r += 5) {
          const auto j = ellipsoid_row({y, p, r}, u);
          out = std::max(out, double(att.size()) * (j * inv * j.transpose())(0, 0));
        }
    return out;
  };
  const double planned = worst(plan->attitudes), paper = worst(paper_18_attitudes());
  std::printf("largest n·d(x) over the reach (p = 9): plan %.2f, paper-18 %.0f\n", planned, paper);
  EXPECT_LT(planned, 9 * 1.3);
  EXPECT_GT(paper, 9 * 3.0);
}

// Every plan within 2 % of the best of 20 restarts (D-efficiency exp(Δ log det / p)), for
// several seeds; the best of 20 here is over other seeds, so the plan cannot be compared with
// itself.
TEST(PosePlanner, EveryPlanWithinTwoPercentOfTheBestOfTwentyRestarts) {
  for (Method model : {Method::ellipsoid, Method::vector})
    for (bool two_axis : {false, true}) {
      PlanRequest req = seed_site(model);
      if (two_axis) req.reach.roll = {0, 0};
      PlanRequest many = req;
      many.restarts = 20;
      many.seed = 1000;
      auto best = plan_attitudes(many);
      ASSERT_TRUE(best) << best.error().message;
      const int p = model == Method::vector ? 14 : 9;
      for (std::uint64_t seed : {1, 2, 3}) {
        req.seed = seed;
        auto plan = plan_attitudes(req);
        ASSERT_TRUE(plan) << plan.error().message;
        const double efficiency = std::exp((plan->log_det - best->log_det) / p);
        std::printf("%-9s %s-axis seed %d: D-efficiency %.4f of the best of 20 restarts\n",
                    std::string(to_string(model)).c_str(), two_axis ? "two" : "three", int(seed),
                    efficiency);
        EXPECT_GT(efficiency, 0.98);
        // The reach, to the letter.
        for (const auto& a : plan->attitudes) {
          EXPECT_GE(a.yaw_deg, 0);
          EXPECT_LT(a.yaw_deg, 360);
          EXPECT_LE(std::abs(a.pitch_deg), 60);
          if (two_axis) {
            EXPECT_EQ(a.roll_deg, 0);
          } else {
            EXPECT_LE(std::abs(a.roll_deg), 60);
          }
        }
      }
    }
}

// No set of random reachable attitudes does better than the plan (2 000 of them), and a
// restricted reach is respected (pitch 0–40°, yaw 90–180°).
TEST(PosePlanner, RandomSetsDoNotBeatItAndNarrowReachIsKept) {
  const PlanRequest req = seed_site(Method::ellipsoid);
  auto plan = plan_attitudes(req);
  ASSERT_TRUE(plan);
  const Vec3 u = field_vector_lab(1, req.inclination_deg, req.declination_deg);
  const double planned = ellipsoid_log_det(plan->attitudes, u);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  double best_random = -INFINITY;
  for (int t = 0; t < 2000; ++t) {
    std::vector<Attitude> att;
    for (int i = 0; i < 18; ++i) att.push_back({yaw(rng), tilt(rng), tilt(rng)});
    best_random = std::max(best_random, ellipsoid_log_det(att, u));
  }
  std::printf("log det: plan %.3f, best of 2 000 random sets %.3f\n", planned, best_random);
  EXPECT_GT(planned, best_random);
  PlanRequest narrow = req;
  narrow.reach = {{90, 180}, {0, 40}, {-60, 60}};
  auto n = plan_attitudes(narrow);
  ASSERT_TRUE(n) << n.error().message;
  for (const auto& a : n->attitudes) {
    EXPECT_GE(a.yaw_deg, 90);
    EXPECT_LE(a.yaw_deg, 180);
    EXPECT_GE(a.pitch_deg, 0);
    EXPECT_LE(a.pitch_deg, 40);
  }
}

// The offset criterion makes the offset's variance smaller than the D plan does; A and offset
// are scored by the same Cramér–Rao bound.
TEST(PosePlanner, OffsetCriterionTargetsTheOffset) {
  for (Method model : {Method::ellipsoid, Method::vector}) {
    PlanRequest d = seed_site(model), off = d;
    off.criterion = PlanCriterion::offset;
    auto pd = plan_attitudes(d), po = plan_attitudes(off);
    ASSERT_TRUE(pd && po);
    const double vd = offset_sd(pd->attitudes, d).squaredNorm();
    const double vo = offset_sd(po->attitudes, d).squaredNorm();
    std::printf("%-9s Σ offset variance per nT²: d %.4f, offset %.4f\n",
                std::string(to_string(model)).c_str(), vd, vo);
    EXPECT_LT(vo, vd);
    EXPECT_GT(pd->log_det, po->log_det);  // and D is best at its own criterion
  }
}

TEST(PosePlanner, RefusesWhatCannotBePlanned) {
  PlanRequest r = seed_site(Method::ellipsoid);
  r.count = 8;
  auto a = plan_attitudes(r);
  ASSERT_FALSE(a);
  EXPECT_EQ(a.error().code, Errc::bad_input);
  EXPECT_NE(a.error().message.find("at least 9"), std::string::npos) << a.error().message;
  r = seed_site(Method::paper);
  EXPECT_FALSE(plan_attitudes(r));
  r = seed_site(Method::ellipsoid);
  r.reach.pitch = {10, -10};
  EXPECT_FALSE(plan_attitudes(r));
  // Level only: yaw alone cannot determine the ellipsoid.
  r = seed_site(Method::ellipsoid);
  r.reach.pitch = {0, 0};
  r.reach.roll = {0, 0};
  auto level = plan_attitudes(r);
  ASSERT_FALSE(level);
  EXPECT_EQ(level.error().code, Errc::degenerate) << level.error().message;
  EXPECT_EQ(parse_plan_criterion("offset"), PlanCriterion::offset);
  EXPECT_FALSE(parse_plan_criterion("e"));
}
