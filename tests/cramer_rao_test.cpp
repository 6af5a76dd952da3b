#include <gtest/gtest.h>

#include <cstdio>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

namespace {
PoseSetTruth unit_truth() {
  return {seed_site().vector_lab_nT(), Mat3::Identity(), Vec3::Zero(), 1.0, 1};
}
}  // namespace

TEST(CramerRao, SphereWithKnownRadiusMatchesClosedForm) {
  // A perfect sensor, known magnitude, N directions: the offset information is Σ uᵢuᵢᵀ/σ² summed
  // over the normals — check against that closed form for the same directions. With W also free the
  // bound can only be larger.
  const auto attitudes = spread18();
  const auto truth = unit_truth();
  auto p = predict_uncertainty(attitudes, truth, Method::ellipsoid, 46520);
  ASSERT_TRUE(p) << p.error().message;
  Mat3 info = Mat3::Zero();
  for (const auto& a : attitudes) {
    const Vec3 u = (sensor_from_lab(a) * truth.field_lab_nT).normalized();
    info += u * u.transpose();
  }
  const Vec3 closed = info.inverse().diagonal().cwiseSqrt();
  for (int k = 0; k < 3; ++k) EXPECT_GE(p->offset_nT[k], closed[k] * 0.999);
}

TEST(CramerRao, ScalesWithNoiseAndReadings) {
  const auto attitudes = spread18();
  auto truth = unit_truth();
  auto p1 = predict_uncertainty(attitudes, truth, Method::ellipsoid);
  truth.noise_nT = 2;
  auto p2 = predict_uncertainty(attitudes, truth, Method::ellipsoid);
  truth.readings_per_pose = 16;
  auto p3 = predict_uncertainty(attitudes, truth, Method::ellipsoid);
  ASSERT_TRUE(p1 && p2 && p3);
  EXPECT_NEAR(p2->offset_nT.x() / p1->offset_nT.x(), 2.0, 1e-6);
  EXPECT_NEAR(p3->offset_nT.x() / p1->offset_nT.x(), 0.5, 1e-6);
}

TEST(CramerRao, SeedAttitudesLeaveVerticalOffsetPoorlyDetermined) {
  const auto truth = unit_truth();
  auto seed = predict_uncertainty(paper_18_attitudes(), truth, Method::ellipsoid);
  auto spread = predict_uncertainty(spread18(), truth, Method::ellipsoid);
  ASSERT_TRUE(seed && spread);
  // Tilts of 0–45° only: the vertical axis is seen from one side, so its offset trades against
  // the z scale.
  EXPECT_GT(seed->offset_nT.z() / spread->offset_nT.z(), 3.0);
  EXPECT_GT(seed->offset_nT.z(), seed->offset_nT.x());
}

TEST(CramerRao, FitWarnsAboutTheSeedAttitudes) {
  std::mt19937_64 rng(9);
  const auto sensor = sim::random_sensor(rng);
  const auto obs = observe(sensor, seed_site().vector_lab_nT(), paper_18_attitudes(), 1.0, rng);
  auto cal = fit(obs, {});
  ASSERT_TRUE(cal) << cal.error().message;
  bool warned = false;
  for (const auto& w : cal->warnings)
    warned = warned || w.message.find("offset z is poorly determined") != std::string::npos;
  EXPECT_TRUE(warned);
  auto good = fit(observe(sensor, seed_site().vector_lab_nT(), spread18(), 1.0, rng), {});
  ASSERT_TRUE(good);
  for (const auto& w : good->warnings)
    EXPECT_EQ(w.message.find("poorly determined"), std::string::npos) << w.message;
}

TEST(CramerRao, SingularPoseSetIsNamed) {
  std::vector<Attitude> level;
  for (int i = 0; i < 12; ++i) level.push_back({30.0 * i, 0, 0});
  auto p = predict_uncertainty(level, unit_truth(), Method::vector);
  ASSERT_FALSE(p);
  EXPECT_EQ(p.error().code, Errc::degenerate);
}

