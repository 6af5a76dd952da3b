#pragma once
// The order in which a turntable visits attitudes, and how long a session takes (issue 12,
// items 2 and 3). The axes move together; a move lasts as long as its slowest axis' trapezoidal
// profile (rate and acceleration limits). Pure.
#include <array>
#include <vector>

#include "calib/types.hpp"

namespace magrig {

struct AxisMotion {
  double rate_deg_per_s = 10;
  double acceleration_deg_per_s2 = 20;
  bool continuous = false;  // a yaw axis that may wrap: it takes the shorter way round
};

// Yaw, pitch, roll.
using RigMotion = std::array<AxisMotion, 3>;

// Time of a trapezoidal move over `distance_deg` (a triangle when it never reaches the rate).
double axis_move_s(double distance_deg, const AxisMotion& axis);
// Time of a move of all three axes together: the slowest axis'.
double move_s(const Attitude& from, const Attitude& to, const RigMotion& motion);

struct PoseOrder {
  std::vector<int> order;  // indices into the attitudes, in visiting order
  double travel_s = 0;     // total move time from `start` through them all
  // A lower bound on any order's travel time (the minimum spanning tree of the start and the
  // attitudes), and whether `order` is proven optimal.
  double lower_bound_s = 0;
  bool exact = false;
};

// Poses up to this many are ordered exactly (Held–Karp, O(2ⁿ·n²)); beyond, nearest neighbour
// improved by 2-opt and Or-opt, with the gap to the lower bound reported.
inline constexpr int kExactOrderMax = 18;

// The visiting order of least total move time from `start` (the table's attitude before the
// session), each attitude visited once, no return.
PoseOrder order_attitudes(const std::vector<Attitude>& attitudes, const RigMotion& motion,
                          const Attitude& start = {0, 0, 0});

// Travel time of visiting the attitudes in the given order from `start`.
double travel_s(const std::vector<Attitude>& attitudes, const std::vector<int>& order,
                const RigMotion& motion, const Attitude& start = {0, 0, 0});

// Predicted session time: moves, then at each pose the controller's in-position time, the
// settle time and the readings discarded and kept at the instrument's rate. Operator steps are
// not the rig's and are excluded.
struct SessionTiming {
  double settle_s = 0.5;
  int discard = 0;
  int readings = 10;
  double sample_rate_hz = 10;
  // What a controller takes after arriving before it reports in position (its own settling
  // window; the simulator's 0.25 s): part of each move as the table executes it.
  double in_position_s = 0;
};
struct SessionTime {
  double moves_s = 0, in_position_s = 0, settle_s = 0, readings_s = 0;
  double total_s() const { return moves_s + in_position_s + settle_s + readings_s; }
};
SessionTime predict_session_time(const std::vector<Attitude>& attitudes,
                                 const std::vector<int>& order, const RigMotion& motion,
                                 const SessionTiming& timing, const Attitude& start = {0, 0, 0});

}  // namespace magrig
