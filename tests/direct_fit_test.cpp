#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cstdio>
#include <random>

#include "calib/direct_fit.hpp"
#include "sim/physics.hpp"

using namespace magrig;

namespace {
// Points on a known ellipsoid x = c + A·u, |u| = 1.
std::vector<Vec3> ellipsoid_points(const Mat3& a, const Vec3& c, int n, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0, 1);
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i)
    pts.push_back(c + a * sim::draw_xyz([&] { return g(rng); }).normalized());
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

// The fast path solves the symmetric form of M v = λ C v; the textbook solves the eigenproblem of
// C⁻¹M directly (Li & Griffiths' own formulation), written out here as the oracle. They must give
// the same ellipsoid from the least-median start's 12-pose subsets to large sets, and at every
// noise level from quiet fluxgates (10⁻⁷ of the field) to a poor sensor (10⁻²).
TEST(DirectFit, TheSymmetricSolutionIsTheTextbookGeneralEigenvector) {
  Eigen::Matrix<double, 6, 6> c = Eigen::Matrix<double, 6, 6>::Zero();
  c.topLeftCorner<3, 3>().setConstant(1);
  c.topLeftCorner<3, 3>().diagonal().setConstant(-1);
  c.bottomRightCorner<3, 3>().diagonal().setConstant(-4);
  std::mt19937_64 rng(8);
  std::normal_distribution<double> g(0, 1);
  double worst_centre = 0, worst_shape = 0;
  int cases = 0;
  for (double noise : {1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7})
    for (int n : {12, 18, 60})
      for (int rep = 0; rep < 20; ++rep) {
        const Vec3 centre = sim::draw_xyz([&] { return 0.02 * g(rng); });
        ScatterAccumulator acc(1.0);
        for (Vec3 p : ellipsoid_points(truth_a(), centre, n, rng))
          acc.add(Vec3(p + noise * sim::draw_xyz([&] { return g(rng); })));
        const Eigen::Matrix<double, 10, 10> s = acc.scatter();
        auto q = li_griffiths_fit(s);
        ASSERT_TRUE(q) << q.error().message;
        auto fast = ellipsoid_from_quadric(*q);
        ASSERT_TRUE(fast) << fast.error().message;

        const Eigen::Matrix4d s22 = s.bottomRightCorner<4, 4>();
        const Eigen::Matrix<double, 6, 4> s12 = s.topRightCorner<6, 4>();
        const Eigen::Matrix<double, 4, 6> t = s22.inverse() * s12.transpose();
        const Eigen::Matrix<double, 6, 6> m = s.topLeftCorner<6, 6>() - s12 * t;
        Eigen::EigenSolver<Eigen::Matrix<double, 6, 6>> eig(c.inverse() * m);
        int best = -1;
        for (int i = 0; i < 6; ++i) {
          const Eigen::Matrix<double, 6, 1> v = eig.eigenvectors().col(i).real();
          if (std::abs(eig.eigenvalues()[i].imag()) > 1e-12 || !(v.dot(c * v) > 0)) continue;
          if (best < 0 || eig.eigenvalues()[i].real() < eig.eigenvalues()[best].real()) best = i;
        }
        ASSERT_GE(best, 0);
        QuadricCoefficients textbook;
        textbook.head<6>() = eig.eigenvectors().col(best).real();
        textbook.tail<4>() = -t * textbook.head<6>();
        auto oracle = ellipsoid_from_quadric(textbook);
        ASSERT_TRUE(oracle) << oracle.error().message;
        worst_centre = std::max(worst_centre, (fast->centre - oracle->centre).norm());
        worst_shape = std::max(worst_shape, (fast->w_unit - oracle->w_unit).norm());
        ++cases;
      }
  // 10⁻¹⁰ of the field is 5 pT on the Earth's field, far below any instrument's resolution.
  EXPECT_LT(worst_centre, 1e-10) << cases << " cases";
  EXPECT_LT(worst_shape, 1e-10) << cases << " cases";
  std::printf("symmetric against general eigenvector over %d cases: centre %.2g, shape %.2g\n",
              cases, worst_centre, worst_shape);
}
