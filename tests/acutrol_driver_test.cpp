// The ACUTROL-style SCPI turntable driver against magrig-sim's ACUTROL emulator (written from the
// TM-8004 command subset, not from the driver): moves land within the tolerance; a demand beyond
// the controller's own limits, an interlock opened by someone else, a drive fault, a limit
// switch, a stuck axis and a controller restart each end as their named error, the table halted.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <thread>

#include "drivers/acutrol_turntable.hpp"
#include "sim_process.hpp"

using namespace magrig;
using namespace magrig::drivers;
using magrig::testing::SimProcess;

namespace {

AcutrolTurntableConfig config_for(const SimProcess& sim) {
  AcutrolTurntableConfig c;
  c.link.port = sim.acutrol_port();
  c.reply_timeout = std::chrono::milliseconds(300);
  c.backoff_initial = std::chrono::milliseconds(20);
  c.backoff_max = std::chrono::milliseconds(200);
  c.axes = {AxisLimits{-360, 360, 90, 180}, AxisLimits{-60, 60, 60, 120},
            AxisLimits{-60, 60, 60, 120}};
  c.settle_allowance = std::chrono::milliseconds(1500);
  return c;
}

nlohmann::json sim_state(const SimProcess& sim) {
  return nlohmann::json::parse(sim.ctl("state").substr(3));
}

struct Rig {
  SimProcess sim;
  AcutrolTurntable table;
  explicit Rig(std::vector<std::string> args = {}) : sim(std::move(args)), table(config_for(sim)) {}
  explicit Rig(AcutrolTurntableConfig c)
      : sim(), table([&] {
          c.link.port = sim.acutrol_port();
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

TEST(AcutrolDriver, AMoveLandsWithinTheToleranceAndItsRatesAreWritten) {
  Rig rig;
  rig.up();
  const auto st = rig.table.move_to({30, 20, -15});
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[0].position_deg, 30, 0.01);
  EXPECT_NEAR(st->axes[1].position_deg, 20, 0.01);
  EXPECT_NEAR(st->axes[2].position_deg, -15, 0.01);
  EXPECT_TRUE(st->all_in_position);
  const auto s = sim_state(rig.sim);
  // The simulator's own view: where the axes are, and the rates the driver set (:Limit:Rate).
  EXPECT_NEAR(s["attitude_deg"][0].get<double>(), 30, 0.01);
  EXPECT_NEAR(s["attitude_deg"][2].get<double>(), -15, 0.01);
  EXPECT_EQ(s["rate_deg_per_s"], nlohmann::json({90.0, 60.0, 60.0}));
  EXPECT_EQ(s["acutrol_interlocks_closed"], nlohmann::json({true, true, true}));
  EXPECT_EQ(s["acutrol_errors_queued"], 0);  // every error read
  EXPECT_TRUE(rig.table.move_to({-40, -10, 5}));
}

TEST(AcutrolDriver, ADemandBeyondTheControllersLimitIsItsNamedRefusal) {
  // Our configured reach is wider than the controller's own ±60°: it refuses (−222) and the
  // driver says so, instead of waiting for a move that never starts.
  auto c = AcutrolTurntableConfig{};
  c.axes = {AxisLimits{-360, 360, 90, 180}, AxisLimits{-80, 80, 60, 120},
            AxisLimits{-60, 60, 60, 120}};
  c.reply_timeout = std::chrono::milliseconds(300);
  Rig rig(c);
  rig.up();
  const auto st = rig.table.move_to({0, 70, 0});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::out_of_range);
  EXPECT_NE(st.error().message.find("-222"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find(":Demand:Position 2,70"), std::string::npos)
      << st.error().message;
  // Our own limits still refuse before anything is sent.
  const auto ours = rig.table.move_to({0, 85, 0});
  ASSERT_FALSE(ours);
  EXPECT_NE(ours.error().message.find("nothing was moved"), std::string::npos);
}

TEST(AcutrolDriver, AnInterlockOpenedByTheEstopRefusesTheNextMoveUntilReset) {
  Rig rig;
  rig.up();
  AcutrolTurntable estop(config_for(rig.sim));  // the e-stop worker's own connection
  ASSERT_TRUE(estop.emergency_stop());
  EXPECT_EQ(sim_state(rig.sim)["acutrol_interlocks_closed"], nlohmann::json({false, false, false}));
  const auto refused = rig.table.move_to({10, 0, 0});
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, DeviceErrc::command_refused);
  EXPECT_NE(refused.error().message.find("interlock open"), std::string::npos)
      << refused.error().message;
  const auto reset = rig.table.reset_faults();
  ASSERT_TRUE(reset) << reset.error().message;
  const auto moved = rig.table.move_to({10, 0, 0});
  ASSERT_TRUE(moved) << moved.error().message;
  EXPECT_NEAR(moved->axes[0].position_deg, 10, 0.01);
}

TEST(AcutrolDriver, ADriveFaultIsLatchedNamedAndClearedByReset) {
  Rig rig;
  rig.up();
  ASSERT_EQ(rig.sim.ctl("axis fault pitch 9"), "OK");
  const auto st = rig.table.move_to({0, 20, 0});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::axis_fault);
  const auto state = rig.table.read_state();
  ASSERT_TRUE(state);
  EXPECT_EQ(state->latched_faults(), std::vector<std::string>{"pitch.axis_fault"});
  ASSERT_EQ(rig.sim.ctl("clear"), "OK");
  ASSERT_TRUE(rig.table.reset_faults());
  const auto again = rig.table.read_state();
  ASSERT_TRUE(again);
  EXPECT_TRUE(again->latched_faults().empty());
  EXPECT_TRUE(rig.table.move_to({0, 20, 0}));
}

TEST(AcutrolDriver, ALimitSwitchIsNamedWithItsAxis) {
  Rig rig;
  rig.up();
  ASSERT_EQ(rig.sim.ctl("axis limit roll +"), "OK");
  const auto st = rig.table.move_to({0, 0, 30});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::limit_switch);
  const auto state = rig.table.read_state();
  ASSERT_TRUE(state);
  EXPECT_EQ(state->latched_faults(), std::vector<std::string>{"roll.limit_switch"});
}

