// Generated schedules are planned for the site's field direction (site.inclination_deg,
// site.declination_deg), not the seed laboratory's: at a site with −60° inclination, the set
// planned for it determines the offset better than the same count planned for +57.4°.
#include "daemon/job_spec.hpp"

#include <gtest/gtest.h>

#include <cstdio>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "config/daemon_config.hpp"

using namespace magrig;

namespace {
config::DaemonConfig config_with(const nlohmann::json& site) {
  nlohmann::json j = {{"turntable", {{"port", 1}}},
                      {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}}};
  if (!site.is_null()) j["site"] = site;
  auto c = config::parse_daemon_config(j);
  EXPECT_TRUE(c) << c.error();
  return *c;
}

double worst_offset_sd(const std::vector<Attitude>& attitudes, const Vec3& field) {
  PoseSetTruth truth{field, Mat3::Identity(), Vec3::Zero(), 1.0, 4};
  auto p = predict_uncertainty(attitudes, truth, Method::ellipsoid, field.norm());
  EXPECT_TRUE(p) << p.error().message;
  return p ? p->offset_nT.maxCoeff() : 0;
}
}  // namespace

TEST(JobSpec, GeneratedSchedulesArePlannedForTheSitesField) {
  const nlohmann::json spec = {{"schedule", {{"count", 12}}}};
  const auto at_site = config_with({{"inclination_deg", -60}, {"declination_deg", 20}});
  const auto seed_lab = config_with(nullptr);
  auto planned = daemon::parse_job_spec(spec, {}, at_site);
  auto default_planned = daemon::parse_job_spec(spec, {}, seed_lab);
  ASSERT_TRUE(planned) << planned.error();
  ASSERT_TRUE(default_planned) << default_planned.error();
  const Vec3 field = field_vector_lab(50000, -60, 20);
  const double site_sd = worst_offset_sd(planned->attitudes, field);
  const double default_sd = worst_offset_sd(default_planned->attitudes, field);
  std::printf(
      "12 generated poses at inclination -60°: worst offset sd %.2f nT planned for the site, "
      "%.2f nT planned for +57.4° (per nT of reading noise, 4 readings)\n",
      site_sd, default_sd);
  EXPECT_LT(site_sd * 1.5, default_sd);
}

TEST(JobSpec, TheSitesDirectionIsRangeChecked) {
  nlohmann::json j = {{"turntable", {{"port", 1}}},
                      {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
                      {"site", {{"inclination_deg", 95}}}};
  auto c = config::parse_daemon_config(j);
  ASSERT_FALSE(c);
  EXPECT_NE(c.error().find("site.inclination_deg"), std::string::npos) << c.error();
}
