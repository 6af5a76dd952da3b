// Every method recovers synthetic truth within tolerances derived from the noise (the Cramér–Rao
// sd of the same attitudes), and degenerate data is an error that names the reason.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/pose_planning.hpp"
#include "sim/physics.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

namespace {

constexpr double kSigma = 1.0;  // nT per axis
constexpr double kK = 4.5;      // tolerance in predicted sd: a false failure ~1e-5 per check

struct Case {
  sim::SensorModel sensor;
  Vec3 m;
  std::vector<Attitude> attitudes;
  std::vector<Observation> obs;
};

Case make_case(std::uint64_t seed, std::vector<Attitude> attitudes = spread18(),
               double sigma = kSigma) {
  std::mt19937_64 rng(seed);
  Case c;
  c.sensor = sim::random_sensor(rng);
  c.m = seed_site().vector_lab_nT();
  c.attitudes = std::move(attitudes);
  c.obs = observe(c.sensor, c.m, c.attitudes, sigma, rng);
  return c;
}

PredictedUncertainty crb(const Case& c, Method m, std::optional<double> ref = {}) {
  PoseSetTruth t{c.m, c.sensor.sensor_matrix, c.sensor.offset_nT, kSigma, 1};
  auto p = predict_uncertainty(c.attitudes, t, m, ref);
  EXPECT_TRUE(p) << p.error().message;
  return *p;
}

FitOptions opts(Method m, std::optional<double> ref = {}) {
  FitOptions o;
  o.method = m;
  o.reference_field_nT = ref;
  return o;
}

// |m|·det(A)^(1/3): the magnitude the det1 convention must report for this truth.
double det1_field(const Case& c) {
  return c.m.norm() * std::cbrt(c.sensor.sensor_matrix.determinant());
}

}  // namespace

class EllipsoidRecovery : public ::testing::TestWithParam<int> {};

TEST_P(EllipsoidRecovery, OffsetAndFieldWithinPredictedSd) {
  const Case c = make_case(100 + GetParam());
  auto cal = fit(c.obs, opts(Method::ellipsoid));
  ASSERT_TRUE(cal) << cal.error().message;
  const auto p = crb(c, Method::ellipsoid);
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(cal->offset_nT[k], c.sensor.offset_nT[k], kK * p.offset_nT[k]) << k;
  EXPECT_EQ(cal->field_convention, FieldConvention::det1);
  EXPECT_NEAR(cal->field_nT, det1_field(c), kK * p.field_nT);
  // Corrected vectors are the field rotated by one fixed rotation: W·A is orthogonal up to noise.
  const Mat3 wa =
      cal->matrix * c.sensor.sensor_matrix / std::cbrt(c.sensor.sensor_matrix.determinant());
  EXPECT_LT((wa * wa.transpose() - Mat3::Identity()).norm(), 5e-4);
  // The fit's own sd agrees with the bound computed independently from the truth.
  ASSERT_TRUE(cal->sd.available);
  for (int k = 0; k < 3; ++k) {
    EXPECT_GT(cal->sd.offset_nT[k], 0.5 * p.offset_nT[k]);
    EXPECT_LT(cal->sd.offset_nT[k], 1.6 * p.offset_nT[k]);
  }
  EXPECT_EQ(cal->noise_source, "residuals");
  EXPECT_NEAR(cal->noise_nT, kSigma, 0.45);  // 9 dof: the estimate's sd is about 0.24σ
  EXPECT_TRUE(cal->rejected.empty());
}
INSTANTIATE_TEST_SUITE_P(Seeds, EllipsoidRecovery, ::testing::Range(0, 6));

