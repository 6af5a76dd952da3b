// The keep-alive feeds the table's watchdog only while the parts it vouches for are alive: a
// timer that fires proves nothing if the runner or the io loop has stalled.
#include <gtest/gtest.h>

#include <thread>

#include "daemon/keepalive.hpp"

using namespace magrig;
using namespace magrig::daemon;
using namespace std::chrono_literals;

namespace {

// Counts heartbeats; everything else is never called by the keep-alive.
class CountingTable final : public drivers::Turntable {
 public:
  std::atomic<int> beats{0};
  std::atomic<bool> up{true};
  drivers::Status configure() override { return drivers::ok(); }
  drivers::Status activate() override { return drivers::ok(); }
  drivers::Status deactivate() override { return drivers::ok(); }
  drivers::Status home() override { return drivers::ok(); }
  drivers::DeviceResult<drivers::TurntableState> move_to(const Attitude&) override {
    return drivers::TurntableState{};
  }
  drivers::DeviceResult<drivers::TurntableState> read_state() override {
    return drivers::TurntableState{};
  }
  drivers::Status halt() override { return drivers::ok(); }
  drivers::Status emergency_stop() override { return drivers::ok(); }
  drivers::Status reset_faults() override { return drivers::ok(); }
  drivers::Status heartbeat() override {
    ++beats;
    return drivers::ok();
  }
  bool connected() const override { return up; }
  void set_cancel_flag(const std::atomic<bool>*) override {}
  void set_poll_hook(std::function<void()>) override {}
};

}  // namespace

TEST(Keepalive, FeedsOnlyWhileThePartsAreAliveAndTheTableConnected) {
  CountingTable table;
  Liveness runner;
  std::atomic<bool> beating{true};
  std::thread runner_thread([&] {
    while (beating) {
      runner.beat();
      std::this_thread::sleep_for(10ms);
    }
  });
  {
    Keepalive k(table, 10ms, [&] { return runner.alive(200ms) ? std::string() : "stalled"; });
    std::this_thread::sleep_for(300ms);
    const int fed = table.beats;
    EXPECT_GT(fed, 10);
    // The runner stalls: the feeds stop once its last beat is older than the limit.
    beating = false;
    runner_thread.join();
    std::this_thread::sleep_for(400ms);
    const int after_stall = table.beats;
    std::this_thread::sleep_for(500ms);
    EXPECT_EQ(table.beats.load(), after_stall) << "fed while the runner had stalled";
    // A declared bounded call (a magnetometer read) counts as alive until its bound.
    runner.busy_for(600ms);
    std::this_thread::sleep_for(300ms);
    EXPECT_GT(table.beats.load(), after_stall + 5);
    std::this_thread::sleep_for(600ms);
    const int after_bound = table.beats;
    std::this_thread::sleep_for(300ms);
    EXPECT_EQ(table.beats.load(), after_bound) << "fed past the declared bound";
    // Alive, but not connected: never fed (the heartbeat never connects).
    runner.busy_for(10s);
    table.up = false;
    const int disconnected = table.beats;
    std::this_thread::sleep_for(300ms);
    EXPECT_EQ(table.beats.load(), disconnected);
  }
}

TEST(Keepalive, PeriodIsAQuarterOfTheWatchdogWithinBounds) {
  EXPECT_EQ(keepalive_period(2000ms), 250ms);
  EXPECT_EQ(keepalive_period(300ms), 75ms);
  EXPECT_EQ(keepalive_period(20ms), 10ms);
  EXPECT_EQ(keepalive_period(0ms), 250ms);  // off here; a restarted controller may have one
}
