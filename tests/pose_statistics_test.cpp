// Spike rejection within a pose, on quantised readings like the HMR2300's (6.67 nT counts).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <random>

#include "calib/pose_statistics.hpp"
#include "drivers/hmr2300_codec.hpp"

using magrig::robust_pose_statistics;
using magrig::Vec3;

namespace {
constexpr double q = magrig::drivers::hmr2300::kNanoteslaPerCount;
}

// Found by the fault test: with most readings equal, the smallest step seen was the spike
// itself, which then set the threshold, and the spikes were averaged in (1494 nT of spread).
TEST(PoseStatistics, SpikesAmongEqualQuantisedReadingsAreRejected) {
  const Vec3 steady(300 * q, -1200 * q, 6000 * q);
  std::vector<Vec3> r(8, steady);
  r[2].x() += 750 * q;  // +5000 nT
  r[5].x() += 750 * q;
  r[6].z() -= 750 * q;
  const auto s = robust_pose_statistics(r, q);
  EXPECT_EQ(s.kept, 5);
  EXPECT_TRUE(s.rejected[2] && s.rejected[5] && s.rejected[6]);
  EXPECT_NEAR((s.mean_nT - steady).norm(), 0.0, 1e-9);
}

TEST(PoseStatistics, OneQuantumOfNoiseIsNotASpike) {
  std::vector<Vec3> r;
  for (int i = 0; i < 8; ++i)
    r.push_back(Vec3((300 + i % 2) * q, -1200 * q, (6000 - i % 3 / 2) * q));
  const auto s = robust_pose_statistics(r, q);
  EXPECT_EQ(s.kept, 8);
  EXPECT_NEAR(s.mean_nT.x(), 300.5 * q, 1e-9);
}

// Stationarity of a burst: clean, quantised bursts pass (false alarms counted against the
// documented 1 in 1 000), and a ramp, a step or a move's worth of sweep never does.
namespace {
std::vector<Vec3> burst(std::mt19937_64& rng, int n, double noise_nT, double quantum_nT,
                        const std::function<Vec3(int)>& truth) {
  std::normal_distribution<double> e(0, noise_nT);
  std::vector<Vec3> r;
  for (int i = 0; i < n; ++i) {
    Vec3 v = truth(i);
    for (int k = 0; k < 3; ++k) v[k] = quantum_nT * std::round((v[k] + e(rng)) / quantum_nT);
    r.push_back(v);
  }
  return r;
}
const Vec3 kField(21000, -3400, 41000);
}  // namespace

TEST(BurstStationarity, CleanQuantisedBurstsPassAtTheDocumentedRate) {
  std::mt19937_64 rng(7);
  for (const auto& [noise, quantum] :
       {std::pair{1.0, 1.0}, std::pair{1.0, q}, std::pair{3.0, 0.01}, std::pair{0.2, 1.0}})
    for (int n : {6, 8, 20}) {
      int alarms = 0;
      const int trials = 20000;
      for (int t = 0; t < trials; ++t)
        alarms += !magrig::burst_stationarity(
                       burst(rng, n, noise, quantum, [](int) { return kField; }), quantum)
                       .stationary;
      std::printf("noise %.1f nT, quantum %.2f nT, %d readings: %d false alarms in %d\n", noise,
                  quantum, n, alarms, trials);
      EXPECT_LE(alarms, trials / 500) << "at most 2 in 1 000";
    }
}

TEST(BurstStationarity, ARampAStepOrASweepIsNeverStationary) {
  std::mt19937_64 rng(8);
  for (int t = 0; t < 200; ++t) {
    // A drift of 5 nT per reading at 1 nT noise (35 nT over 8 readings).
    const auto ramp = magrig::burst_stationarity(
        burst(rng, 8, 1.0, 1.0, [](int i) { return Vec3(kField + Vec3(0, 0, 5.0 * i)); }), 1.0);
    EXPECT_FALSE(ramp.stationary);
    EXPECT_EQ(ramp.axis, 2);
    // The last two of eight readings 40 nT off (a door, a truck, the table moving again).
    const auto step = magrig::burst_stationarity(
        burst(rng, 8, 1.0, 1.0,
              [](int i) { return Vec3(kField + Vec3(i >= 6 ? 40.0 : 0.0, 0, 0)); }),
        1.0);
    EXPECT_FALSE(step.stationary) << step.t;
    EXPECT_EQ(step.kind, "step");
    // Twenty readings of a yaw move of 30° streamed during the move (the rig that found it):
    // the field sweeps thousands of nT.
    const auto sweep = magrig::burst_stationarity(
        burst(rng, 20, 1.0, q,
              [](int i) {
                const double yaw = (345.0 + 1.5 * i) * M_PI / 180;
                return Vec3(46000 * std::cos(yaw) * 0.54, 46000 * std::sin(yaw) * 0.54, 38700);
              }),
        q);
    EXPECT_FALSE(sweep.stationary);
    EXPECT_GT(std::abs(sweep.change_nT), 1000) << sweep.describe();
  }
}

TEST(BurstStationarity, ALoneSpikeOrOneCountFlippingIsStationary) {
  std::vector<Vec3> r(8, Vec3(300 * q, -1200 * q, 6000 * q));
  r[7].x() += 750 * q;  // a 5 000 nT spike at the end: the spike test's business
  EXPECT_TRUE(magrig::burst_stationarity(r, q).stationary)
      << magrig::burst_stationarity(r, q).describe();
  std::vector<Vec3> flip(8, Vec3(300 * q, -1200 * q, 6000 * q));
  for (int i = 4; i < 8; ++i) flip[static_cast<size_t>(i)].y() += q;  // one count, mid-burst
  EXPECT_TRUE(magrig::burst_stationarity(flip, q).stationary);
}

TEST(BurstStationarity, SpreadFarAboveNeedsTheQuantumAndTheSessionsOtherPoses) {
  EXPECT_FALSE(magrig::spread_far_above(25, {1.0, 1.1}, 1.0));  // too few others to compare
  EXPECT_TRUE(magrig::spread_far_above(25, {1.0, 1.1, 0.9}, 1.0));
  EXPECT_FALSE(magrig::spread_far_above(9, {0.1, 0.1, 0.1}, 1.0));   // within ten quanta
  EXPECT_FALSE(magrig::spread_far_above(25, {3.0, 3.0, 3.0}, 1.0));  // a noisy instrument
}