TEST(Ellipsoid, HeldOutAttitudesCorrectToReferenceField) {
  std::mt19937_64 rng(42);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = seed_site().vector_lab_nT();
  const auto fit_obs = observe(sensor, m, spread18(), kSigma, rng);
  auto cal = fit(fit_obs, opts(Method::ellipsoid, 46520));
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_EQ(cal->field_convention, FieldConvention::reference);
  EXPECT_EQ(cal->field_nT, 46520);
  EXPECT_EQ(cal->sd.field_nT, 0);
  const auto held_out = observe(sensor, m, spread_attitudes(40, {60, 60}, m, 99), 0.0, rng);
  for (const auto& o : held_out) {
    const double raw_error = o.field_nT.norm() - 46520;
    const double corrected_error = cal->apply(o.field_nT).norm() - 46520;
    EXPECT_LT(std::abs(corrected_error), 6 * kSigma) << "raw error " << raw_error;
  }
}

TEST(Ellipsoid, OutlierPoseIsRejectedAndNamed) {
  Case c = make_case(7);
  c.obs[5].field_nT += Vec3(800, -300, 0);  // a pose disturbed while the motors moved
  auto cal = fit(c.obs, opts(Method::ellipsoid));
  ASSERT_TRUE(cal) << cal.error().message;
  ASSERT_EQ(cal->rejected.size(), 1u);
  EXPECT_EQ(cal->rejected[0], 5);
  EXPECT_EQ(cal->num_poses, 17);
  bool named = false;
  for (const auto& w : cal->warnings)
    named = named || w.message.find("pose 5") != std::string::npos;
  EXPECT_TRUE(named);
  std::vector<Attitude> kept = c.attitudes;
  kept.erase(kept.begin() + 5);
  Case k = c;
  k.attitudes = kept;
  const auto p = crb(k, Method::ellipsoid);
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(cal->offset_nT[i], c.sensor.offset_nT[i], kK * p.offset_nT[i]);
}

class VectorRecovery : public ::testing::TestWithParam<int> {};

TEST_P(VectorRecovery, FullMatrixOffsetAndFieldVector) {
  const Case c = make_case(200 + GetParam());
  auto cal = fit(c.obs, opts(Method::vector, c.m.norm()));
  ASSERT_TRUE(cal) << cal.error().message;
  ASSERT_TRUE(cal->vector);
  const auto p = crb(c, Method::vector, c.m.norm());
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(cal->offset_nT[k], c.sensor.offset_nT[k], kK * p.offset_nT[k]) << k;
  // With the magnitude given, W is A⁻¹ itself (misalignment included), element by element.
  const Mat3 w_true = c.sensor.sensor_matrix.inverse();
  for (int r = 0; r < 3; ++r)
    for (int col = 0; col < 3; ++col)
      EXPECT_NEAR(cal->matrix(r, col), w_true(r, col), kK * p.matrix(r, col)) << r << "," << col;
  EXPECT_NEAR(cal->vector->inclination_deg, 57.4, kK * p.inclination_deg);
  EXPECT_NEAR(cal->vector->declination_deg, -6.5, 0.05);
  // Corrected vectors, not only their magnitude, are right at every pose.
  for (size_t i = 0; i < c.obs.size(); ++i)
    EXPECT_LT((cal->apply(c.obs[i].field_nT) - sensor_from_lab(c.attitudes[i]) * c.m).norm(),
              8 * kSigma);
}
INSTANTIATE_TEST_SUITE_P(Seeds, VectorRecovery, ::testing::Range(0, 4));

TEST(Vector, MisalignmentAnglesOfAPureRotation) {
  std::mt19937_64 rng(11);
  sim::SensorModel s;
  s.sensor_matrix = frame_rotation_x(1.5) * frame_rotation_y(-0.8) * frame_rotation_z(2.0);
  s.offset_nT = Vec3(120, -340, 560);
  const Vec3 m = seed_site().vector_lab_nT();
  const auto obs = observe(s, m, spread18(), 0.2, rng);
  auto cal = fit(obs, opts(Method::vector));
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_NEAR(cal->vector->misalignment_deg.x(), 1.5, 0.01);
  EXPECT_NEAR(cal->vector->misalignment_deg.y(), -0.8, 0.01);
  EXPECT_NEAR(cal->vector->misalignment_deg.z(), 2.0, 0.01);
  EXPECT_NEAR(cal->field_nT, 46520, 1.0);  // det A = 1 here, so det1 is the true magnitude
}

