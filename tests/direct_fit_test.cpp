#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <random>

#include "calib/direct_fit.hpp"

using namespace magrig;

namespace {
// Points on a known ellipsoid x = c + A·u, |u| = 1.
std::vector<Vec3> ellipsoid_points(const Mat3& a, const Vec3& c, int n, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0, 1);
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i) pts.push_back(c + a * Vec3(g(rng), g(rng), g(rng)).normalized());
  return pts;
}
Mat3 truth_a() {
  Mat3 a;
  a << 1.04, 0.02, -0.01, 0.015, 0.97, 0.03, -0.02, 0.01, 1.01;
  return a;
}
}  // namespace

TEST(DirectFit, LiGriffithsRecoversAnExactEllipsoid) {
  std::mt19937_64 rng(3);
  const Vec3 c(0.02, -0.015, 0.01);
  ScatterAccumulator acc(1.0);
  for (const Vec3& p : ellipsoid_points(truth_a(), c, 50, rng)) acc.add(p);
  auto q = li_griffiths_fit(acc.scatter());
  ASSERT_TRUE(q) << q.error().message;
  auto g = ellipsoid_from_quadric(*q);
  ASSERT_TRUE(g) << g.error().message;
  EXPECT_TRUE(g->centre.isApprox(c, 1e-8));
  // W_unit·A is a rotation for an exact fit: (W A)(W A)ᵀ = I.
  const Mat3 wa = g->w_unit * truth_a();
  EXPECT_TRUE((wa * wa.transpose()).isApprox(Mat3::Identity(), 1e-8));
}

TEST(DirectFit, BlockedAccumulationEqualsDirectSum) {
  std::mt19937_64 rng(4);
  const auto pts = ellipsoid_points(truth_a(), Vec3(0.1, 0, 0), 1537, rng);  // not a block multiple
  ScatterAccumulator acc(2.0);
  acc.add(pts);
  Eigen::Matrix<double, 10, 10> direct = Eigen::Matrix<double, 10, 10>::Zero();
  for (const Vec3& h : pts) {
    const Vec3 p = h / 2.0;
    Eigen::Matrix<double, 10, 1> d;
    d << p.x() * p.x(), p.y() * p.y(), p.z() * p.z(), 2 * p.y() * p.z(), 2 * p.x() * p.z(),
        2 * p.x() * p.y(), 2 * p.x(), 2 * p.y(), 2 * p.z(), 1;
    direct += d * d.transpose();
  }
  EXPECT_EQ(acc.count(), 1537);
  EXPECT_TRUE(acc.scatter().isApprox(direct, 1e-12));
}

TEST(DirectFit, PaperFitInterpolatesNinePointsExactly) {
  std::mt19937_64 rng(5);
  const auto pts = ellipsoid_points(truth_a(), Vec3(0.01, 0.02, -0.03), 9, rng);
  auto f = paper_fit(pts);
  ASSERT_TRUE(f) << f.error().message;
  EXPECT_LT(f->algebraic_rms, 1e-10);  // 9 equations, 9 unknowns
  auto g = ellipsoid_from_quadric(f->quadric);
  ASSERT_TRUE(g) << g.error().message;
  EXPECT_TRUE(g->centre.isApprox(Vec3(0.01, 0.02, -0.03), 1e-6));
}

TEST(DirectFit, NonEllipsoidQuadricIsNamed) {
  QuadricCoefficients hyperboloid;  // x² + y² − z² − 1 = 0
  hyperboloid << 1, 1, -1, 0, 0, 0, 0, 0, 0, -1;
  auto g = ellipsoid_from_quadric(hyperboloid);
  ASSERT_FALSE(g);
  EXPECT_EQ(g.error().code, Errc::not_ellipsoid);
}
