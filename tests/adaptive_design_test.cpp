// Adaptive sessions against the simulator's physics (issue 12, item 5): a Monte Carlo over
// random sensors, each session run by the same decision the daemon's runner calls after every
// pose. The fixed designs' pose counts come from the Cramér–Rao bound for the same true sensor
// and noise, independently of the adaptive loop.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>

#include "calib/adaptive_design.hpp"
#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/pose_planning.hpp"
#include "sim/physics.hpp"

using namespace magrig;

namespace {

constexpr double kNoise_nT = 10;  // per reading
constexpr int kReadings = 10;     // per pose
constexpr double kTarget_nT = 2.5;

PlanRequest rig() {
  PlanRequest r;  // yaw all round, pitch and roll within ±60°
  const sim::SiteField site;
  r.inclination_deg = site.inclination_deg;
  r.declination_deg = site.declination_deg;
  return r;
}

// The smallest count of a fixed design (made by `make`) whose worst offset sd, for this sensor
// and noise, is at most the target.
template <typename Make>
int poses_needed(const sim::SensorModel& sensor, Make make) {
  PoseSetTruth t;
  t.field_lab_nT = sim::SiteField{}.vector_lab_nT();
  t.sensor_matrix = sensor.sensor_matrix;
  t.offset_nT = sensor.offset_nT;
  t.noise_nT = kNoise_nT;
  t.readings_per_pose = kReadings;
  for (int n = 12; n <= 400; ++n) {
    auto sd = predict_uncertainty(make(n), t, Method::ellipsoid);
    if (sd && sd->offset_nT.maxCoeff() <= kTarget_nT) return n;
  }
  return 401;
}

}  // namespace

TEST(AdaptiveDesign, ReachesTheTargetWithAtMostSixtyPercentOfAFixedDesignsPoses) {
  const PlanRequest planning = rig();
  const Vec3 field = sim::SiteField{}.vector_lab_nT();
  PlanRequest start_req = planning;
  start_req.count = 15;  // the daemon's start for the ellipsoid (daemon::adaptive_start_poses)
  const auto start = plan_attitudes(start_req);
  ASSERT_TRUE(start) << start.error().message;
  const StopRule stop{kTarget_nT, 200};
  constexpr int kRuns = 16;
  double adaptive_total = 0, generated_total = 0, planned_total = 0, z2 = 0;
  int met = 0, components = 0;
  std::mt19937_64 rng(2026);
  const Vec3 u = field.normalized();
  for (int run = 0; run < kRuns; ++run) {
    const auto sensor = sim::random_sensor(rng);
    std::vector<Observation> obs;
    for (const auto& a : start->attitudes)
      obs.push_back(sim::measure_pose(sensor, field, a, kNoise_nT, kReadings, rng,
                                      static_cast<int>(obs.size())));
    AdaptiveDecision d;
    while (true) {
      d = adaptive_decision(obs, FitOptions{}, planning, stop);
      if (!d.next) break;
      obs.push_back(sim::measure_pose(sensor, field, *d.next, kNoise_nT, kReadings, rng,
                                      static_cast<int>(obs.size())));
    }
    const int generated = poses_needed(sensor, [&](int n) {
      return spread_attitudes(n, AttitudeLimits{60, 60}, u, 1);
    });
    const int planned = poses_needed(sensor, [&](int n) {
      PlanRequest p = planning;
      p.count = n;
      p.restarts = 2;
      return plan_attitudes(p)->attitudes;
    });
    met += d.reason == "target_met";
    adaptive_total += static_cast<double>(obs.size());
    generated_total += generated;
    planned_total += planned;
    // The stop is honest: the true offset error is of the size the session said it was.
    const auto cal = fit(obs, FitOptions{});
    ASSERT_TRUE(cal) << cal.error().message;
    ASSERT_TRUE(d.offset_sd_nT);
    for (int k = 0; k < 3; ++k) {
      const double z = (cal->offset_nT[k] - sensor.offset_nT[k]) / (*d.offset_sd_nT)[k];
      z2 += z * z;
      ++components;
    }
    std::printf(
        "run %2d: adaptive %3zu poses (%s, worst sd %.2f nT); fixed designs need %d "
        "(generated), %d (planned)\n",
        run, obs.size(), d.reason.c_str(), d.offset_sd_nT ? d.offset_sd_nT->maxCoeff() : -1.0,
        generated, planned);
  }
  const double ratio_generated = adaptive_total / generated_total;
  const double ratio_planned = adaptive_total / planned_total;
  const double z_rms = std::sqrt(z2 / components);
  std::printf(
      "adaptive / generated fixed design: %.3f; adaptive / planned fixed design: %.3f; "
      "true-error z RMS %.2f; target met in %d of %d\n",
      ratio_generated, ratio_planned, z_rms, met, kRuns);
  EXPECT_EQ(met, kRuns);
  EXPECT_LE(ratio_generated, 0.6);  // issue 12's target, against today's generator
  // Against the best fixed design it can only be about even (a sequential design cannot beat an
  // optimal one by much); what it adds is stopping when the measured noise says it may.
  EXPECT_LE(ratio_planned, 1.3);
  EXPECT_LE(z_rms, 1.35);
}

// The next attitude is the best single addition the grid and the refinement find: no attitude
// of a fine random sample of the reach does better by the offset criterion.
TEST(AdaptiveDesign, NextAttitudeIsTheBestSingleAddition) {
  PlanRequest req = rig();
  req.criterion = PlanCriterion::offset;
  req.count = 12;
  const auto base = plan_attitudes(req);
  ASSERT_TRUE(base);
  const auto next = next_attitude(base->attitudes, req);
  ASSERT_TRUE(next) << next.error().message;
  const auto value = [&](const Attitude& a) {
    auto set = base->attitudes;
    set.push_back(a);
    return evaluate_attitudes(set, req)->criterion;
  };
  const double chosen = value(*next);
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  int better = 0;
  for (int i = 0; i < 2000; ++i)
    better += value({yaw(rng), tilt(rng), tilt(rng)}) < chosen * (1 - 1e-3);
  EXPECT_EQ(better, 0);
  EXPECT_LE(std::abs(next->pitch_deg), 60);
  EXPECT_LE(std::abs(next->roll_deg), 60);
  // A two-axis table: roll stays 0.
  req.reach.roll = {0, 0};
  const auto two = next_attitude(base->attitudes, req);
  ASSERT_TRUE(two);
  EXPECT_EQ(two->roll_deg, 0);
}
