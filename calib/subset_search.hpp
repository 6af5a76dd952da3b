#pragma once
// Step 5's search (docs/method.md): for each k, the set of k observations whose joint deletion
// drops a linear model's sum of squares most, and the null replicates of that search that
// calibrate its Monte Carlo test. Pure linear algebra on the Jacobian J, the hat matrix H and
// the residuals r of the fit on all observations; the robust solver decides with it.
// Internal to calib/.
#include <Eigen/Dense>
#include <algorithm>
#include <boost/math/distributions/fisher_f.hpp>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <vector>

namespace magrig::detail {

// The next set of set.size() among 0..n−1 in lexicographic order; false after the last.
inline bool next_subset(std::vector<int>& set, int n) {
  const int k = static_cast<int>(set.size());
  int at = k - 1;
  while (at >= 0 && set[static_cast<size_t>(at)] == n - k + at) --at;
  if (at < 0) return false;
  ++set[static_cast<size_t>(at)];
  for (int b = at + 1; b < k; ++b)
    set[static_cast<size_t>(b)] = set[static_cast<size_t>(b - 1)] + 1;
  return true;
}

template <int kResiduals, int kParams>
struct SubsetSearch {
  // Sets of k observations searched exhaustively while C(n, k) is at most this (18 poses: k ≤ 4;
  // 30: k ≤ 3; beyond, forward selection with exchanges and concentration from random starts),
  // and only for at most this many observations.
  static constexpr double kSubsetBudget = 20000;
  static constexpr size_t kMaxSubsetObservations = 100;

  // The drop in the plain fit's sum of squares when the set S is deleted, by the exact formula
  // of a linear model at the fit on all (residuals r, hat matrix h): r_Sᵀ(I − H_SS)⁻¹r_S.
  // Fixed sizes up to 9 rows (three observations of the vector's three residuals: the sizes
  // searched exhaustively, thousands of sets a search and a null replicate each), beyond them
  // storage of the largest size searched (⌊100/5⌋ observations of 3 residuals): never an
  // allocation per set.
  static constexpr int kMaxSetRows = int(kMaxSubsetObservations / 5) * kResiduals;
  template <int kRows, int kMaxRows = kRows>
  static double drop_of(const Eigen::MatrixXd& h, const Eigen::VectorXd& r,
                        const std::vector<int>& set) {
    const long rows = long(set.size()) * kResiduals;
    long at[kMaxRows];
    for (long a = 0; a < rows; ++a)
      at[a] = long(set[static_cast<size_t>(a / kResiduals)]) * kResiduals + a % kResiduals;
    Eigen::Matrix<double, kRows, kRows, 0, kMaxRows, kMaxRows> block(rows, rows);
    Eigen::Matrix<double, kRows, 1, 0, kMaxRows, 1> rs(rows);
    for (long a = 0; a < rows; ++a) {
      rs[a] = r[at[a]];
      for (long b = 0; b < rows; ++b) block(a, b) = (a == b) - h(at[a], at[b]);
    }
    // Cholesky, not pivoting LDLT (two thirds of a replicate's time at 9 rows): I − H_SS is
    // positive definite unless deleting S leaves the fit undetermined, and then LDLT decides.
    const Eigen::LLT<decltype(block)> llt(block);
    if (llt.info() == Eigen::Success) return rs.dot(llt.solve(rs));
    return rs.dot(block.ldlt().solve(rs));
  }
  static double deletion_drop(const Eigen::MatrixXd& h, const Eigen::VectorXd& r,
                              const std::vector<int>& set) {
    switch (set.size() * kResiduals) {
      case 1: {
        const long i = set[0];
        return r[i] * r[i] / (1 - h(i, i));
      }
      case 2:
        return drop_of<2>(h, r, set);
      case 3:
        return drop_of<3>(h, r, set);
      case 4:
        return drop_of<4>(h, r, set);
      case 6:
        return drop_of<6>(h, r, set);
      case 9:
        return drop_of<9>(h, r, set);
      default:
        return drop_of<Eigen::Dynamic, kMaxSetRows>(h, r, set);
    }
  }