TEST(Vector, WorksOnTheSeedAttitudesWithoutRoll) {
  const Case c = make_case(300, paper_18_attitudes());
  auto cal = fit(c.obs, opts(Method::vector, c.m.norm()));
  ASSERT_TRUE(cal) << cal.error().message;
  const auto p = crb(c, Method::vector, c.m.norm());
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(cal->offset_nT[k], c.sensor.offset_nT[k], kK * p.offset_nT[k]);
}

TEST(Paper, RecoversNoiseFreeEllipsoid) {
  const Case c = make_case(400, spread18(), 0.0);
  auto cal = fit(c.obs, opts(Method::paper));
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_LT((cal->offset_nT - c.sensor.offset_nT).norm(), 1e-6);
  EXPECT_NEAR(cal->field_nT, det1_field(c), 1e-6);
  EXPECT_LT(cal->residual_max_nT, 1e-6);
}

// Every method reports the noise of one reading: with 10 readings per pose the residuals of the
// pose means are √10 smaller, and `paper` must not report that as the instrument's noise.
TEST(Noise, EveryMethodReportsTheNoiseOfOneReading) {
  std::mt19937_64 rng(17);
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  const auto sensor = sim::random_sensor(rng);
  const auto attitudes = spread_attitudes(40, {60, 60}, m, 2);
  for (Method method : {Method::paper, Method::ellipsoid, Method::vector}) {
    double sum = 0;
    for (int t = 0; t < 20; ++t) {
      std::vector<Observation> obs;
      for (size_t i = 0; i < attitudes.size(); ++i)
        obs.push_back(
            sim::measure_pose(sensor, m, attitudes[i], 2.0, 10, rng, static_cast<int>(i)));
      FitOptions opt;
      opt.method = method;
      opt.reference_field_nT = m.norm();
      auto cal = fit(obs, opt);
      ASSERT_TRUE(cal) << cal.error().message;
      EXPECT_EQ(cal->noise_source, "residuals");
      sum += cal->noise_nT;
    }
    std::printf("%s: noise of one reading %.2f nT (true 2.00)\n",
                std::string(to_string(method)).c_str(), sum / 20);
    EXPECT_NEAR(sum / 20, 2.0, method == Method::paper ? 0.4 : 0.2) << to_string(method);
  }
}

TEST(Degenerate, TooFewPoses) {
  Case c = make_case(1);
  c.obs.resize(8);
  auto r = fit(c.obs, {});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::too_few_poses);
  EXPECT_NE(r.error().message.find("got 8"), std::string::npos);
}

TEST(Degenerate, AllLevel) {
  std::vector<Attitude> level;
  for (int i = 0; i < 18; ++i) level.push_back({20.0 * i, 0, 0});
  const Case c = make_case(2, level);
  auto r = fit(c.obs, {});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::degenerate);
  EXPECT_NE(r.error().message.find("level"), std::string::npos) << r.error().message;
  // Without attitudes the same data is caught by its geometry: a circle is coplanar.
  std::vector<Observation> anonymous = c.obs;
  for (auto& o : anonymous) o.attitude.reset();
  auto r2 = fit(anonymous, {});
  ASSERT_FALSE(r2);
  EXPECT_NE(r2.error().message.find("coplanar"), std::string::npos) << r2.error().message;
}

TEST(Degenerate, NarrowCone) {
  std::vector<Attitude> narrow;
  for (int i = 0; i < 18; ++i) narrow.push_back({3.0 * (i % 6), 4.0 * (i / 6), 2.0 * (i % 3)});
  const Case c = make_case(3, narrow);
  for (Method m : {Method::paper, Method::sphere, Method::diagonal, Method::ellipsoid,
                   Method::vector, Method::automatic}) {
    FitOptions opt;
    opt.method = m;
    auto r = fit(c.obs, opt);
    ASSERT_FALSE(r) << to_string(m);
    EXPECT_EQ(r.error().code, Errc::degenerate);
    EXPECT_NE(r.error().message.find("narrow cone"), std::string::npos) << r.error().message;
  }
}

