// The Modbus turntable driver against magrig-sim (an independent implementation of the register
// map): moves land in the in-position window; limits, faults, a stuck axis, link faults and the
// heartbeat watchdog each end as their named error.
#include <gtest/gtest.h>

#include <atomic>
#include <nlohmann/json.hpp>
#include <thread>

#include "drivers/modbus_turntable.hpp"
#include "sim_process.hpp"

using namespace magrig;
using namespace magrig::drivers;
using magrig::testing::SimProcess;

namespace {

ModbusTurntableConfig config_for(const SimProcess& sim) {
  ModbusTurntableConfig c;
  c.port = sim.modbus_port();
  c.heartbeat_timeout = std::chrono::milliseconds(0);  // watchdog off unless a test wants it
  c.response_timeout = std::chrono::milliseconds(300);
  c.backoff_initial = std::chrono::milliseconds(20);
  c.axes = {AxisLimits{-360, 360, 90, 180}, AxisLimits{-60, 60, 60, 120},
            AxisLimits{-60, 60, 60, 120}};
  c.settle_allowance = std::chrono::milliseconds(1500);
  return c;
}

struct Rig {
  SimProcess sim;
  ModbusTurntable table;
  explicit Rig(std::vector<std::string> args = {}) : sim(std::move(args)), table(config_for(sim)) {}
  explicit Rig(ModbusTurntableConfig c)
      : sim(), table([&] {
          c.port = sim.modbus_port();
          return c;
        }()) {}
  void up() {
    auto c = table.configure();
    ASSERT_TRUE(c) << c.error().message;
    auto a = table.activate();
    ASSERT_TRUE(a) << a.error().message;
  }
};

}  // namespace

TEST(TurntableDriver, MoveLandsInThePositionWindow) {
  Rig rig;
  rig.up();
  const Attitude target{30, 20, -15};
  auto st = rig.table.move_to(target);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[0].position_deg, 30, 0.01);
  EXPECT_NEAR(st->axes[1].position_deg, 20, 0.01);
  EXPECT_NEAR(st->axes[2].position_deg, -15, 0.01);
  EXPECT_TRUE(st->all_in_position);
  EXPECT_TRUE(st->remote);
  // The simulator's true attitude (not only its encoder registers) is where the driver says.
  const auto state = nlohmann::json::parse(rig.sim.ctl("state").substr(3));
  EXPECT_NEAR(double(state["attitude_deg"][1]), 20, 0.01);
  auto back = rig.table.move_to({0, 0, 0});
  ASSERT_TRUE(back) << back.error().message;
  EXPECT_NEAR(back->axes[0].position_deg, 0, 0.01);
}

TEST(TurntableDriver, LimitsAreCheckedBeforeAnythingMoves) {
  Rig rig;
  rig.up();
  auto st = rig.table.move_to({0, 75, 0});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::out_of_range);
  EXPECT_NE(st.error().message.find("pitch 75.00° is outside its limits"), std::string::npos)
      << st.error().message;
  auto now = rig.table.read_state();
  ASSERT_TRUE(now);
  EXPECT_FALSE(now->axes[1].moving);
  EXPECT_NEAR(now->axes[1].position_deg, 0, 1e-3);
}

TEST(TurntableDriver, StuckAxisIsNamedAndTheTableHalted) {
  Rig rig;
  rig.up();
  EXPECT_EQ(rig.sim.ctl("axis stuck roll on"), "OK");
  const auto t0 = std::chrono::steady_clock::now();
  auto st = rig.table.move_to({10, 10, 10});
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::stuck_axis);
  EXPECT_NE(st.error().message.find("roll did not reach 10.00°"), std::string::npos)
      << st.error().message;
  // It gave up after the time the move needs (its budget), not after an arbitrary wait.
  const auto budget = rig.table.move_budget_s({0, 0, 0}, {10, 10, 10});
  EXPECT_GE(took, budget[2]);
  EXPECT_LT(took, budget[2] + 2.0);
}