  // log C(n, k): how many sets of k there are to choose among n, for the Bonferroni counts.
  static double log_choose(int n, int k) {
    return std::lgamma(n + 1.0) - std::lgamma(k + 1.0) - std::lgamma(n - k + 1.0);
  }
  static bool exhaustive(int n, int k) { return log_choose(n, k) <= std::log(kSubsetBudget); }

  // The linearised F of deleting `set` jointly: its drop per residual over the rest's residual
  // variance (ss the sum of squares of all n). The statistic of the data and of the null
  // replicates alike.
  static double deletion_f(const Eigen::MatrixXd& h, const Eigen::VectorXd& r, double ss, int n,
                           const std::vector<int>& set) {
    const int k = static_cast<int>(set.size());
    const double dof = double((n - k) * kResiduals - kParams);
    const double drop = deletion_drop(h, r, set);
    return (drop / (k * kResiduals)) / (std::max(ss - drop, 1e-300) / dof);
  }

  // Observations in an elemental start: enough residuals to determine the fit, and three more
  // (an exactly determined start extrapolates its noise onto the poses it predicts: in
  // SubsetSearch.ReachesTheExhaustiveBest… kParams + 1 reached the best set in 51 of 60
  // trials at 41 starts, kParams + 3 in 57).
  static constexpr int kElemental = (kParams + 3 + kResiduals - 1) / kResiduals;
  // Starts enough that, with a fifth of the observations outlying (the most step 5 deletes),
  // at least one start holds none of them in 99 % of searches: 65 for the ellipsoid's 12
  // observations, 16 for the vector's 6.
  static int concentration_starts() {
    static const int starts = static_cast<int>(
        std::ceil(std::log(0.01) / std::log(1 - std::pow(0.8, double(kElemental)))));
    return starts;
  }
  // Each observation's squared residual norm (rows kResiduals at a time).
  static Eigen::VectorXd per_observation(const Eigen::VectorXd& e, int n) {
    Eigen::VectorXd out(n);
    for (int i = 0; i < n; ++i) out[i] = e.segment(i * kResiduals, kResiduals).squaredNorm();
    return out;
  }
  // The k observations of largest squared residual, ascending.
  static std::vector<int> largest(const Eigen::VectorXd& norms, int k) {
    std::vector<int> order(static_cast<size_t>(norms.size()));
    std::iota(order.begin(), order.end(), 0);
    std::nth_element(order.begin(), order.begin() + (k - 1), order.end(), [&](int a, int b) {
      return norms[a] > norms[b] || (norms[a] == norms[b] && a < b);
    });
    order.resize(static_cast<size_t>(k));
    std::sort(order.begin(), order.end());
    return order;
  }
  // Concentration (the C-steps of FAST-LTS): delete the k observations the fit on the rest
  // predicts worst, refit, until the set stands. Each step cannot lower the drop (the rest's
  // sum of squares falls twice: at the same fit by the choice, then by the refit). The fit
  // without S, as residuals of all: r + H_·S (I − H_SS)⁻¹ r_S. Empty when deleting a set
  // leaves the fit undetermined.
  static std::vector<int> concentrate(const Eigen::MatrixXd& h, const Eigen::VectorXd& r, int n,
                                      std::vector<int> set) {
    const long rows = long(set.size()) * kResiduals;
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxSetRows, kMaxSetRows> block(rows,
                                                                                             rows);
    Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxSetRows, 1> rs(rows);
    long at[kMaxSetRows];
    Eigen::VectorXd without(r.size());
    for (int step = 0; step < 20; ++step) {
      for (long a = 0; a < rows; ++a)
        at[a] = long(set[static_cast<size_t>(a / kResiduals)]) * kResiduals + a % kResiduals;
      for (long a = 0; a < rows; ++a) {
        rs[a] = r[at[a]];
        for (long b = 0; b < rows; ++b) block(a, b) = (a == b) - h(at[a], at[b]);
      }
      const Eigen::LLT<decltype(block)> llt(block);
      if (llt.info() != Eigen::Success) return {};
      const auto z = llt.solve(rs).eval();
      without = r;
      for (long a = 0; a < rows; ++a) without += z[a] * h.col(at[a]);
      std::vector<int> next = largest(per_observation(without, n), static_cast<int>(set.size()));
      if (next == set) break;
      set = std::move(next);
    }
    return set;
  }
  // For each k searched by neither exhaustion (index k; empty where it is), the best set that
  // concentration reaches from elemental starts: random sets of kElemental observations, the
  // fit on them, its k worst-predicted observations. The starts are a fixed seeded sequence,
  // the same for the data and every null replicate, so that the search is one function of the
  // residuals. Forward selection alone can be led astray by masking: at 30 poses, six at 10 σ
  // radially, it found a set of score −0.6 where the six scored 6.2.
  static std::vector<std::vector<int>> concentrated(const Eigen::MatrixXd& j,
                                                    const Eigen::MatrixXd& h,
                                                    const Eigen::VectorXd& r, int n, int k_max) {
    std::vector<std::vector<int>> best(static_cast<size_t>(k_max) + 1);
    std::vector<double> best_drop(static_cast<size_t>(k_max) + 1, -1);
    bool any = false;  // a size not searched exhaustively (none at 18 poses)
    for (int k = 1; k <= k_max; ++k) any = any || !exhaustive(n, k);
    if (!any || n <= kElemental) return best;
    std::mt19937_64 rng(20261217);
    std::vector<int> order(static_cast<size_t>(n));
    std::iota(order.begin(), order.end(), 0);
    Eigen::MatrixXd jk(kElemental * kResiduals, kParams);
    Eigen::VectorXd rk(kElemental * kResiduals);
    for (int start = 0; start < concentration_starts(); ++start) {
      for (int a = 0; a < kElemental; ++a) {  // a partial Fisher–Yates shuffle
        std::uniform_int_distribution<int> pick(a, n - 1);
        std::swap(order[static_cast<size_t>(a)], order[static_cast<size_t>(pick(rng))]);
        const int i = order[static_cast<size_t>(a)];
        jk.middleRows(a * kResiduals, kResiduals) = j.middleRows(i * kResiduals, kResiduals);
        rk.segment(a * kResiduals, kResiduals) = r.segment(i * kResiduals, kResiduals);
      }
      const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(jk);
      if (qr.rank() < kParams) continue;
      const Eigen::VectorXd norms = per_observation(r - j * qr.solve(rk), n);
      for (int k = 1; k <= k_max; ++k) {
        if (exhaustive(n, k)) continue;
        const std::vector<int> set = concentrate(h, r, n, largest(norms, k));
        if (set.empty()) continue;
        const double drop = deletion_drop(h, r, set);
        if (drop > best_drop[static_cast<size_t>(k)])
          best_drop[static_cast<size_t>(k)] = drop, best[static_cast<size_t>(k)] = set;
      }
    }
    return best;
  }

