// The restricted models (sphere, diagonal) and `auto`: each recovers its own truth with honest
// sd (against the spread of many fits), and `auto` picks the model the data were made with.
#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "calib/attitude.hpp"
#include "calib/calibration.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

namespace {

// A sensor of the given shape: a sphere (one scale, any rotation), a per-axis scale, or the
// simulator's random sensor (cross terms from non-orthogonality and misalignment).
sim::SensorModel sensor_of(Method shape, std::mt19937_64& rng) {
  sim::SensorModel s = sim::random_sensor(rng);
  const Mat3 rotation = sensor_from_lab(Attitude{12, -3, 5});
  if (shape == Method::sphere) s.sensor_matrix = 1.03 * rotation;
  if (shape == Method::diagonal) s.sensor_matrix = Vec3(1.05, 0.97, 1.02).asDiagonal();
  return s;
}

std::vector<Observation> poses(const sim::SensorModel& s, int count, std::mt19937_64& rng,
                               double noise_nT = 1.0) {
  const Vec3 m = seed_site().vector_lab_nT();
  return observe(s, m, spread_attitudes(count, AttitudeLimits{60, 60}, m, 7), noise_nT, rng);
}

}  // namespace

TEST(Models, AutoChoosesTheShapeTheDataWereMadeWith) {
  for (Method truth : {Method::sphere, Method::diagonal, Method::ellipsoid}) {
    int right = 0;
    std::string last;
    for (int seed = 0; seed < 40; ++seed) {
      std::mt19937_64 rng(1000 + seed);
      const auto s = sensor_of(truth, rng);
      FitOptions opt;
      opt.method = Method::automatic;
      auto cal = fit(poses(s, 18, rng), opt);
      ASSERT_TRUE(cal) << cal.error().message;
      right += cal->method == truth;
      EXPECT_FALSE(cal->model_choice.empty());
      if (cal->method != truth) last = cal->model_choice;
    }
    std::printf("auto on %s data: %d of 40 chosen right\n", std::string(to_string(truth)).c_str(),
                right);
    // A larger model is taken by chance in about model_alpha of fits per test.
    EXPECT_GE(right, 37) << to_string(truth) << ": " << last;
  }
}

// The reported sd against the scatter of the estimates over many data sets of the same truth.
TEST(Models, SphereAndDiagonalRecoverTheirTruthWithHonestSd) {
  for (Method shape : {Method::sphere, Method::diagonal}) {
    std::mt19937_64 rng(77);
    const auto s = sensor_of(shape, rng);
    constexpr int kTrials = 300;
    Vec3 sum = Vec3::Zero(), sum_sq = Vec3::Zero(), sd_sum = Vec3::Zero();
    for (int t = 0; t < kTrials; ++t) {
      FitOptions opt;
      opt.method = shape;
      auto cal = fit(poses(s, 18, rng), opt);
      ASSERT_TRUE(cal) << cal.error().message;
      ASSERT_TRUE(cal->sd.available);
      const Vec3 e = cal->offset_nT - s.offset_nT;
      sum += e;
      sum_sq += e.cwiseProduct(e);
      sd_sum += cal->sd.offset_nT;
    }
    const Vec3 mean = sum / kTrials;
    const Vec3 scatter = (sum_sq / kTrials - mean.cwiseProduct(mean)).cwiseSqrt();
    const Vec3 reported = sd_sum / kTrials;
    std::printf("%s: reported sd / scatter of %d fits: %.3f %.3f %.3f\n",
                std::string(to_string(shape)).c_str(), kTrials, reported[0] / scatter[0],
                reported[1] / scatter[1], reported[2] / scatter[2]);
    for (int k = 0; k < 3; ++k) {
      EXPECT_LT(std::abs(mean[k]), 4 * scatter[k] / std::sqrt(double(kTrials)))
          << to_string(shape) << " bias on axis " << k;
      EXPECT_NEAR(reported[k] / scatter[k], 1.0, 0.15) << to_string(shape) << " axis " << k;
    }
  }
}

// Fewer parameters, smaller sd: on a sphere's data the sphere model's offset is better
// determined than the ellipsoid's, and it needs fewer poses.
TEST(Models, SmallSetsGetTheModelTheyCanSupport) {
  std::mt19937_64 rng(5);
  const auto s = sensor_of(Method::diagonal, rng);
  auto obs = poses(s, 7, rng);
  FitOptions opt;
  opt.method = Method::ellipsoid;
  auto full = fit(obs, opt);
  ASSERT_FALSE(full);
  EXPECT_EQ(full.error().code, Errc::too_few_poses);
  opt.method = Method::automatic;
  auto cal = fit(obs, opt);
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_EQ(cal->method, Method::diagonal) << cal->model_choice;
  EXPECT_NE(cal->model_choice.find("ellipsoid needs 9 poses"), std::string::npos)
      << cal->model_choice;
  EXPECT_LT((cal->offset_nT - s.offset_nT).norm(), 5 * cal->sd.offset_nT.norm());

  std::mt19937_64 rng2(6);
  const auto sphere = sensor_of(Method::sphere, rng2);
  const auto set = poses(sphere, 18, rng2);
  opt.method = Method::sphere;
  auto small = fit(set, opt);
  opt.method = Method::ellipsoid;
  auto large = fit(set, opt);
  ASSERT_TRUE(small && large);
  for (int k = 0; k < 3; ++k) EXPECT_LT(small->sd.offset_nT[k], large->sd.offset_nT[k]);
}

TEST(Models, AutoRejectsOutliersOnceAndReportsThem) {
  std::mt19937_64 rng(9);
  const auto s = sensor_of(Method::diagonal, rng);
  auto obs = poses(s, 30, rng);
  obs[4].field_nT += 300 * obs[4].field_nT.normalized();  // a bumped pose
  FitOptions opt;
  opt.method = Method::automatic;
  auto cal = fit(obs, opt);
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_EQ(cal->method, Method::diagonal) << cal->model_choice;
  ASSERT_EQ(cal->rejected, std::vector<int>{4});
  EXPECT_EQ(cal->residuals_nT.size(), obs.size());
  EXPECT_GT(cal->residuals_nT[4], 250);
  EXPECT_EQ(cal->num_poses, 29);
  bool named = false;
  for (const auto& w : cal->warnings)
    named = named || w.message.find("(pose 4) rejected") != std::string::npos;
  EXPECT_TRUE(named);
}
