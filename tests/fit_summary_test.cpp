// The fit summary and its sanity bounds: what a script reads before it trusts a result.
#include <gtest/gtest.h>

#include <random>

#include "calib/calibration.hpp"
#include "protocol/fit_json.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

namespace {

std::vector<Observation> clean_poses(const sim::SensorModel& s, std::mt19937_64& rng,
                                     int count = 18, double noise_nT = 1.0) {
  const Vec3 m = seed_site().vector_lab_nT();
  return observe(s, m, spread_attitudes(count, AttitudeLimits{60, 60}, m, 7), noise_nT, rng);
}

bool has_code(const Calibration& c, const std::string& code) {
  for (const auto& w : c.warnings)
    if (w.code == code) return true;
  return false;
}

}  // namespace

TEST(FitSummary, ACleanFitSaysHowItWentAndIsUsable) {
  for (Method method : {Method::ellipsoid, Method::vector, Method::paper, Method::automatic}) {
    // (Seed 21 draws one of the ~1 % of clean 18-pose sets that lose poses: docs/method.md.)
    std::mt19937_64 rng(25);
    const auto s = sim::random_sensor(rng);
    FitOptions opt;
    opt.method = method;
    opt.expected_field_nT = seed_site().total_nT;
    auto cal = fit(clean_poses(s, rng), opt);
    ASSERT_TRUE(cal) << cal.error().message;
    const FitSummary& sum = cal->summary;
    std::string said;
    for (const auto& w : cal->warnings) said += w.code + ": " + w.message + "\n";
    EXPECT_EQ(sum.num_inliers, 18) << to_string(method) << "\n" << said;
    EXPECT_EQ(sum.num_outliers, 0);
    EXPECT_TRUE(sum.usable) << sum.brief();
    EXPECT_TRUE(sum.reasons.empty());
    EXPECT_GT(sum.time_s, 0);
    // One reading of 1 nT per axis: the residual RMS of the result is of that size.
    EXPECT_GT(sum.final_rms_nT, 0.5) << to_string(method);
    EXPECT_LT(sum.final_rms_nT, 1.5) << to_string(method);
    if (method == Method::paper) {
      EXPECT_EQ(sum.iterations, 0);
      EXPECT_NE(sum.termination.find("direct"), std::string::npos);
      EXPECT_TRUE(has_code(*cal, "paper_method"));
    } else {
      EXPECT_EQ(sum.termination, "converged");
      EXPECT_GT(sum.iterations, 0);
      EXPECT_LE(sum.final_rms_nT, sum.initial_rms_nT * 1.0001) << sum.brief();
    }
    const auto j = protocol::to_json(*cal);
    EXPECT_EQ(j["summary"]["usable"], true);
    EXPECT_EQ(j["summary"]["inliers"], 18);
    for (const auto& w : j["warnings"]) {
      EXPECT_TRUE(w["code"].is_string()) << w.dump();
      EXPECT_TRUE(w["message"].is_string()) << w.dump();
    }
  }
}

TEST(FitSummary, OutliersAreCountedAndCoded) {
  std::mt19937_64 rng(22);
  const auto s = sim::random_sensor(rng);
  auto obs = clean_poses(s, rng, 30);
  obs[7].field_nT += 400 * obs[7].field_nT.normalized();
  auto cal = fit(obs, FitOptions{});
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_EQ(cal->summary.num_outliers, 1);
  EXPECT_EQ(cal->summary.num_inliers, 29);
  EXPECT_TRUE(has_code(*cal, "outliers_rejected"));
  EXPECT_TRUE(cal->summary.usable);
  // The start saw the bumped pose; the result does not.
  EXPECT_GT(cal->summary.initial_rms_nT, 3 * cal->summary.final_rms_nT) << cal->summary.brief();
}

TEST(FitSummary, ReadingsInTheWrongUnitsAreNotUsable) {
  std::mt19937_64 rng(23);
  auto s = sim::random_sensor(rng);
  auto obs = clean_poses(s, rng);
  for (auto& o : obs) o.field_nT *= 10;  // a driver that reports in units of 0.1 nT
  FitOptions opt;
  opt.reference_field_nT = seed_site().total_nT;
  auto cal = fit(obs, opt);
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_FALSE(cal->summary.usable);
  EXPECT_TRUE(has_code(*cal, "scale_out_of_range"));
  ASSERT_EQ(cal->summary.reasons.size(), 1u);
  EXPECT_NE(cal->summary.reasons[0].find("units"), std::string::npos) << cal->summary.reasons[0];

  // The same readings under det1 with the site's field named: the magnitude is 10× off.
  FitOptions site;
  site.expected_field_nT = seed_site().total_nT;
  auto det1 = fit(obs, site);
  ASSERT_TRUE(det1);
  EXPECT_FALSE(det1->summary.usable);
  EXPECT_TRUE(has_code(*det1, "field_out_of_range"));
}