  static bool outside(const std::vector<int>& set, int i) {
    return std::find(set.begin(), set.end(), i) == set.end();
  }
  // Exchanges, one member for one non-member, while the drop grows (a member chosen early may
  // not belong to the best set of k).
  static std::vector<int> exchanged(const Eigen::MatrixXd& h, const Eigen::VectorXd& r, int n,
                                    std::vector<int> best) {
    double best_drop = deletion_drop(h, r, best);
    for (bool improved = true; improved;) {
      improved = false;
      for (size_t m = 0; m < best.size(); ++m)
        for (int i = 0; i < n; ++i) {
          if (!outside(best, i)) continue;
          std::vector<int> set = best;
          set[m] = i;
          const double drop = deletion_drop(h, r, set);
          if (drop > best_drop * (1 + 1e-12))
            best_drop = drop, best = std::move(set), improved = true;
        }
    }
    return best;
  }
  // Forward selection: `previous` grown by the one observation that adds most, then exchanges.
  static std::vector<int> grown(const Eigen::MatrixXd& h, const Eigen::VectorXd& r, int n,
                                const std::vector<int>& previous) {
    std::vector<int> best;
    double best_drop = -1;
    for (int i = 0; i < n; ++i) {
      if (!outside(previous, i)) continue;
      std::vector<int> set = previous;
      set.push_back(i);
      const double drop = deletion_drop(h, r, set);
      if (drop > best_drop) best_drop = drop, best = std::move(set);
    }
    return exchanged(h, r, n, std::move(best));
  }
  // The set of k whose deletion drops the sum of squares most, over every set of k.
  static std::vector<int> exhaustive_best(const Eigen::MatrixXd& h, const Eigen::VectorXd& r, int n,
                                          int k) {
    std::vector<int> best;
    double best_drop = -1;
    std::vector<int> set(static_cast<size_t>(k));
    std::iota(set.begin(), set.end(), 0);
    do {
      const double drop = deletion_drop(h, r, set);
      if (drop > best_drop) best_drop = drop, best = set;
    } while (next_subset(set, n));
    return best;
  }
  // The search for every k = 1..k_max (index k; 0 the empty set): over every set of k while
  // there are at most kSubsetBudget of them; beyond, the better of forward selection's set
  // (grown from its own last size) and concentration's after exchanges. With `forward`, also
  // forward selection's sets alone (the exhaustive sizes shared), never of a larger drop.
  static std::vector<std::vector<int>> best_deletions(
      const Eigen::MatrixXd& j, const Eigen::MatrixXd& h, const Eigen::VectorXd& r, int n,
      int k_max, std::vector<std::vector<int>>* forward = nullptr) {
    const auto starts = concentrated(j, h, r, n, k_max);
    std::vector<std::vector<int>> sets(1), grown_sets(1);
    for (int k = 1; k <= k_max; ++k) {
      if (exhaustive(n, k)) {
        sets.push_back(exhaustive_best(h, r, n, k));
        grown_sets.push_back(sets.back());
        continue;
      }
      grown_sets.push_back(grown(h, r, n, grown_sets.back()));
      sets.push_back(grown_sets.back());
      const auto& start = starts[static_cast<size_t>(k)];
      if (start.empty()) continue;
      std::vector<int> c = exchanged(h, r, n, start);
      if (deletion_drop(h, r, c) > deletion_drop(h, r, sets.back())) sets.back() = std::move(c);
    }
    if (forward) *forward = std::move(grown_sets);
    return sets;
  }

