#include "calib/pose_order.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>

namespace magrig {

double axis_move_s(double distance_deg, const AxisMotion& axis) {
  const double d = std::abs(distance_deg);
  if (d == 0) return 0;
  const double v = axis.rate_deg_per_s, a = axis.acceleration_deg_per_s2;
  // Accelerating to v takes v/a and covers v²/(2a); twice that is the shortest full trapezoid.
  if (d >= v * v / a) return d / v + v / a;
  return 2 * std::sqrt(d / a);
}

namespace {

double axis_distance(double from, double to, const AxisMotion& axis) {
  double d = std::abs(to - from);
  if (axis.continuous) {
    d = std::fmod(d, 360.0);
    d = std::min(d, 360.0 - d);
  }
  return d;
}

}  // namespace

double move_s(const Attitude& from, const Attitude& to, const RigMotion& motion) {
  return std::max({axis_move_s(axis_distance(from.yaw_deg, to.yaw_deg, motion[0]), motion[0]),
                   axis_move_s(axis_distance(from.pitch_deg, to.pitch_deg, motion[1]), motion[1]),
                   axis_move_s(axis_distance(from.roll_deg, to.roll_deg, motion[2]), motion[2])});
}

double travel_s(const std::vector<Attitude>& attitudes, const std::vector<int>& order,
                const RigMotion& motion, const Attitude& start) {
  double t = 0;
  Attitude at = start;
  for (int i : order) {
    t += move_s(at, attitudes[static_cast<size_t>(i)], motion);
    at = attitudes[static_cast<size_t>(i)];
  }
  return t;
}

namespace {

// Node 0 is the start, 1..n the attitudes.
std::vector<double> time_matrix(const std::vector<Attitude>& att, const RigMotion& motion,
                                const Attitude& start) {
  const size_t n = att.size() + 1;
  std::vector<double> t(n * n, 0);
  for (size_t i = 0; i < n; ++i)
    for (size_t j = 0; j < n; ++j)
      t[i * n + j] = move_s(i == 0 ? start : att[i - 1], j == 0 ? start : att[j - 1], motion);
  return t;
}

// Prim's minimum spanning tree over all nodes: every path through them all is a spanning tree.
double spanning_tree_s(const std::vector<double>& t, size_t n) {
  std::vector<double> best(n, std::numeric_limits<double>::infinity());
  std::vector<bool> in(n, false);
  best[0] = 0;
  double total = 0;
  for (size_t k = 0; k < n; ++k) {
    size_t u = n;
    for (size_t i = 0; i < n; ++i)
      if (!in[i] && (u == n || best[i] < best[u])) u = i;
    in[u] = true;
    total += best[u];
    for (size_t i = 0; i < n; ++i)
      if (!in[i]) best[i] = std::min(best[i], std::min(t[u * n + i], t[i * n + u]));
  }
  return total;
}

std::vector<int> held_karp(const std::vector<double>& t, int n) {
  // dp[mask·n + j]: least time from the start through the attitudes in mask, ending at j.
  const size_t states = size_t(1) << n;
  const size_t stride = static_cast<size_t>(n) + 1;
  std::vector<float> dp(states * static_cast<size_t>(n), std::numeric_limits<float>::infinity());
  std::vector<std::uint8_t> parent(states * static_cast<size_t>(n), 0xff);
  for (int j = 0; j < n; ++j)
    dp[(size_t(1) << j) * n + j] = static_cast<float>(t[0 * stride + j + 1]);
  for (size_t mask = 1; mask < states; ++mask)
    for (int j = 0; j < n; ++j) {
      if (!(mask >> j & 1)) continue;
      const float here = dp[mask * n + j];
      if (!std::isfinite(here)) continue;
      for (int k = 0; k < n; ++k) {
        if (mask >> k & 1) continue;
        const size_t next = mask | (size_t(1) << k);
        const float v = here + static_cast<float>(t[(j + 1) * stride + k + 1]);
        if (v < dp[next * n + k]) {
          dp[next * n + k] = v;
          parent[next * n + k] = static_cast<std::uint8_t>(j);
        }
      }
    }
  const size_t full = states - 1;
  int last = 0;
  for (int j = 1; j < n; ++j)
    if (dp[full * n + j] < dp[full * n + last]) last = j;
  std::vector<int> order;
  size_t mask = full;
  for (int j = last; j != 0xff;) {
    order.push_back(j);
    const int p = parent[mask * n + j];
    mask &= ~(size_t(1) << j);
    j = mask ? p : 0xff;
  }
  std::reverse(order.begin(), order.end());
  return order;
}

std::vector<int> heuristic(const std::vector<double>& t, int n) {
  const size_t stride = static_cast<size_t>(n) + 1;
  // Nodes: 0 the start, pose p is p + 1; kEnd: past the last pose (no move).
  constexpr size_t kEnd = static_cast<size_t>(-1);
  const auto T = [&](size_t a, size_t b) { return b == kEnd ? 0.0 : t[a * stride + b]; };
  // Nearest neighbour from the start.
  std::vector<int> order;
  std::vector<bool> seen(static_cast<size_t>(n), false);
  size_t at = 0;
  for (int k = 0; k < n; ++k) {
    int best = -1;
    for (int j = 0; j < n; ++j)
      if (!seen[static_cast<size_t>(j)] &&
          (best < 0 || t[at * stride + j + 1] < t[at * stride + best + 1]))
        best = j;
    seen[static_cast<size_t>(best)] = true;
    order.push_back(best);
    at = static_cast<size_t>(best) + 1;
  }
  // 2-opt (reversing a stretch; moves are symmetric in time, so only its two ends change) and
  // Or-opt (moving a run of one to three poses elsewhere) while either shortens the path; each
  // trial costed by the moves it changes, so that a thousand poses order in a fraction of a
  // second.
  const auto node = [&](int k) { return static_cast<size_t>(order[static_cast<size_t>(k)]) + 1; };
  for (bool improved = true; improved;) {
    improved = false;
    for (int i = 0; i < n - 1; ++i)
      for (int j = i + 1; j < n; ++j) {
        const size_t prev = i == 0 ? 0 : node(i - 1), next = j == n - 1 ? kEnd : node(j + 1);
        const double delta =
            T(prev, node(j)) + T(node(i), next) - T(prev, node(i)) - T(node(j), next);
        if (delta < -1e-9) {
          std::reverse(order.begin() + i, order.begin() + j + 1);
          improved = true;
        }
      }
    for (int len = 1; len <= 3; ++len)
      for (int i = 0; i + len <= n; ++i)
        for (int to = 0; to + len <= n; ++to) {
          if (to == i) continue;
          const size_t first = node(i), last = node(i + len - 1);
          const size_t prev = i == 0 ? 0 : node(i - 1), next = i + len < n ? node(i + len) : kEnd;
          // The rest without the run: rest[k] is order[k] before the run, order[k + len] after.
          const auto rest = [&](int k) { return k < i ? node(k) : node(k + len); };
          const int rest_size = n - len;
          const size_t a = to == 0 ? 0 : rest(to - 1), b = to < rest_size ? rest(to) : kEnd;
          const double removed = T(prev, first) + T(last, next) - T(prev, next);
          const double added = T(a, first) + T(last, b) - T(a, b);
          if (added - removed < -1e-9) {
            std::vector<int> run(order.begin() + i, order.begin() + i + len), moved;
            moved.insert(moved.end(), order.begin(), order.begin() + i);
            moved.insert(moved.end(), order.begin() + i + len, order.end());
            moved.insert(moved.begin() + to, run.begin(), run.end());
            order = std::move(moved);
            improved = true;
          }
        }
  }
  return order;
}

}  // namespace

PoseOrder order_attitudes(const std::vector<Attitude>& attitudes, const RigMotion& motion,
                          const Attitude& start) {
  PoseOrder out;
  const int n = static_cast<int>(attitudes.size());
  if (n == 0) return out;
  const auto t = time_matrix(attitudes, motion, start);
  out.lower_bound_s = spanning_tree_s(t, attitudes.size() + 1);
  out.exact = n <= kExactOrderMax;
  out.order = out.exact ? held_karp(t, n) : heuristic(t, n);
  out.travel_s = travel_s(attitudes, out.order, motion, start);
  return out;
}

SessionTime predict_session_time(const std::vector<Attitude>& attitudes,
                                 const std::vector<int>& order, const RigMotion& motion,
                                 const SessionTiming& timing, const Attitude& start) {
  SessionTime s;
  s.moves_s = travel_s(attitudes, order, motion, start);
  s.in_position_s = timing.in_position_s * double(order.size());
  s.settle_s = timing.settle_s * double(order.size());
  s.readings_s =
      double(order.size()) * double(timing.discard + timing.readings) / timing.sample_rate_hz;
  return s;
}

}  // namespace magrig
