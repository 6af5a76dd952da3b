// The closed-form Jacobians of the residual models (calib/models.hpp) against Ceres' automatic
// differentiation of the same residuals, at random points: sensors far from ideal, poses all
// over the sphere, and through the Cauchy loss as the robust pass applies it per observation.
#include <gtest/gtest.h>

#include <array>
#include <random>
#include <utility>
#include <vector>

#include "calib/attitude.hpp"
#include "calib/models.hpp"
#include "sim/physics.hpp"

using namespace magrig;
using namespace magrig::model;

namespace {

// The functor with only its templated operator(): what automatic differentiation sees.
template <typename F>
struct JetsOnly {
  F f;
  template <typename T>
  bool operator()(const T* p, T* r) const {
    return f(p, r);
  }
};
static_assert(ClosedForm<EllipsoidResidual> && ClosedForm<VectorResidual> &&
              ClosedForm<ShapedEllipsoidResidual<4>> && !ClosedForm<JetsOnly<EllipsoidResidual>>);

// Residuals and Jacobians of both through ChunkCost (so the loss is applied as in a fit).
template <typename F, int kResiduals, int kParams>
void expect_same(const F& f, const std::vector<double>& theta, double cauchy) {
  std::vector<F> closed{f};
  std::vector<JetsOnly<F>> jets{{f}};
  ChunkCost<F, kResiduals, kParams> a(closed.data(), {0}, cauchy);
  ChunkCost<JetsOnly<F>, kResiduals, kParams> b(jets.data(), {0}, cauchy);
  double ra[kResiduals], rb[kResiduals], ja[kResiduals * kParams], jb[kResiduals * kParams];
  double* pa[] = {ja};
  double* pb[] = {jb};
  const double* p[] = {theta.data()};
  ASSERT_TRUE(a.Evaluate(p, ra, pa));
  ASSERT_TRUE(b.Evaluate(p, rb, pb));
  double scale = 0;
  for (double v : jb) scale = std::max(scale, std::abs(v));
  for (int i = 0; i < kResiduals; ++i) EXPECT_NEAR(ra[i], rb[i], 1e-12 * (1 + std::abs(rb[i])));
  for (int k = 0; k < kResiduals * kParams; ++k)
    EXPECT_NEAR(ja[k], jb[k], 1e-10 * (1 + scale)) << "entry " << k;
}

}  // namespace

TEST(ModelJacobians, ClosedFormEqualsAutomaticDifferentiation) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1, 1), yaw(0, 360), tilt(-90, 90);
  for (int trial = 0; trial < 200; ++trial) {
    // A normalised reading near the unit sphere, an offset, a strongly non-ideal W.
    const Vec3 h = sim::draw_xyz([&] { return 1.2 * u(rng); });
    std::vector<double> e = {0.3 * u(rng),     0.3 * u(rng),     0.3 * u(rng),
                             1 + 0.4 * u(rng), 1 + 0.4 * u(rng), 1 + 0.4 * u(rng),
                             0.2 * u(rng),     0.2 * u(rng),     0.2 * u(rng)};
    const double weight = 1 + 3 * std::abs(u(rng));
    const double cauchy = trial % 3 == 0 ? 0.0 : trial % 3 == 1 ? 0.05 : 3.0;
    const EllipsoidResidual er{h, weight};
    expect_same<EllipsoidResidual, 1, 9>(er, e, cauchy);
    expect_same<ShapedEllipsoidResidual<9>, 1, 9>({er}, e, cauchy);
    expect_same<ShapedEllipsoidResidual<6>, 1, 6>({er}, {e[0], e[1], e[2], e[3], e[4], e[5]},
                                                  cauchy);
    expect_same<ShapedEllipsoidResidual<4>, 1, 4>({er}, {e[0], e[1], e[2], e[3]}, cauchy);
    std::vector<double> v(14);
    for (int k = 0; k < 9; ++k) v[static_cast<size_t>(k)] = (k % 4 == 0 ? 1 : 0) + 0.3 * u(rng);
    for (int k = 9; k < 12; ++k) v[static_cast<size_t>(k)] = 0.3 * u(rng);
    v[12] = 1.4 * u(rng);
    v[13] = 3 * u(rng);
    const VectorResidual vr{h, sensor_from_lab({yaw(rng), tilt(rng), tilt(rng)}), weight};
    expect_same<VectorResidual, 3, 14>(vr, v, cauchy);
  }
}