  // The joint test's statistic for the best set of k: the log of one over its Bonferroni
  // p-value, C(n, k)·P(F(k·m, d) > F) — larger the more the set stands out, on one scale for
  // every k (the Monte Carlo test takes the largest over the sizes tested).
  static double joint_score(double f, int n, int k) {
    const double log_choices = log_choose(n, k);
    const boost::math::fisher_f dist(k * kResiduals, (n - k) * kResiduals - kParams);
    if (!(f > 0)) return -log_choices;
    return -log_choices - std::log(boost::math::cdf(boost::math::complement(dist, f)));
  }

  // Null replicates of the search for the Monte Carlo joint test: for e of independent unit
  // normals, the residuals (I − H)e a clean set of this design would leave (the F ratio does
  // not depend on σ), searched exactly as the data are; each replicate's largest joint_score
  // over the sizes k tested. Seeded, so that a fit is repeatable.
  struct NullReplicates {
    NullReplicates(const Eigen::MatrixXd& j_in, const Eigen::MatrixXd& h_in, int n_in,
                   std::vector<int> sizes_in)
        : j(j_in), h(h_in), n(n_in), sizes(std::move(sizes_in)) {}
    const Eigen::MatrixXd& j;
    const Eigen::MatrixXd& h;
    int n;
    std::vector<int> sizes;  // the k tested, ascending
    std::mt19937_64 rng{20261217};
    std::normal_distribution<double> normal;
    std::vector<double> largest;
    double at(size_t b) {
      while (largest.size() <= b) {
        Eigen::VectorXd e(h.rows());
        for (auto& x : e) x = normal(rng);
        const Eigen::VectorXd r = e - h * e;
        const double ss = r.squaredNorm();
        double most = -std::numeric_limits<double>::infinity();
        const auto sets = best_deletions(j, h, r, n, sizes.back());
        for (int k : sizes)
          most = std::max(most,
                          joint_score(deletion_f(h, r, ss, n, sets[static_cast<size_t>(k)]), n, k));
        largest.push_back(most);
      }
      return largest[b];
    }
  };
};

}  // namespace magrig::detail
