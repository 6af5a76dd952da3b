// The paper's Table 5 for simulated data: a without-iron and a with-iron session at the seed's
// attitudes, validated at the 9 Table 5 attitudes.
#include <gtest/gtest.h>

#include "calib/compensation.hpp"
#include "test_support.hpp"

using namespace magrig;
using namespace magrig::testing;

TEST(Compensation, WithIronErrorsShrinkToNoiseAfterCorrection) {
  std::mt19937_64 rng(21);
  const auto sensor = sim::random_sensor(rng);
  const auto iron = sim::random_iron_block(rng);
  const auto sensor_iron = sim::with_iron(sensor, iron);
  const Vec3 m = seed_site().vector_lab_nT();
  const auto attitudes = spread18();
  auto without = fit(observe(sensor, m, attitudes, 1.0, rng, 4), {});
  ASSERT_TRUE(without) << without.error().message;
  FitOptions with_opt;
  with_opt.reference_field_nT = without->field_nT;  // the without-iron session is the reference
  auto with = fit(observe(sensor_iron, m, attitudes, 1.0, rng, 4), with_opt);
  ASSERT_TRUE(with) << with.error().message;

  const auto validation = paper_validation_attitudes();
  const auto v0 = observe(sensor, m, validation, 1.0, rng, 4);
  const auto v1 = observe(sensor_iron, m, validation, 1.0, rng, 4);
  auto table = compare_sessions(*without, *with, v0, v1);
  ASSERT_TRUE(table) << table.error().message;
  ASSERT_EQ(table->rows.size(), 9u);
  // The block disturbs the total field by hundreds of nT, as in the paper ...
  EXPECT_GT(table->max_abs_error_before_nT, 100);
  // ... and correction leaves only noise: each corrected total has sd ≲ 0.5 nT (4 readings), the
  // difference ≲ 0.7 nT, plus the fits' own uncertainty at extrapolated attitudes.
  EXPECT_LT(table->max_abs_error_after_nT, 6.0);
  EXPECT_LT(table->rms_error_after_nT, table->rms_error_before_nT / 20);
  for (const auto& r : table->rows)
    EXPECT_NEAR(r.error_before_nT, r.with_iron_total_nT - r.without_iron_total_nT, 1e-9);
  EXPECT_FALSE(table->field_deviation_nT);  // with-iron used the reference convention

  const auto corrected = compensate(*with, v1);
  EXPECT_NEAR(corrected[0].norm(), table->rows[0].with_iron_corrected_nT, 1e-9);
}

TEST(Compensation, MismatchedValidationSetsAreAnError) {
  Calibration c;
  std::vector<Observation> a(3), b(2);
  auto r = compare_sessions(c, c, a, b);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::bad_input);
}