TEST(TurntableDriver, AxisFaultIsNamedWithItsCode) {
  Rig rig;
  rig.up();
  EXPECT_EQ(rig.sim.ctl("axis fault pitch 42"), "OK");
  auto st = rig.table.move_to({5, 5, 5});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::axis_fault);
  EXPECT_NE(st.error().message.find("pitch axis fault, error code 42"), std::string::npos)
      << st.error().message;
  ASSERT_TRUE(rig.table.reset_faults());
  auto again = rig.table.move_to({5, 5, 5});
  EXPECT_TRUE(again) << again.error().message;
}

TEST(TurntableDriver, EmergencyStopLatchesUntilReset) {
  Rig rig;
  rig.up();
  ASSERT_TRUE(rig.table.emergency_stop());
  auto st = rig.table.move_to({20, 0, 0});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::emergency_stop);
  ASSERT_TRUE(rig.table.reset_faults());
  auto ok = rig.table.move_to({20, 0, 0});
  EXPECT_TRUE(ok) << ok.error().message;
}

TEST(TurntableDriver, DroppedConnectionReconnectsAndCompletes) {
  Rig rig;
  rig.up();
  EXPECT_EQ(rig.sim.ctl("modbus drop 2"), "OK");
  auto st = rig.table.move_to({15, -10, 5});
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_GE(rig.table.link_stats().reconnects, 1);
  EXPECT_NEAR(st->axes[1].position_deg, -10, 0.01);
}

TEST(TurntableDriver, ExceptionReplyIsNamedAndNotRetried) {
  Rig rig;
  rig.up();
  EXPECT_EQ(rig.sim.ctl("modbus exception 2 1"), "OK");  // illegal data address, once
  auto st = rig.table.read_state();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::modbus_exception);
  EXPECT_EQ(rig.table.link_stats().exceptions, 1);
  EXPECT_TRUE(rig.table.read_state());  // the next request is answered again
}

TEST(TurntableDriver, SilentTableTimesOutAfterTheConfiguredAttempts) {
  Rig rig;
  rig.up();
  EXPECT_EQ(rig.sim.ctl("modbus timeout on"), "OK");
  auto st = rig.table.read_state();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::timeout);
  EXPECT_NE(st.error().message.find("after 5 attempts"), std::string::npos) << st.error().message;
  EXPECT_EQ(rig.sim.ctl("modbus timeout off"), "OK");
  auto back = rig.table.read_state();
  EXPECT_TRUE(back) << back.error().message;  // the link recovers by itself
}

TEST(TurntableDriver, HeartbeatLossHaltsTheTable) {
  SimProcess sim;
  auto c = config_for(sim);
  c.heartbeat_timeout = std::chrono::milliseconds(200);
  ModbusTurntable table(c);
  ASSERT_TRUE(table.configure());
  ASSERT_TRUE(table.activate());
  // No heartbeat now: wait (bounded) until the table reports the lapse.
  DeviceResult<TurntableState> st = table.read_state();
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (st && !st->heartbeat_lost && std::chrono::steady_clock::now() < deadline)
    st = table.read_state();
  ASSERT_TRUE(st);
  EXPECT_TRUE(st->heartbeat_lost);
  auto mv = table.move_to({10, 0, 0});
  ASSERT_FALSE(mv);
  EXPECT_EQ(mv.error().code, DeviceErrc::heartbeat_lost);
  ASSERT_TRUE(table.reset_faults());
  // The move does not feed the watchdog: another thread does, as magrigd's keep-alive does,
  // through the same connection while the move polls it. The move takes several timeouts.
  std::atomic<bool> feeding{true};
  std::atomic<long> fed{0}, failed{0};
  std::thread feeder([&] {
    while (feeding) {
      (table.heartbeat() ? fed : failed)++;
      std::this_thread::sleep_for(std::chrono::milliseconds(40));  // the keep-alive's period
    }
  });
  auto ok = table.move_to({-300, 0, 0});  // 310° at 90°/s: about 4 s, 20 watchdog timeouts
  feeding = false;
  feeder.join();
  EXPECT_TRUE(ok) << ok.error().message;
  EXPECT_GT(fed.load(), 50);
  EXPECT_EQ(failed.load(), 0);
  auto after = table.read_state();
  ASSERT_TRUE(after);
  EXPECT_FALSE(after->heartbeat_lost);
  EXPECT_TRUE(after->latched_faults().empty());
}