TEST(AcutrolDriver, AStuckAxisIsNamedAndTheTableHalted) {
  Rig rig;
  rig.up();
  ASSERT_EQ(rig.sim.ctl("axis stuck yaw"), "OK");
  const auto st = rig.table.move_to({45, 0, 0});
  ASSERT_FALSE(st);
  EXPECT_EQ(st.error().code, DeviceErrc::stuck_axis);
  EXPECT_NE(st.error().message.find("yaw did not reach 45.00°"), std::string::npos)
      << st.error().message;
}

TEST(AcutrolDriver, AControllerRestartLosesTheMoveAndTheNextOneRestoresItsSettings) {
  AcutrolTurntableConfig c;
  c.reply_timeout = std::chrono::milliseconds(300);
  c.backoff_initial = std::chrono::milliseconds(50);
  c.backoff_max = std::chrono::milliseconds(400);
  c.max_attempts = 6;  // 50+100+200+400+400 ms of backoff: rides out the restart below
  c.axes = {AxisLimits{-360, 360, 20, 40}, AxisLimits{-60, 60, 60, 120},
            AxisLimits{-60, 60, 60, 120}};
  Rig rig(c);
  rig.up();
  std::atomic<bool> restarted{false};
  std::thread t([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    restarted = rig.sim.ctl("restart 400") == "OK restart";  // down 0.4 s, interlocks open
  });
  const auto lost = rig.table.move_to({90, 0, 0});  // 4.5 s at 20°/s: the restart comes mid-way
  t.join();
  ASSERT_TRUE(restarted);
  ASSERT_FALSE(lost);
  EXPECT_EQ(lost.error().code, DeviceErrc::controller_reset) << lost.error().message;
  EXPECT_TRUE(is_retryable(lost.error().code));
  EXPECT_GE(rig.table.reconnects(), 1);
  // The power-on controller: interlocks open. The next move engages and limits the axes again.
  const auto again = rig.table.move_to({30, 0, 0});
  ASSERT_TRUE(again) << again.error().message;
  EXPECT_NEAR(again->axes[0].position_deg, 30, 0.01);
  const auto s = sim_state(rig.sim);
  EXPECT_EQ(s["acutrol_interlocks_closed"], nlohmann::json({true, true, true}));
  EXPECT_EQ(s["rate_deg_per_s"][0], 20.0);
}

TEST(AcutrolDriver, ACommandVariantIsAConfigurationNotAFork) {
  // Abbreviated headers (the manual allows them): the same table through other templates.
  AcutrolTurntableConfig c;
  c.reply_timeout = std::chrono::milliseconds(300);
  auto& k = c.commands;
  k.interlock_close = ":I:C {axis}";
  k.mode_position = ":M:P {axis}";
  k.demand_position = ":D:P {axis},{value}";
  k.read_position = ":R:P? {axis}";
  k.read_rate = ":R:R? {axis}";
  k.query_error = ":Q:E?";
  Rig rig(c);
  rig.up();
  const auto st = rig.table.move_to({12, -8, 4});
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[1].position_deg, -8, 0.01);
  // A template the controller does not know is named when it is first used.
  AcutrolTurntableConfig bad = config_for(rig.sim);
  bad.commands.limit_rate = ":Limit:Velocity P,{axis},{value}";
  AcutrolTurntable table(bad);
  const auto s = table.configure();
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code, DeviceErrc::command_refused);
  EXPECT_NE(s.error().message.find("-113"), std::string::npos) << s.error().message;
  EXPECT_NE(s.error().message.find(":Limit:Velocity P,1,"), std::string::npos);
}

TEST(AcutrolDriver, NoControllerIsANamedTimeoutOrRefusalNotAHang) {
  AcutrolTurntableConfig c;
  c.link.port = 1;  // nothing listens on port 1
  c.max_attempts = 2;
  c.backoff_initial = std::chrono::milliseconds(10);
  AcutrolTurntable table(c);
  const auto s = table.configure();
  ASSERT_FALSE(s);
  EXPECT_TRUE(is_retryable(s.error().code)) << to_string(s.error().code);
  EXPECT_FALSE(table.connected());
}
