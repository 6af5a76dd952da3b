// The seed paper's Tables 1–4 as fixtures (../shared/seed/paper-tables.csv, copied into
// tests/data). Each table has 9 poses: the 9-term paper fit must pass through every one of them
// (9 equations, 9 unknowns) — an algebraic fact independent of the paper's printed R.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "calib/calibration.hpp"
#include "calib/sample_csv.hpp"
#include "test_support.hpp"

using namespace magrig;

namespace {
std::vector<Observation> table_rows(int table) {
  std::ifstream in(magrig::testing::source_dir() + "/tests/data/paper-tables.csv");
  std::stringstream ss;
  ss << in.rdbuf();
  auto t = parse_sample_csv(ss.str(), "paper-tables.csv");
  EXPECT_TRUE(t) << (t ? "" : t.error().message);
  std::vector<Observation> out;
  if (!t) return out;
  for (const auto& r : t->rows)
    if (r.fields.at("table") == std::to_string(table)) out.push_back(r.observation);
  return out;
}
}  // namespace

TEST(SeedTables, EachTableHasNinePosesAndSessions) {
  for (int table = 1; table <= 4; ++table) EXPECT_EQ(table_rows(table).size(), 9u) << table;
}

TEST(SeedTables, PaperFitInterpolatesEachTable) {
  for (int table = 1; table <= 4; ++table) {
    const auto rows = table_rows(table);
    FitOptions opt;
    opt.method = Method::paper;
    auto cal = fit(rows, opt);
    if (!cal) {
      // A 9-point algebraic fit need not be an ellipsoid; then the error must say so.
      EXPECT_EQ(cal.error().code, Errc::not_ellipsoid) << table << ": " << cal.error().message;
      continue;
    }
    EXPECT_LT(cal->residual_max_nT, 1e-3) << "table " << table;
    EXPECT_EQ(cal->noise_source, "none");  // no redundancy left for an uncertainty
  }
}

TEST(SeedTables, NinePoseFitsSayTheyHaveNoUncertainty) {
  // 9 poses for 9 parameters: nothing is left to measure the noise, so no sd may be presented.
  for (int table = 1; table <= 4; ++table) {
    FitOptions opt;
    opt.method = Method::ellipsoid;
    auto cal = fit(table_rows(table), opt);
    ASSERT_TRUE(cal) << "table " << table << ": " << cal.error().message;
    EXPECT_FALSE(cal->sd.available);
    bool said = false;
    for (const auto& w : cal->warnings)
      said = said || w.message.find("no redundancy") != std::string::npos;
    EXPECT_TRUE(said) << table;
  }
}