// A chunk of 256 observations handed to Ceres compressed (p + 1 residuals): the same cost, the
// same gradient Jᵀr and the same Gauss–Newton matrix JᵀJ as its 256 (or 768) rows.
template <typename F, int kResiduals, int kParams>
void expect_compression_exact(const std::vector<F>& functors, const std::vector<double>& theta,
                              double cauchy) {
  std::vector<int> index(functors.size());
  for (size_t i = 0; i < index.size(); ++i) index[i] = static_cast<int>(i);
  ChunkCost<F, kResiduals, kParams> chunk(functors.data(), index, cauchy);
  ASSERT_EQ(chunk.num_residuals(), kParams + 1);
  const int m = static_cast<int>(functors.size()) * kResiduals;
  std::vector<double> r(static_cast<size_t>(m)), j(static_cast<size_t>(m) * kParams);
  ASSERT_TRUE(chunk.evaluate_rows(theta.data(), r.data(), j.data()));
  using Rows = Eigen::Matrix<double, Eigen::Dynamic, kParams, Eigen::RowMajor>;
  const Eigen::Map<const Rows> jm(j.data(), m, kParams);
  const Eigen::Map<const Eigen::VectorXd> rm(r.data(), m);
  double rc[kParams + 1], jc[(kParams + 1) * kParams], only[kParams + 1];
  double* jp[] = {jc};
  const double* p[] = {theta.data()};
  ASSERT_TRUE(chunk.Evaluate(p, rc, jp));
  ASSERT_TRUE(chunk.Evaluate(p, only, nullptr));
  const Eigen::Map<const Eigen::Matrix<double, kParams + 1, 1>> rcv(rc), onlyv(only);
  const Eigen::Map<const Eigen::Matrix<double, kParams + 1, kParams, Eigen::RowMajor>> jcm(jc);
  EXPECT_NEAR(rcv.squaredNorm(), rm.squaredNorm(), 1e-10 * rm.squaredNorm());
  EXPECT_NEAR(onlyv.squaredNorm(), rm.squaredNorm(), 1e-10 * rm.squaredNorm());
  const Eigen::MatrixXd gram = jm.transpose() * jm, gram_c = jcm.transpose() * jcm;
  EXPECT_LE((gram - gram_c).norm(), 1e-10 * gram.norm());
  const Eigen::VectorXd g = jm.transpose() * rm, g_c = jcm.transpose() * rcv;
  EXPECT_LE((g - g_c).norm(), 1e-10 * (1 + g.norm()));
}

TEST(ModelJacobians, CompressedChunksGiveCeresTheSameCostGradientAndGaussNewtonMatrix) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1, 1), yaw(0, 360), tilt(-60, 60);
  std::vector<ShapedEllipsoidResidual<9>> ellipsoid;
  std::vector<VectorResidual> vector;
  for (int i = 0; i < 256; ++i) {
    const Vec3 h = sim::draw_xyz([&] { return 1.1 * u(rng); });
    ellipsoid.push_back({{h, 1.0}});
    vector.push_back({h, sensor_from_lab({yaw(rng), tilt(rng), tilt(rng)}), 2.0});
  }
  const std::vector<double> e = {0.1, -0.2, 0.05, 1.1, 0.9, 1.05, 0.05, -0.03, 0.02};
  std::vector<double> v = {1.02,  0.01, -0.02, 0.0,  0.97, 0.03, 0.01,
                           -0.01, 1.01, 0.1,   -0.1, 0.05, 0.9,  0.2};
  for (double cauchy : {0.0, 0.1}) {
    expect_compression_exact<ShapedEllipsoidResidual<9>, 1, 9>(ellipsoid, e, cauchy);
    expect_compression_exact<VectorResidual, 3, 14>(vector, v, cauchy);
  }
}

// A chunk keeps its last evaluation (Ceres asks for a candidate's cost, then for the Jacobian at
// the same θ): whatever it was asked before, every answer equals a fresh chunk's at that θ.
TEST(ModelJacobians, ChunkKeepsItsLastEvaluationOnlyForTheSameTheta) {
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> u(-1, 1), yaw(0, 360), tilt(-60, 60);
  std::vector<VectorResidual> vector;
  for (int i = 0; i < 64; ++i)
    vector.push_back(
        {sim::draw_xyz([&] { return u(rng); }), sensor_from_lab({yaw(rng), tilt(rng), 0}), 1.0});
  std::vector<int> index(vector.size());
  for (size_t i = 0; i < index.size(); ++i) index[i] = static_cast<int>(i);
  std::vector<double> a = {1, 0, 0, 0, 1, 0, 0, 0, 1, 0.1, 0, 0, 0.9, 0.2};
  std::vector<double> b = a;
  b[13] += 1e-9;  // one parameter's last digits: still another θ
  constexpr int kOut = 15;
  using Out = std::array<double, kOut * 15>;
  const auto fresh = [&](const std::vector<double>& theta, bool jacobian) {
    ChunkCost<VectorResidual, 3, 14> chunk(vector.data(), index, 0.3);
    Out out{};
    double* jp[] = {out.data() + kOut};
    const double* p[] = {theta.data()};
    EXPECT_TRUE(chunk.Evaluate(p, out.data(), jacobian ? jp : nullptr));
    return out;
  };
  ChunkCost<VectorResidual, 3, 14> chunk(vector.data(), index, 0.3);
  for (const auto& [theta, jacobian] : std::vector<std::pair<std::vector<double>*, bool>>{
           {&a, true}, {&b, false}, {&b, true}, {&a, false}, {&b, true}, {&a, true}}) {
    Out out{};
    double* jp[] = {out.data() + kOut};
    const double* p[] = {theta->data()};
    ASSERT_TRUE(chunk.Evaluate(p, out.data(), jacobian ? jp : nullptr));
    const Out expected = fresh(*theta, jacobian);
    for (int k = 0; k < kOut; ++k) EXPECT_EQ(out[k], expected[k]) << "residual " << k;
    if (jacobian) {
      for (int k = kOut; k < kOut * 15; ++k) EXPECT_EQ(out[k], expected[k]) << "jacobian " << k;
    }
  }
}
