// Pose ordering and the session-time model (issue 12, items 2 and 3) against independent
// expectations: the simulator's own axis mechanics for a move's time, brute force over every
// order for small sets, the spanning-tree bound for large ones.
#include <gtest/gtest.h>

#include <algorithm>
#include <numeric>
#include <random>

#include "calib/pose_order.hpp"
#include "calib/pose_planning.hpp"
#include "sim/turntable_model.hpp"

using namespace magrig;

namespace {

std::vector<Attitude> random_attitudes(int n, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  std::vector<Attitude> out;
  for (int i = 0; i < n; ++i) out.push_back({yaw(rng), tilt(rng), tilt(rng)});
  return out;
}

}  // namespace

// A move's time as the simulated turntable takes it (its trapezoidal mechanics, stepped at
// 1 ms), from short triangles to long trapezoids, at the simulator's rate and acceleration.
TEST(PoseOrder, MoveTimeIsTheTurntablesOwn) {
  const AxisMotion axis{10, 20, false};
  for (double distance : {0.3, 2.0, 5.0, 10.0, 45.0, 170.0}) {
    sim::TurntableModel table(1);
    table.set_enabled(true);
    table.axis(0).rate_deg_per_s = axis.rate_deg_per_s;
    table.axis(0).acceleration_deg_per_s2 = axis.acceleration_deg_per_s2;
    table.axis(0).target_deg = distance;
    table.start();
    double t = 0;
    const double dt = 1e-3;
    while (table.axis(0).moving && t < 100) {
      table.step(dt);
      t += dt;
    }
    const double predicted = axis_move_s(distance, axis);
    std::printf("%6.1f°: simulator %.3f s, model %.3f s\n", distance, t, predicted);
    // The simulator snaps to its goal within a step of arriving: some 20 ms early.
    EXPECT_NEAR(t, predicted, 0.005 * predicted + 0.025) << distance << "°";
  }
  // All axes together: the slowest one.
  const RigMotion motion{AxisMotion{10, 20}, AxisMotion{5, 10}, AxisMotion{10, 20}};
  EXPECT_DOUBLE_EQ(move_s({0, 0, 0}, {90, 10, 30}, motion),
                   std::max({axis_move_s(90, motion[0]), axis_move_s(10, motion[1]),
                             axis_move_s(30, motion[2])}));
}

TEST(PoseOrder, ContinuousYawTakesTheShortWayRound) {
  RigMotion motion;
  EXPECT_DOUBLE_EQ(move_s({350, 0, 0}, {10, 0, 0}, motion), axis_move_s(340, motion[0]));
  motion[0].continuous = true;
  EXPECT_DOUBLE_EQ(move_s({350, 0, 0}, {10, 0, 0}, motion), axis_move_s(20, motion[0]));
  EXPECT_DOUBLE_EQ(move_s({0, 0, 0}, {720, 0, 0}, motion), 0);
}

// Exact up to kExactOrderMax: equal to the best of every permutation on small sets.
TEST(PoseOrder, HeldKarpEqualsBruteForce) {
  std::mt19937_64 rng(3);
  RigMotion motion{AxisMotion{10, 20}, AxisMotion{5, 8}, AxisMotion{5, 8}};
  for (int trial = 0; trial < 12; ++trial) {
    const int n = 4 + trial % 4;  // 4–7 poses: up to 5 040 orders
    const auto att = random_attitudes(n, rng);
    const Attitude start{0, 0, 0};
    std::vector<int> perm(static_cast<size_t>(n));
    std::iota(perm.begin(), perm.end(), 0);
    double best = INFINITY;
    do best = std::min(best, travel_s(att, perm, motion, start));
    while (std::next_permutation(perm.begin(), perm.end()));
    const auto o = order_attitudes(att, motion, start);
    EXPECT_TRUE(o.exact);
    EXPECT_NEAR(o.travel_s, best, 1e-5 * best) << n << " poses";
    EXPECT_LE(o.lower_bound_s, o.travel_s + 1e-9);
    // Each attitude once.
    std::vector<int> sorted = o.order;
    std::sort(sorted.begin(), sorted.end());
    EXPECT_EQ(sorted, std::vector<int>(perm.begin(), perm.end()));
  }
}

// Beyond the exact limit: never worse than the list as given or its nearest-neighbour start,
// and within the reported gap of the spanning-tree bound.
TEST(PoseOrder, HeuristicBeyondEighteenReportsItsGap) {
  std::mt19937_64 rng(4);
  const RigMotion motion;
  for (int n : {19, 30, 60}) {
    const auto att = random_attitudes(n, rng);
    std::vector<int> given(static_cast<size_t>(n));
    std::iota(given.begin(), given.end(), 0);
    const auto o = order_attitudes(att, motion);
    EXPECT_FALSE(o.exact);
    EXPECT_EQ(o.order.size(), att.size());
    EXPECT_LT(o.travel_s, travel_s(att, given, motion));
    EXPECT_GE(o.travel_s, o.lower_bound_s);
    std::printf("%d poses: %.1f s ordered, %.1f s as given, bound %.1f s (gap %.0f %%)\n", n,
                o.travel_s, travel_s(att, given, motion), o.lower_bound_s,
                100 * (o.travel_s / o.lower_bound_s - 1));
    EXPECT_LT(o.travel_s, 2 * o.lower_bound_s);  // a spanning tree doubled bounds any good path
  }
}

// Ordering the seed's 18 and the exact solution at 18 (the largest exact case).
TEST(PoseOrder, PaperEighteenOrdered) {
  const auto att = paper_18_attitudes();
  const RigMotion motion;
  std::vector<int> given(att.size());
  std::iota(given.begin(), given.end(), 0);
  const auto o = order_attitudes(att, motion);
  EXPECT_TRUE(o.exact);
  std::printf("paper-18: %.1f s as given, %.1f s ordered (bound %.1f s)\n",
              travel_s(att, given, motion), o.travel_s, o.lower_bound_s);
  EXPECT_LE(o.travel_s, travel_s(att, given, motion) + 1e-9);
}

TEST(PoseOrder, SessionTimeAddsMovesSettleAndReadings) {
  const std::vector<Attitude> att{{90, 0, 0}, {90, 30, 0}};
  const RigMotion motion;
  const SessionTiming timing{1.5, 2, 10, 5};
  const auto t = predict_session_time(att, {0, 1}, motion, timing);
  EXPECT_DOUBLE_EQ(t.moves_s, axis_move_s(90, motion[0]) + axis_move_s(30, motion[1]));
  EXPECT_DOUBLE_EQ(t.settle_s, 3.0);
  EXPECT_DOUBLE_EQ(t.readings_s, 2 * 12 / 5.0);
  EXPECT_DOUBLE_EQ(t.total_s(), t.moves_s + 3.0 + 4.8);
}
