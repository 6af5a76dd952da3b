// Grouping readings into poses, against statistics computed here directly from the readings.
#include "calib/pose_grouping.hpp"
#include "sim/physics.hpp"

#include <gtest/gtest.h>

#include <random>

using namespace magrig;

TEST(PoseGrouping, MeanCountAndSpreadPoolAsIfEveryReadingWereSeenAtOnce) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(0, 2.5);
  PoseGrouper grouper;
  std::vector<std::vector<Vec3>> readings(3);
  const Vec3 truth[] = {{20000, 100, 40000}, {-5000, 19000, 41000}, {100, -300, -46000}};
  int line = 1;
  for (int round = 0; round < 40; ++round)
    for (int p = 0; p < 3; ++p) {
      // Rows of one reading, and rows that are means of several with their spread.
      const int n = 1 + (round * 7 + p) % 5;
      std::vector<Vec3> part;
      for (int k = 0; k < n; ++k)
        part.push_back(truth[p] + sim::draw_xyz([&] { return noise(rng); }));
      Vec3 mean = Vec3::Zero();
      for (const auto& r : part) mean += r / n;
      Observation row;
      row.field_nT = mean;
      row.num_samples = n;
      row.pose = 10 + p;
      row.attitude = Attitude{p * 90.0, 10, -20};
      if (n > 1) {
        double ss = 0;
        for (const auto& r : part) ss += (r - mean).squaredNorm();
        row.spread_nT = std::sqrt(ss / (3 * (n - 1)));
      }
      ASSERT_FALSE(grouper.add("s/" + std::to_string(p), row, ++line));
      readings[static_cast<size_t>(p)].insert(readings[static_cast<size_t>(p)].end(), part.begin(),
                                              part.end());
    }
  const auto poses = grouper.poses();
  ASSERT_EQ(poses.size(), 3u);
  for (int p = 0; p < 3; ++p) {
    const auto& all = readings[static_cast<size_t>(p)];
    Vec3 mean = Vec3::Zero();
    for (const auto& r : all) mean += r;
    mean /= double(all.size());
    double ss = 0;
    for (const auto& r : all) ss += (r - mean).squaredNorm();
    const auto& o = poses[static_cast<size_t>(p)];
    EXPECT_EQ(o.pose, 10 + p);  // in the order first seen
    EXPECT_EQ(o.num_samples, static_cast<int>(all.size()));
    EXPECT_LT((o.field_nT - mean).norm(), 1e-9);
    ASSERT_TRUE(o.spread_nT);
    EXPECT_NEAR(*o.spread_nT, std::sqrt(ss / (3 * (double(all.size()) - 1))), 1e-9);
    EXPECT_NEAR(*o.spread_nT, 2.5, 0.3);
    EXPECT_EQ(o.attitude->yaw_deg, p * 90.0);
  }
}

TEST(PoseGrouping, OneRowKeepsItsOwnSpreadAndAMeanWithoutOneLeavesItUnknown) {
  PoseGrouper g;
  Observation a;
  a.num_samples = 8;
  a.spread_nT = 1.5;
  ASSERT_FALSE(g.add("a", a, 2));
  Observation b;
  b.num_samples = 4;  // a mean of four with no spread: the pooled spread cannot be known
  ASSERT_FALSE(g.add("b", b, 3));
  ASSERT_FALSE(g.add("b", Observation{}, 4));
  const auto poses = g.poses();
  EXPECT_EQ(*poses[0].spread_nT, 1.5);
  EXPECT_EQ(poses[1].num_samples, 5);
  EXPECT_FALSE(poses[1].spread_nT);
}

TEST(PoseGrouping, ReadingsOfOnePoseAtDifferentAttitudesAreRefusedNamingBothLines) {
  PoseGrouper g;
  Observation row;
  row.pose = 4;
  row.attitude = Attitude{359.999, 0, 0};
  ASSERT_FALSE(g.add("k", row, 7));
  row.attitude = Attitude{-0.001, 0.005, 0};  // the same attitude: yaw wraps
  EXPECT_FALSE(g.add("k", row, 8));
  row.attitude = Attitude{0, 5, 0};
  const auto why = g.add("k", row, 9);
  ASSERT_TRUE(why);
  EXPECT_NE(why->find("pose 4"), std::string::npos) << *why;
  EXPECT_NE(why->find("line 7"), std::string::npos) << *why;
  EXPECT_NE(why->find("pitch 5"), std::string::npos) << *why;
  EXPECT_EQ(g.poses()[0].num_samples, 2);  // the refused row was not added
}