TEST(TurntableDriver, HeartbeatNeverConnects) {
  SimProcess sim;
  ModbusTurntable table(config_for(sim));
  EXPECT_FALSE(table.connected());
  auto h = table.heartbeat();
  ASSERT_FALSE(h);
  EXPECT_EQ(h.error().code, DeviceErrc::not_connected);
  EXPECT_FALSE(table.connected());
  ASSERT_TRUE(table.configure());
  EXPECT_TRUE(table.connected());
  EXPECT_TRUE(table.heartbeat());
}

// A controller restarted under a move comes back with its power-on settings (here 20°/s and a
// 1 s watchdog): the move fails as controller_reset, and the next move re-applies ours first.
TEST(TurntableDriver, ARestartedControllerGetsItsSettingsAgain) {
  SimProcess sim({"--power-on-rate-deg-per-s", "5", "--power-on-heartbeat-timeout-ms", "1000"});
  auto c = config_for(sim);
  c.axes[0].rate_deg_per_s = 90;
  c.axes[0].acceleration_deg_per_s2 = 360;
  ModbusTurntable table(c);
  ASSERT_TRUE(table.configure());
  ASSERT_TRUE(table.activate());
  ASSERT_TRUE(table.move_to({30, 0, 0}));
  EXPECT_EQ(sim.ctl("restart"), "OK restart");
  auto mv = table.move_to({-30, 0, 0});
  // Either the restart is seen before the move is written (settings re-applied, move done) or
  // during it (controller_reset); the retry then completes at our rate.
  if (!mv) {
    EXPECT_EQ(mv.error().code, DeviceErrc::controller_reset) << mv.error().message;
    mv = table.move_to({-30, 0, 0});
  }
  ASSERT_TRUE(mv) << mv.error().message;
  const auto state = nlohmann::json::parse(sim.ctl("state").substr(3));
  EXPECT_NEAR(state["rate_deg_per_s"][0].get<double>(), 90, 1e-6) << state.dump();
  EXPECT_EQ(state["heartbeat_timeout_ms"], 0) << state.dump();  // config_for: watchdog off
  EXPECT_GE(table.link_stats().reconfigurations, 1);
}

TEST(TurntableDriver, AnotherMapVersionIsRefusedBeforeAnythingIsWritten) {
  SimProcess sim;
  auto c = config_for(sim);
  c.expected_map_version = 2;
  c.heartbeat_timeout = std::chrono::milliseconds(700);
  ModbusTurntable table(c);
  auto s = table.configure();
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code, DeviceErrc::bad_config);
  EXPECT_NE(s.error().message.find("map_version 1"), std::string::npos) << s.error().message;
  EXPECT_NE(s.error().message.find("expected_map_version is 2"), std::string::npos);
  const auto state = nlohmann::json::parse(sim.ctl("state").substr(3));
  EXPECT_EQ(state["heartbeat_timeout_ms"], 0) << state.dump();  // nothing was written
}

TEST(TurntableDriver, NoServerIsANamedConnectionError) {
  ModbusTurntableConfig c;
  c.port = 1;  // nothing listens on port 1 of the loopback
  c.max_attempts = 2;
  c.backoff_initial = std::chrono::milliseconds(5);
  ModbusTurntable table(c);
  auto s = table.configure();
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code, DeviceErrc::not_connected);
  EXPECT_NE(s.error().message.find("127.0.0.1:1"), std::string::npos);
  c.axes[1].min_deg = 10;
  c.axes[1].max_deg = 5;
  ModbusTurntable bad(c);
  auto b = bad.configure();
  ASSERT_FALSE(b);
  EXPECT_EQ(b.error().code, DeviceErrc::bad_config);
  EXPECT_NE(b.error().message.find("turntable.axes[1]"), std::string::npos);
}