// A yaw sweep with pitch within ±5° passes the 2 % planarity check, but its bound is 10⁵ nT per
// nT of noise: every method refuses it, naming the parameter and the direction not reached
// (before: `paper` exited 0 with an RMS error of 428 874 nT).
TEST(Degenerate, NearlyPlanarSetIsRefusedByEveryMethodNamingWhatIsMissing) {
  std::vector<Attitude> sweep;
  for (int i = 0; i < 18; ++i) sweep.push_back({20.0 * i, i % 2 ? 5.0 : -5.0, 0});
  const Case c = make_case(4, sweep);
  // (Not `vector`: the encoder attitudes determine its parameters there; the next test.)
  for (Method m : {Method::paper, Method::diagonal, Method::ellipsoid}) {
    FitOptions opt;
    opt.method = m;
    auto r = fit(c.obs, opt);
    ASSERT_FALSE(r) << to_string(m) << " accepted a nearly planar set";
    EXPECT_EQ(r.error().code, Errc::degenerate) << r.error().message;
    EXPECT_NE(r.error().message.find("cannot determine"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find("tilt the sensor so that the field points"), std::string::npos)
        << r.error().message;
  }
  // ±5° of pitch take the field ±4 000 nT off the sweep's plane, which fixes a sphere's four
  // parameters (sd about 7 per nT of noise) but not a scale per axis: `sphere` fits, and `auto`
  // falls back to it saying what it could not determine.
  FitOptions sphere;
  sphere.method = Method::sphere;
  EXPECT_TRUE(fit(c.obs, sphere));
  FitOptions automatic;
  automatic.method = Method::automatic;
  auto fallback = fit(c.obs, automatic);
  ASSERT_TRUE(fallback) << fallback.error().message;
  EXPECT_EQ(fallback->method, Method::sphere);
  ASSERT_FALSE(fallback->warnings.empty());
  bool limited = false;
  for (const auto& w : fallback->warnings) limited = limited || w.code == "model_limited";
  EXPECT_TRUE(limited);
  EXPECT_NE(fallback->model_choice.find("cannot determine W zz"), std::string::npos)
      << fallback->model_choice;
  // The seed's own 18 attitudes are poor for the vertical offset but can determine it.
  const Case seed = make_case(5, paper_18_attitudes());
  EXPECT_TRUE(fit(seed.obs, {})) << "the seed's attitudes refused";
}

// The gate of each model is its own information: the same ±5° yaw sweep that cannot determine an
// ellipsoid determines the vector model, whose Cramér–Rao sd of the offset there is several nT
// per nT of noise. Over 40 sensors the vector fit's offset errors stay within 2× that bound, and
// its own sd within 2× of it too.
TEST(VectorGate, ASweepWithPitchOfFiveDegreesIsFittedWithinTwiceItsCramerRaoBound) {
  std::vector<Attitude> sweep;
  for (int i = 0; i < 18; ++i) sweep.push_back({20.0 * i, i % 2 ? 5.0 : -5.0, 0});
  Vec3 sq = Vec3::Zero(), bound = Vec3::Zero();
  const int trials = 40;
  for (int t = 0; t < trials; ++t) {
    const Case c = make_case(600 + t, sweep);
    FitOptions opt = opts(Method::vector);
    opt.site_inclination_deg = seed_site().inclination_deg;
    auto cal = fit(c.obs, opt);
    ASSERT_TRUE(cal) << "trial " << t << ": " << cal.error().message;
    const auto p = crb(c, Method::vector);
    ASSERT_TRUE(cal->sd.available);
    for (int k = 0; k < 3; ++k) {
      const double e = cal->offset_nT[k] - c.sensor.offset_nT[k];
      sq[k] += e * e / trials;
      bound[k] += p.offset_nT[k] / trials;
      EXPECT_LT(cal->sd.offset_nT[k], 2 * p.offset_nT[k]) << "trial " << t << " axis " << k;
      EXPECT_GT(cal->sd.offset_nT[k], 0.5 * p.offset_nT[k]) << "trial " << t << " axis " << k;
    }
  }
  for (int k = 0; k < 3; ++k) {
    std::printf("axis %d: offset error RMS %.2f nT, Cramér–Rao sd %.2f nT (1 nT noise)\n", k,
                std::sqrt(sq[k]), bound[k]);
    EXPECT_LT(std::sqrt(sq[k]), 2 * bound[k]) << k;
  }
  EXPECT_GT(bound.maxCoeff(), 2.0) << "the sweep must be a hard case, or the test says little";
}

// `auto` on 9 well-spread poses of a sensor with 4 % scale errors and cross-axis terms: nothing
// larger than a sphere can be tested against it (the F test of the diagonal model has 3 degrees
// of freedom, the ellipsoid none), and the sphere leaves residuals hundreds of times the
// readings' spread. Over 20 sensors the fit is never a silent `usable` sphere: either a larger
// model was kept, or the result says the model is limited and, with the residual named, not
// usable.
TEST(Auto, NinePosesOfAFourPercentScaleSensorNeverGiveASilentSphere) {
  const Vec3 m = seed_site().vector_lab_nT();
  const auto attitudes = spread_attitudes(9, AttitudeLimits{60, 60}, m, 3);
  int flagged = 0;
  for (int t = 0; t < 20; ++t) {
    std::mt19937_64 rng(900 + t);
    sim::SensorModel sensor;
    std::uniform_real_distribution<double> u(-1, 1);
    sensor.sensor_matrix << 1.04, 0.01 * u(rng), 0.01 * u(rng), 0.01 * u(rng), 0.96, 0.01 * u(rng),
        0.01 * u(rng), 0.01 * u(rng), 1.0 + 0.02 * u(rng);
    sensor.offset_nT = sim::draw_xyz([&] { return 300 * u(rng); });
    const auto obs = observe(sensor, m, attitudes, 1.0, rng, 8);
    FitOptions opt;
    opt.method = Method::automatic;
    opt.resolution_nT = 1.0;
    auto cal = fit(obs, opt);
    if (!cal) continue;  // refusing is an answer
    const bool sphere_or_diagonal = cal->method != Method::ellipsoid;
    if (!sphere_or_diagonal) continue;
    bool limited = false, misfit = false;
    for (const auto& w : cal->warnings) {
      limited = limited || w.code == "model_limited";
      misfit = misfit ||
               (w.code == "model_misfit" && w.message.find("nT per pose") != std::string::npos);
    }
    EXPECT_TRUE(limited) << "trial " << t << ": " << ::testing::PrintToString(cal->warnings);
    EXPECT_TRUE(misfit) << "trial " << t << ": residual " << cal->residual_rms_nT << " nT";
    EXPECT_FALSE(cal->summary.usable) << "trial " << t;
    flagged += misfit;
  }
  std::printf("%d of 20 fits a sphere or diagonal model flagged model_misfit\n", flagged);
  // And where the smaller model does fit (a sensor whose only error is an offset), `auto` on
  // the same 9 poses stays usable and says nothing of a misfit.
  std::mt19937_64 rng(77);
  sim::SensorModel ideal;
  ideal.offset_nT = Vec3(120, -80, 40);
  auto cal = fit(observe(ideal, m, attitudes, 1.0, rng, 8), [] {
    FitOptions o;
    o.method = Method::automatic;
    o.resolution_nT = 1.0;
    return o;
  }());
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_TRUE(cal->summary.usable) << cal->summary.brief();
  for (const auto& w : cal->warnings) EXPECT_NE(w.code, "model_misfit") << w.message;
}

TEST(Degenerate, NotFiniteAndMissingAttitudes) {
  Case c = make_case(4);
  c.obs[3].field_nT.y() = std::nan("");
  auto r = fit(c.obs, {});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::bad_input);
  EXPECT_NE(r.error().message.find("observation 4"), std::string::npos);
  Case d = make_case(5);
  d.obs[0].attitude.reset();
  auto v = fit(d.obs, opts(Method::vector));
  ASSERT_FALSE(v);
  EXPECT_EQ(v.error().code, Errc::unsupported);
}

