// The motion policy every table gets, against a fake port in-process: no protocol, no process.
// The fake moves its axes a fixed step per poll towards the set-points (or not at all, when an
// axis is stuck), and records what was written, so each rule is checked by what the controller
// would have been told: limits before anything is sent, a halt on every way out of a move but
// arrival, a lost move named, arrival only within the window and with the controller's flag.
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "drivers/motion_supervisor.hpp"

namespace {

using namespace magrig;
using namespace magrig::drivers;

class FakePort : public TablePort {
 public:
  std::array<double, 3> position{0, 0, 0}, target{0, 0, 0};
  double step_deg = 5;  // per poll
  std::array<bool, 3> stuck{false, false, false};
  bool report_in_position = true;  // the controller's own flag, when it is there
  int fault_after_reads = -1;      // an axis fault from this read on
  int lost_after_reads = -1;       // the controller forgets the move from this read on
  bool needs_restore = false;      // prepare_move has something to restore
  std::vector<std::string> log;    // what the supervisor asked for, in order
  int reads = 0;
  bool homing = false;
  std::atomic<bool>* cancel_with_fault = nullptr;  // set as the fault appears (an e-stop's doing)

  DeviceResult<TurntableState> read_state() override {
    ++reads;
    TurntableState st;
    for (size_t n = 0; n < 3; ++n) {
      if (!stuck[n]) {
        const double d = target[n] - position[n];
        position[n] += std::abs(d) <= step_deg ? d : std::copysign(step_deg, d);
      }
      st.axes[n].position_deg = position[n];
      st.axes[n].moving = position[n] != target[n];
      st.axes[n].in_position = report_in_position && !st.axes[n].moving;
      st.axes[n].homed = homing && position[n] == 0;
    }
    st.all_in_position = report_in_position && position == target;
    if (fault_after_reads >= 0 && reads > fault_after_reads) {
      if (cancel_with_fault) *cancel_with_fault = true;
      st.axes[1].fault = true;
      st.axes[1].error_code = 17;
      st.any_fault = true;
    }
    return st;
  }
  DeviceResult<bool> prepare_move() override {
    log.emplace_back("prepare");
    const bool restored = needs_restore;
    needs_restore = false;
    return restored;
  }
  Status write_targets(const Attitude& t) override {
    log.emplace_back("targets");
    target = {t.yaw_deg, t.pitch_deg, t.roll_deg};
    return ok();
  }
  Status start_homing() override {
    log.emplace_back("home");
    homing = true;
    target = {0, 0, 0};
    return ok();
  }
  Status halt() override {
    log.emplace_back("halt");
    target = position;
    return ok();
  }
  std::optional<DeviceError> move_lost() override {
    if (lost_after_reads >= 0 && reads > lost_after_reads)
      return device_error(DeviceErrc::controller_reset, "fake: the controller restarted");
    return std::nullopt;
  }
  bool halted() const { return !log.empty() && log.back() == "halt"; }
};

MotionSettings settings() {
  MotionSettings s;
  s.axes = {AxisLimits{-180, 180, 100, 1000}, AxisLimits{-45, 45, 100, 1000},
            AxisLimits{-45, 45, 100, 1000}};
  s.in_position_window_deg = 0.01;
  s.move_time_margin = 1.5;
  s.settle_allowance = std::chrono::milliseconds(100);
  s.poll_period = std::chrono::milliseconds(1);
  return s;
}

TEST(MotionSupervisor, AMoveArrivesWithinTheWindowWithTheControllersFlag) {
  FakePort port;
  MotionSupervisor m(settings(), port);
  int polls = 0;
  auto st = m.move_to({30, -20, 12.5}, nullptr, [&] { ++polls; });
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[0].position_deg, 30, 1e-9);
  EXPECT_NEAR(st->axes[1].position_deg, -20, 1e-9);
  EXPECT_NEAR(st->axes[2].position_deg, 12.5, 1e-9);
  EXPECT_EQ(polls, 6);  // 30° at 5° a poll: the poll hook is the caller's sign of life
  EXPECT_EQ(port.log, (std::vector<std::string>{"prepare", "targets"}));  // never halted
}

