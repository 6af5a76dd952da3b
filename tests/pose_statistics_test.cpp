// Spike rejection within a pose, on quantised readings like the HMR2300's (6.67 nT counts).
#include <gtest/gtest.h>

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