TEST(FitSummary, SwappedAxesShowAsCrossAxisTermsInTheVectorFit) {
  std::mt19937_64 rng(24);
  auto s = sim::random_sensor(rng);
  Mat3 swap;
  swap << 0, 1, 0, -1, 0, 0, 0, 0, 1;  // x and y exchanged (a sign keeps it a rotation)
  s.sensor_matrix = swap * s.sensor_matrix;
  FitOptions opt;
  opt.method = Method::vector;
  auto cal = fit(clean_poses(s, rng), opt);
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_FALSE(cal->summary.usable);
  EXPECT_TRUE(has_code(*cal, "cross_axis_large"));
  // An ellipsoid cannot see the swap (it has no attitudes): the same data are usable there.
  opt.method = Method::ellipsoid;
  std::mt19937_64 rng2(24);
  auto e = fit(clean_poses(s, rng2), opt);
  ASSERT_TRUE(e);
  EXPECT_TRUE(e->summary.usable) << e->summary.brief();
}

TEST(FitSummary, InvalidBoundsAreNamed) {
  FitOptions opt;
  opt.min_scale = 2;
  opt.max_scale = 1;
  EXPECT_NE(opt.validate()->find("min_scale"), std::string::npos);
  opt = FitOptions{};
  opt.field_tolerance = 1.5;
  EXPECT_NE(opt.validate()->find("field_tolerance"), std::string::npos);
  opt = FitOptions{};
  opt.expected_field_nT = -3;
  EXPECT_NE(opt.validate()->find("expected_field_nT"), std::string::npos);
}

// Residuals far below the readings' own scatter are named (noise_deflated): readings within a
// pose correlated (the pose means scatter 0.1 nT while each pose's readings spread 1 nT), and
// not named when the spread is what the readings show.
TEST(FitSummary, NoiseFarBelowTheSpreadWithinPosesIsNamed) {
  const Vec3 m = seed_site().vector_lab_nT();
  for (Method method : {Method::ellipsoid, Method::vector, Method::paper}) {
    std::mt19937_64 rng(31);
    const auto s = sim::random_sensor(rng);
    auto obs = observe(s, m, spread_attitudes(18, AttitudeLimits{60, 60}, m, 7), 0.2, rng, 4);
    FitOptions opt;
    opt.method = method;
    auto honest = fit(obs, opt);
    ASSERT_TRUE(honest) << honest.error().message;
    EXPECT_FALSE(has_code(*honest, "noise_deflated")) << to_string(method);
    for (auto& o : obs) o.spread_nT = 2.0;  // ten times what the means scatter
    auto correlated = fit(obs, opt);
    ASSERT_TRUE(correlated) << correlated.error().message;
    EXPECT_TRUE(has_code(*correlated, "noise_deflated")) << to_string(method);
  }
}

// On clean data the check stays quiet (a pose's readings independent, 1 nT) where no pose was
// rejected: at most the chance rate, well under 1 % of 400 fits of 18 poses. Where good poses
// were rejected (the false rejections the outlier rule allows, 1 %) the noise is deflated and
// saying so is right; those fits are bounded by that 1 % (9 of 400, the binomial's 99th
// percentile).
TEST(FitSummary, NoiseDeflatedIsRareOnCleanData) {
  const Vec3 m = seed_site().vector_lab_nT();
  std::mt19937_64 rng(32);
  int named = 0, named_after_rejection = 0;
  for (int t = 0; t < 400; ++t) {
    const auto s = sim::random_sensor(rng);
    auto cal = fit(observe(s, m, spread_attitudes(18, AttitudeLimits{60, 60}, m, 7), 1.0, rng, 4),
                   FitOptions{});
    ASSERT_TRUE(cal) << cal.error().message;
    if (has_code(*cal, "noise_deflated")) {
      ++(cal->rejected.empty() ? named : named_after_rejection);
      std::printf("  named with %zu poses rejected, noise %.2f nT\n", cal->rejected.size(),
                  cal->noise_nT);
    }
  }
  std::printf("noise_deflated in %d of 400 clean fits with no pose rejected, %d with\n", named,
              named_after_rejection);
  EXPECT_LE(named, 4);
  EXPECT_LE(named_after_rejection, 9);
}