TEST(MotionSupervisor, ATargetBeyondALimitIsRefusedBeforeAnythingIsSent) {
  for (const Attitude& t : {Attitude{0, 45.5, 0}, Attitude{-181, 0, 0}, Attitude{0, 0, NAN},
                            Attitude{0, 0, INFINITY}}) {
    FakePort port;
    MotionSupervisor m(settings(), port);
    auto st = m.move_to(t, nullptr, {});
    ASSERT_FALSE(st);
    EXPECT_EQ(st.error().code, DeviceErrc::out_of_range);
    EXPECT_NE(st.error().message.find("nothing was moved"), std::string::npos);
    EXPECT_TRUE(port.log.empty()) << "something was sent";
    EXPECT_EQ(port.reads, 0);
  }
  FakePort port;
  MotionSupervisor m(settings(), port);
  EXPECT_TRUE(m.move_to({0, 45, -45}, nullptr, {}));  // the limits themselves are reachable
}

TEST(MotionSupervisor, AStuckAxisIsNamedAndTheTableHaltedAfterItsBudget) {
  FakePort port;
  port.stuck[2] = true;
  MotionSupervisor m(settings(), port);
  const auto start = std::chrono::steady_clock::now();
  auto st = m.move_to({10, 10, 10}, nullptr, {});
  const double took =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::stuck_axis);
  EXPECT_NE(st.error().message.find("roll did not reach 10.00°"), std::string::npos)
      << st.error().message;
  EXPECT_TRUE(port.halted());
  // Its budget: 1.5 × the 10° triangle at 1000°/s² (0.2 s) + 0.1 s; it waited at least that.
  const auto budget = m.move_budget_s({0, 0, 0}, {10, 10, 10});
  EXPECT_NEAR(budget[2], 1.5 * 2 * std::sqrt(10.0 / 1000) + 0.1, 1e-12);
  EXPECT_GE(took, budget[2]);
}

TEST(MotionSupervisor, TheBudgetIsTheTrapezoidOrTheTriangle) {
  FakePort port;
  MotionSupervisor m(settings(), port);
  // 100°/s, 1000°/s²: the ramp takes 10°, so 5° is a triangle and 100° a trapezoid.
  const auto b = m.move_budget_s({0, 0, 0}, {100, 5, 0});
  EXPECT_NEAR(b[0], 1.5 * (100.0 / 100 + 100.0 / 1000) + 0.1, 1e-12);
  EXPECT_NEAR(b[1], 1.5 * 2 * std::sqrt(5.0 / 1000) + 0.1, 1e-12);
  EXPECT_NEAR(b[2], 0.1, 1e-12);
}

TEST(MotionSupervisor, CancellingAMoveHaltsTheTable) {
  FakePort port;
  port.step_deg = 0.5;
  MotionSupervisor m(settings(), port);
  std::atomic<bool> cancel{false};
  int polls = 0;
  auto st = m.move_to({40, 0, 0}, &cancel, [&] {
    if (++polls == 3) cancel = true;
  });
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::cancelled);
  EXPECT_TRUE(port.halted());
  EXPECT_LT(port.position[0], 40);
}