// "Poorly determined" against what the rig reaches: the reference is the same count of poses
// spread over the attitudes within the table's limits, which a fit of such poses meets.
TEST(CramerRao, PoorlyDeterminedIsJudgedAgainstTheRigsReach) {
  std::mt19937_64 rng(31);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = seed_site().vector_lab_nT();
  FitOptions rig;
  rig.reachable = AttitudeLimits{60, 60};
  rig.site_inclination_deg = seed_site().inclination_deg;
  FitOptions sphere;  // the whole sphere as the reference
  const auto poorly = [](const Calibration& c) {
    std::string out;
    for (const auto& w : c.warnings)
      if (w.code == "poorly_determined") out += w.message + "\n";
    return out;
  };
  // Random attitudes within the table's ±60°: random designs are up to ~3× worse than an even
  // spread (their Cramér–Rao bound says so), never 5×; against the sphere most are blamed.
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  int blamed_by_sphere = 0;
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<Attitude> random;
    for (int i = 0; i < 30; ++i) random.push_back({yaw(rng), tilt(rng), tilt(rng)});
    const auto obs = observe(sensor, m, random, 1.0, rng);
    auto cal = fit(obs, rig);
    ASSERT_TRUE(cal) << cal.error().message;
    EXPECT_EQ(poorly(*cal), "") << trial;
    auto against_sphere = fit(obs, sphere);
    ASSERT_TRUE(against_sphere);
    blamed_by_sphere += !poorly(*against_sphere).empty();
  }
  EXPECT_GE(blamed_by_sphere, 10);
  // The seed's attitudes (tilts 0–45°, roll 0) stay poor on this rig, and the message says
  // against what.
  auto seed = fit(observe(sensor, m, paper_18_attitudes(), 1.0, rng), rig);
  ASSERT_TRUE(seed);
  EXPECT_NE(poorly(*seed).find("offset z is poorly determined"), std::string::npos)
      << poorly(*seed);
  EXPECT_NE(poorly(*seed).find("this rig reaches (pitch ±60°, roll ±60°)"), std::string::npos);
  // An even spread within the limits, judged strictly (3×): blamed against the sphere (about
  // 4× on z), not against the rig (about 1×).
  rig.poorly_determined_ratio = sphere.poorly_determined_ratio = 3;
  const auto spread = observe(sensor, m, spread18(), 1.0, rng);
  auto vs_sphere = fit(spread, sphere), vs_rig = fit(spread, rig);
  ASSERT_TRUE(vs_sphere && vs_rig);
  EXPECT_NE(poorly(*vs_sphere).find("offset z"), std::string::npos) << poorly(*vs_sphere);
  EXPECT_EQ(poorly(*vs_rig), "");
  std::printf("random sets within ±60° blamed: %d of 20 against the sphere, 0 against the rig\n",
              blamed_by_sphere);
}

// docs/method.md's table of bounds for σ = 1 nT and one reading per pose, printed here. Checked
// against what does not come from the same code: over the whole sphere the closed forms
// sd(offset) = σ·√(3/N) per axis and sd(R) = σ/√N; the seed's 18 attitudes, which see the
// vertical axis from one side, two orders of magnitude worse on z; each of its tables alone worse
// than both together.
TEST(CramerRao, TheMethodTableOfBounds) {
  const auto truth = unit_truth();
  const Vec3 m = seed_site().vector_lab_nT();
  const auto seed = paper_18_attitudes();
  struct Row {
    const char* name;
    std::vector<Attitude> attitudes;
    PredictedUncertainty p;
  };
  std::vector<Row> rows = {
      {"18 spread over the whole sphere", spread_attitudes(18, AttitudeLimits{90, 180}, m, 7), {}},
      {"18 spread, pitch and roll within ±60°", spread18(), {}},
      {"the seed's 18 (Tables 1–2)", seed, {}},
      {"the seed's Table 1 alone (9 poses)", {seed.begin(), seed.begin() + 9}, {}},
      {"the seed's Table 2 alone (9 poses)", {seed.begin() + 9, seed.end()}, {}},
  };
  std::printf("| attitudes | sd offset x | y | z | sd R (det1) |\n");
  for (auto& r : rows) {
    auto p = predict_uncertainty(r.attitudes, truth, Method::ellipsoid);
    ASSERT_TRUE(p) << r.name << ": " << p.error().message;
    r.p = *p;
    std::printf("| %s | %.2f | %.2f | %.2f | %.2f |\n", r.name, p->offset_nT.x(), p->offset_nT.y(),
                p->offset_nT.z(), p->field_nT);
  }
  const double n = 18;
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(rows[0].p.offset_nT[k], std::sqrt(3 / n), 0.1);
  EXPECT_NEAR(rows[0].p.field_nT, 1 / std::sqrt(n), 0.05);
  EXPECT_GT(rows[2].p.offset_nT.z() / rows[0].p.offset_nT.z(), 100.0);
  for (int t : {3, 4})
    for (int k = 0; k < 3; ++k) EXPECT_GT(rows[t].p.offset_nT[k], rows[2].p.offset_nT[k]);
}