TEST(Options, InvalidOptionsAreNamed) {
  const Case c = make_case(6);
  auto r = fit(c.obs, opts(Method::ellipsoid, -5));
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::bad_input);
  EXPECT_NE(r.error().message.find("reference_field_nT"), std::string::npos);
  EXPECT_EQ(parse_method("vector"), Method::vector);
  EXPECT_FALSE(parse_method("magic"));
}

// Noise that is not what it seems is named: the quantisation of an instrument whose readings do
// not dither, and a noise estimate inflated by a few large residuals the test could not reject.
TEST(Noise, QuantisationAndInflatedNoiseAreNamed) {
  std::mt19937_64 rng(23);
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  const auto sensor = sim::random_sensor(rng);
  const auto attitudes = spread_attitudes(30, {60, 60}, m, 4);
  // An instrument of 10 nT resolution with 0.5 nT of noise: every reading of a pose is the same
  // count (spread 0), and the pose means carry 10/√12 = 2.9 nT of rounding error.
  std::vector<Observation> quantised;
  std::normal_distribution<double> g(0, 0.5);
  for (size_t i = 0; i < attitudes.size(); ++i) {
    Observation o;
    const Vec3 t = sim::true_reading(sensor, m, attitudes[i]);
    for (int k = 0; k < 3; ++k) o.field_nT[k] = 10 * std::round(t[k] / 10 + g(rng) / 10);
    o.attitude = attitudes[i];
    o.num_samples = 10;
    o.spread_nT = 0.0;
    o.pose = static_cast<int>(i);
    quantised.push_back(o);
  }
  FitOptions opt;
  opt.reference_field_nT = m.norm();
  auto plain = fit(quantised, opt);
  ASSERT_TRUE(plain) << plain.error().message;
  opt.resolution_nT = 10;
  auto named = fit(quantised, opt);
  ASSERT_TRUE(named) << named.error().message;
  const auto has = [](const Calibration& c, const std::string& text) {
    for (const auto& w : c.warnings)
      if (w.message.find(text) != std::string::npos) return true;
    return false;
  };
  EXPECT_TRUE(has(*named, "quantisation")) << ::testing::PrintToString(named->warnings);
  EXPECT_FALSE(has(*named, "disturbance between poses"))
      << ::testing::PrintToString(named->warnings);

  // 40 poses of 1 nT noise, 12 of them displaced radially by ±4 σ: none far enough for the
  // Bonferroni test at 40 poses, together enough to inflate the classical noise estimate, which
  // the residuals' robust scale shows.
  std::vector<Observation> obs;
  const auto many = spread_attitudes(40, {60, 60}, m, 6);
  for (size_t i = 0; i < many.size(); ++i)
    obs.push_back(sim::measure_pose(sensor, m, many[i], 1.0, 1, rng, static_cast<int>(i)));
  for (size_t i = 0; i < 12; ++i)
    obs[3 * i].field_nT +=
        (i % 2 ? 4.0 : -4.0) * (obs[3 * i].field_nT - sensor.offset_nT).normalized();
  FitOptions o2;
  o2.reference_field_nT = m.norm();
  auto inflated = fit(obs, o2);
  ASSERT_TRUE(inflated) << inflated.error().message;
  EXPECT_TRUE(has(*inflated, "robust scale")) << ::testing::PrintToString(inflated->warnings);
  // Clean, the same poses raise no such warning.
  std::vector<Observation> clean;
  for (size_t i = 0; i < many.size(); ++i)
    clean.push_back(sim::measure_pose(sensor, m, many[i], 1.0, 1, rng, static_cast<int>(i)));
  auto quiet = fit(clean, o2);
  ASSERT_TRUE(quiet);
  EXPECT_FALSE(has(*quiet, "robust scale")) << ::testing::PrintToString(quiet->warnings);
}