TEST(MotionSupervisor, AnErrorThatComesWithACancellationIsTheCancellation) {
  // An e-stop sets the cancel flag, then opens the interlocks on its own connection: the next
  // poll here fails for it, and the runner must see the abort, not a device fault.
  FakePort port;
  port.step_deg = 1;
  port.fault_after_reads = 3;
  MotionSupervisor m(settings(), port);
  std::atomic<bool> cancel{false};
  port.cancel_with_fault = &cancel;
  auto st = m.move_to({40, 0, 0}, &cancel, {});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::cancelled) << st.error().message;
  EXPECT_TRUE(port.halted());
  // Cancelled before it began: nothing is read or written.
  FakePort idle;
  std::atomic<bool> already{true};
  MotionSupervisor n(settings(), idle);
  auto none = n.move_to({10, 0, 0}, &already, {});
  ASSERT_FALSE(none);
  EXPECT_EQ(none.error().code, DeviceErrc::cancelled);
  EXPECT_TRUE(idle.log.empty());
  EXPECT_EQ(idle.reads, 0);
}

TEST(MotionSupervisor, AFaultDuringAMoveHaltsTheTableAndIsNamed) {
  FakePort port;
  port.step_deg = 1;
  port.fault_after_reads = 4;
  MotionSupervisor m(settings(), port);
  auto st = m.move_to({40, 0, 0}, nullptr, {});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::axis_fault);
  EXPECT_NE(st.error().message.find("pitch axis fault, error code 17"), std::string::npos);
  EXPECT_TRUE(port.halted());
}

TEST(MotionSupervisor, AFaultBeforeTheMoveSendsNoTargets) {
  FakePort port;
  port.fault_after_reads = 0;
  MotionSupervisor m(settings(), port);
  auto st = m.move_to({10, 0, 0}, nullptr, {});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::axis_fault);
  EXPECT_EQ(port.log, (std::vector<std::string>{"prepare"}));
}

TEST(MotionSupervisor, AControllerThatForgetsTheMoveIsNamedAndHalted) {
  FakePort port;
  port.step_deg = 1;
  port.lost_after_reads = 3;
  MotionSupervisor m(settings(), port);
  auto st = m.move_to({20, 0, 0}, nullptr, {});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::controller_reset);
  EXPECT_TRUE(port.halted());
}

TEST(MotionSupervisor, ArrivalNeedsTheControllersFlagNotOnlyThePosition) {
  // Every axis within the window but the controller never in position: not there, and not a
  // wait for ever either (the first version of this supervisor, like the Modbus driver before
  // it, polled on: each axis was "there", so none counted as stuck). It ends at the longest
  // budget, naming the axes the controller did not report.
  FakePort port;
  port.report_in_position = false;
  MotionSupervisor m(settings(), port);
  auto st = m.move_to({5, 0, 0}, nullptr, {});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::stuck_axis);
  EXPECT_NE(st.error().message.find("did not report yaw, pitch, roll in position"),
            std::string::npos)
      << st.error().message;
  EXPECT_TRUE(port.halted());
}

TEST(MotionSupervisor, WhatARestartUndidIsRestoredAndTheStateReadAgainBeforeMoving) {
  FakePort port;
  port.needs_restore = true;
  MotionSupervisor m(settings(), port);
  ASSERT_TRUE(m.move_to({10, 0, 0}, nullptr, {}));
  EXPECT_EQ(port.log, (std::vector<std::string>{"prepare", "targets"}));
  // One read before prepare, one after it restored, then the polls of a 10° move (2).
  EXPECT_EQ(port.reads, 4);
}

TEST(MotionSupervisor, HomingEndsWhenEveryAxisIsHomedOrHaltsWhenOneIsStuck) {
  FakePort port;
  port.position = {20, 10, -5};
  MotionSupervisor ok_home(settings(), port);
  ASSERT_TRUE(ok_home.home({}));
  EXPECT_EQ(port.position, (std::array<double, 3>{0, 0, 0}));
  EXPECT_EQ(port.log, (std::vector<std::string>{"home"}));
  FakePort stuck;
  stuck.position = {20, 10, 0};
  stuck.stuck[0] = true;
  MotionSupervisor m(settings(), stuck);
  auto s = m.home({});
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code, DeviceErrc::stuck_axis);
  EXPECT_TRUE(stuck.halted());
}

}  // namespace
