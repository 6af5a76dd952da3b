// Step 5's search (calib/subset_search.hpp) against an exhaustive oracle of its own: every set
// of k, each deletion's sum of squares from a refit on the rest (not the hat-matrix formula the
// search uses), on designs where masking leads a greedy search astray.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <random>
#include <vector>

#include "calib/subset_search.hpp"
#include "sim/physics.hpp"

namespace {

constexpr int kParams = 9;  // an ellipsoid's: offset and a symmetric matrix
using Search = magrig::detail::SubsetSearch<1, kParams>;

// A linearised ellipsoid fit's Jacobian row for a field direction u: the offset's 3 and the
// symmetric matrix's 6 (quadratic in u). Directions within 60° of one axis, as a rig's limited
// attitudes give: the quadratic columns are nearly collinear, so poses at the rim have high
// leverage and a group of displaced ones there bends the fit towards them.
Eigen::MatrixXd cap_design(int n, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0, 1);
  Eigen::MatrixXd j(n, kParams);
  for (int i = 0; i < n;) {
    Eigen::Vector3d u = magrig::sim::draw_xyz([&] { return g(rng); });
    u.normalize();
    if (u.z() < std::cos(60 * M_PI / 180)) continue;
    j.row(i) << u.x(), u.y(), u.z(), u.x() * u.x(), u.y() * u.y(), u.z() * u.z(), 2 * u.x() * u.y(),
        2 * u.x() * u.z(), 2 * u.y() * u.z();
    ++i;
  }
  return j;
}

// The residual sum of squares of the least-squares fit of y on the rows not in `set`.
double rest_ss(const Eigen::MatrixXd& j, const Eigen::VectorXd& y, const std::vector<int>& set) {
  std::vector<bool> out(static_cast<size_t>(j.rows()), false);
  for (int i : set) out[static_cast<size_t>(i)] = true;
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(kParams, kParams);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(kParams);
  double yy = 0;
  for (long i = 0; i < j.rows(); ++i) {
    if (out[static_cast<size_t>(i)]) continue;
    a += j.row(i).transpose() * j.row(i);
    b += j.row(i).transpose() * y[i];
    yy += y[i] * y[i];
  }
  return yy - b.dot(a.ldlt().solve(b));
}

// The smallest sum of squares left by deleting any k rows, over all C(n, k) sets.
double exhaustive_best(const Eigen::MatrixXd& j, const Eigen::VectorXd& y, int k) {
  const int n = static_cast<int>(j.rows());
  std::vector<int> set(static_cast<size_t>(k));
  std::iota(set.begin(), set.end(), 0);
  double best = std::numeric_limits<double>::infinity();
  do best = std::min(best, rest_ss(j, y, set));
  while (magrig::detail::next_subset(set, n));
  return best;
}

}  // namespace

// 25 observations, five of them displaced by ±10 σ (alternately, as a magnet moved towards or
// away from the centre would): C(25, 5) = 53 130 sets, more than the search enumerates, so it
// searches k = 5 by forward selection, exchanges and concentration. It must reach the oracle's
// best set in at least 18 of 20 trials (58 of 60 measured); forward selection with exchanges
// alone, which is printed, reached it in 37 of 60.
TEST(SubsetSearch, ReachesTheExhaustiveBestWhereGreedySelectionIsMasked) {
  const int n = 25, k = 5;
  ASSERT_FALSE(Search::exhaustive(n, k));
  std::mt19937_64 rng(5);
  std::normal_distribution<double> g(0, 1);
  int reached = 0, greedy_reached = 0;
  const int trials = 20;
  for (int t = 0; t < trials; ++t) {
    const Eigen::MatrixXd j = cap_design(n, rng);
    Eigen::VectorXd y(n);
    for (auto& v : y) v = g(rng);
    // The displaced five at the rim, where leverage is highest: the hardest to tell apart.
    std::vector<int> order(static_cast<size_t>(n));
    std::iota(order.begin(), order.end(), 0);
    std::sort(order.begin(), order.end(), [&](int a, int b) { return j(a, 2) < j(b, 2); });
    for (int m = 0; m < k; ++m) y[order[static_cast<size_t>(m)]] += (m % 2 ? -10 : 10);
    const Eigen::MatrixXd h = j * (j.transpose() * j).ldlt().solve(j.transpose());
    const Eigen::VectorXd r = y - h * y;
    const double ss = r.squaredNorm();
    const double oracle = exhaustive_best(j, y, k);

    std::vector<std::vector<int>> forward;
    const auto sets = Search::best_deletions(j, h, r, n, k, &forward);
    ASSERT_EQ(sets[static_cast<size_t>(k)].size(), static_cast<size_t>(k));
    const double found = rest_ss(j, y, sets[static_cast<size_t>(k)]);
    // Never better than every set (the search returns a set of k, scored as the oracle scores).
    EXPECT_GE(found, oracle * (1 - 1e-9));
    // The search's own drop is the oracle's: ss − the rest's sum of squares.
    EXPECT_NEAR(Search::deletion_drop(h, r, sets[static_cast<size_t>(k)]), ss - found, 1e-6 * ss);
    reached += found <= oracle * (1 + 1e-9);

    const double forward_ss = rest_ss(j, y, forward[static_cast<size_t>(k)]);
    greedy_reached += forward_ss <= oracle * (1 + 1e-9);
    // The best drops the sum of squares at least as much as forward selection's set: the null
    // replicates, searched for the best, bound a test of either.
    EXPECT_LE(found, forward_ss * (1 + 1e-12));
  }
  std::printf("best set of %d among %d reached in %d of %d trials (forward with exchanges: %d)\n",
              k, n, reached, trials, greedy_reached);
  EXPECT_GE(reached, trials - 2);
}

// The search is one function of the residuals: the same residuals, the same sets (the starts
// are a fixed sequence), as the Monte Carlo test needs of the data and its replicates.
TEST(SubsetSearch, IsRepeatable) {
  std::mt19937_64 rng(9);
  std::normal_distribution<double> g(0, 1);
  const int n = 30;
  const Eigen::MatrixXd j = cap_design(n, rng);
  const Eigen::MatrixXd h = j * (j.transpose() * j).ldlt().solve(j.transpose());
  Eigen::VectorXd e(n);
  for (auto& v : e) v = g(rng);
  const Eigen::VectorXd r = e - h * e;
  EXPECT_EQ(Search::best_deletions(j, h, r, n, 6), Search::best_deletions(j, h, r, n, 6));
}
