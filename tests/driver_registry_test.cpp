// The driver registry as configuration meets it: `turntable.driver` and `magnetometer.driver`
// pick a registered driver, which reads its own keys and no other's, names the key of every
// error, and states the rig and timing facts magrigd plans with. In-process: no device is opened.
#include <gtest/gtest.h>

#include <set>
#include <string>

#include "config/daemon_config.hpp"
#include "drivers/registry.hpp"

namespace {

using nlohmann::json;
using namespace magrig;

json with_magnetometer(json mag) {
  return json{{"api", {{"unix_socket", "m.sock"}}}, {"magnetometer", std::move(mag)}};
}

std::string error_of(const json& j) {
  auto c = config::parse_daemon_config(j);
  return c ? std::string("(accepted)") : c.error();
}

TEST(DriverRegistry, NamesAreUniqueAndTheFirstIsTheDefault) {
  std::set<std::string> seen;
  for (const auto& d : drivers::turntable_drivers()) EXPECT_TRUE(seen.insert(d.name).second);
  for (const auto& d : drivers::magnetometer_drivers()) EXPECT_TRUE(seen.insert(d.name).second);
  ASSERT_FALSE(drivers::turntable_drivers().empty());
  ASSERT_FALSE(drivers::magnetometer_drivers().empty());
  // No turntable section at all: the first table driver with its defaults.
  auto c = config::parse_daemon_config(
      with_magnetometer({{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}));
  ASSERT_TRUE(c) << c.error();
  EXPECT_EQ(c->turntable.driver, drivers::turntable_drivers().front().name);
  ASSERT_TRUE(c->turntable.device);
  EXPECT_TRUE(c->turntable.device->make());
  // No magnetometer.driver: the first magnetometer driver.
  auto m = config::parse_daemon_config(with_magnetometer({{"transport", "tcp"}, {"port", 1}}));
  ASSERT_TRUE(m) << m.error();
  EXPECT_EQ(m->magnetometers.front().driver, drivers::magnetometer_drivers().front().name);
}

TEST(DriverRegistry, EveryRegisteredDriverIsConfiguredByNameAndMakesItsDevice) {
  // A TCP link to a port nothing is asked of: making a device opens nothing.
  for (const auto& t : drivers::turntable_drivers()) {
    json j = with_magnetometer({{"transport", "tcp"}, {"port", 1}});
    j["turntable"] = {{"driver", t.name}};
    auto c = config::parse_daemon_config(j);
    ASSERT_TRUE(c) << t.name << ": " << c.error();
    EXPECT_EQ(c->turntable.driver, t.name);
    auto table = c->turntable.device->make();
    ASSERT_TRUE(table) << t.name;
    EXPECT_FALSE(table->connected()) << t.name;
    const auto& rig = c->turntable.rig();
    for (const auto& a : rig.axes) {
      EXPECT_LT(a.min_deg, a.max_deg) << t.name;
      EXPECT_GT(a.rate_deg_per_s, 0) << t.name;
      EXPECT_GT(a.acceleration_deg_per_s2, 0) << t.name;
    }
    EXPECT_GE(rig.pose_attempts, 1) << t.name;
    EXPECT_GT(rig.call_bound.count(), 0) << t.name;
  }
  for (const auto& m : drivers::magnetometer_drivers()) {
    auto c = config::parse_daemon_config(
        with_magnetometer({{"driver", m.name}, {"transport", "tcp"}, {"port", 1}}));
    ASSERT_TRUE(c) << m.name << ": " << c.error();
    EXPECT_EQ(c->magnetometers.front().driver, m.name);
    EXPECT_GT(c->magnetometers.front().device->sample_rate_hz(), 0) << m.name;
    auto mag = c->magnetometers.front().device->make();
    ASSERT_TRUE(mag) << m.name;
    EXPECT_GT(mag->resolution_nT(), 0) << m.name;
  }
}

TEST(DriverRegistry, AnUnknownDriverIsRefusedListingTheRegisteredOnes) {
  std::string expect = "turntable.driver: must be one of ";
  for (const auto& d : drivers::turntable_drivers())
    expect += std::string(d.name) + (&d == &drivers::turntable_drivers().back() ? "" : ", ");
  json j = with_magnetometer({{"transport", "tcp"}, {"port", 1}});
  j["turntable"] = {{"driver", "acme-9000"}};
  EXPECT_NE(error_of(j).find(expect + ", got \"acme-9000\""), std::string::npos) << error_of(j);
  j = with_magnetometer({{"driver", "squid"}, {"transport", "tcp"}, {"port", 1}});
  EXPECT_NE(
      error_of(j).find("magnetometer.driver: must be one of hmr2300, ascii-line, got \"squid\""),
      std::string::npos)
      << error_of(j);
  j["magnetometer"]["driver"] = 7;
  EXPECT_NE(error_of(j).find("magnetometer.driver: must be"), std::string::npos) << error_of(j);
}

TEST(DriverRegistry, EachMagnetometerDriverReadsItsOwnKeysAndNoOthers) {
  // Before the registry every driver's keys were accepted whatever the driver: an HMR2300
  // configured with a poll_command silently ignored it.
  EXPECT_NE(error_of(with_magnetometer({{"driver", "hmr2300"},
                                        {"transport", "tcp"},
                                        {"port", 1},
                                        {"poll_command", "D\r\n"}}))
                .find("magnetometer.poll_command: unknown key"),
            std::string::npos);
  EXPECT_NE(
      error_of(with_magnetometer(
                   {{"driver", "ascii-line"}, {"transport", "tcp"}, {"port", 1}, {"rate_sps", 20}}))
          .find("magnetometer.rate_sps: unknown key"),
      std::string::npos);
  // The keys every driver shares are still everyone's, and a typo in them is named.
  auto ok = config::parse_daemon_config(with_magnetometer({{"driver", "ascii-line"},
                                                           {"transport", "tcp"},
                                                           {"port", 1},
                                                           {"samples_per_pose", 7},
                                                           {"sample_rate_hz", 2.5}}));
  ASSERT_TRUE(ok) << ok.error();
  EXPECT_EQ(ok->magnetometers.front().samples_per_pose, 7);
  EXPECT_DOUBLE_EQ(ok->magnetometers.front().device->sample_rate_hz(), 2.5);
  EXPECT_NE(error_of(with_magnetometer({{"driver", "ascii-line"},
                                        {"transport", "tcp"},
                                        {"port", 1},
                                        {"samples_per_pos", 7}}))
                .find("magnetometer.samples_per_pos: unknown key"),
            std::string::npos);
  // A shared key's error comes first and names its key, whichever driver.
  EXPECT_NE(
      error_of(
          with_magnetometer(
              {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}, {"samples_per_pose", 0}}))
          .find("magnetometer.samples_per_pose: must be ≥ 1, got 0"),
      std::string::npos);
}

TEST(DriverRegistry, DriverErrorsNameTheKeyAndTheRule) {
  struct Case {
    json mag;
    const char* expect;
  };
  const std::vector<Case> cases{
      {{{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}, {"rate_sps", 21}},
       "magnetometer.rate_sps: the HMR2300 takes 10, 20"},
      {{{"driver", "hmr2300"}, {"transport", "serial"}}, "magnetometer.device: a serial device"},
      {{{"driver", "hmr2300"}, {"transport", "usb"}}, "magnetometer.transport: must be one of"},
      {{{"driver", "ascii-line"}, {"transport", "tcp"}, {"port", 1}, {"columns", {0, 1}}},
       "magnetometer.columns: must be three whole numbers"},
      {{{"driver", "ascii-line"}, {"transport", "tcp"}, {"port", 1}, {"columns", {0, 1, 99}}},
       "magnetometer.columns: each must be 0–63, got 99"},
      {{{"driver", "ascii-line"},
        {"transport", "tcp"},
        {"port", 1},
        {"columns", {0, 1, json::parse("18446744073709551615")}}},
       "magnetometer.columns: each must be 0–63, got 18446744073709551615"},
      {{{"driver", "ascii-line"}, {"transport", "tcp"}, {"port", 1}, {"separator", ",;"}},
       "magnetometer.separator: must be one character"},
      {{{"driver", "ascii-line"}, {"transport", "tcp"}, {"port", 1}, {"scale_to_nT", 0}},
       "magnetometer.scale_to_nT: must be a non-zero number"},
  };
  for (const auto& c : cases)
    EXPECT_NE(error_of(with_magnetometer(c.mag)).find(c.expect), std::string::npos)
        << c.mag.dump() << " → " << error_of(with_magnetometer(c.mag));
  json j = with_magnetometer({{"transport", "tcp"}, {"port", 1}});
  j["turntable"] = {{"driver", "modbus"},
                    {"axes", {json::object(), {{"max_deg", 120}}, json::object()}}};
  EXPECT_NE(error_of(j).find("turntable.axes[1].max_deg: must be ≤ 90, got 120"), std::string::npos)
      << error_of(j);
  j["turntable"] = {{"driver", "modbus"}, {"prot", 502}};
  EXPECT_NE(error_of(j).find("turntable.prot: unknown key"), std::string::npos) << error_of(j);
  j["turntable"] = "modbus";
  EXPECT_NE(error_of(j).find("turntable: must be an object"), std::string::npos) << error_of(j);
}

TEST(DriverRegistry, TheRigIsDescribedFromTheTablesOwnKeys) {
  json j = with_magnetometer({{"transport", "tcp"}, {"port", 1}});
  j["turntable"] = {{"driver", "modbus"},
                    {"in_position_time_ms", 250},
                    {"pose_attempts", 4},
                    {"heartbeat_timeout_ms", 1500},
                    {"max_attempts", 2},
                    {"response_timeout_ms", 300},
                    {"backoff_max_ms", 700},
                    {"axes",
                     {{{"min_deg", -180}, {"max_deg", 170}, {"rate_deg_per_s", 30}},
                      {{"min_deg", -45}, {"max_deg", 40}, {"acceleration_deg_per_s2", 90}},
                      json::object()}}};
  auto c = config::parse_daemon_config(j);
  ASSERT_TRUE(c) << c.error();
  const auto& rig = c->turntable.rig();
  EXPECT_DOUBLE_EQ(rig.axes[0].min_deg, -180);
  EXPECT_DOUBLE_EQ(rig.axes[0].max_deg, 170);
  EXPECT_DOUBLE_EQ(rig.axes[0].rate_deg_per_s, 30);
  EXPECT_DOUBLE_EQ(rig.axes[1].max_deg, 40);
  EXPECT_DOUBLE_EQ(rig.axes[1].acceleration_deg_per_s2, 90);
  EXPECT_DOUBLE_EQ(rig.axes[2].max_deg, 60);  // the default roll axis
  EXPECT_EQ(rig.in_position_time.count(), 250);
  EXPECT_EQ(rig.pose_attempts, 4);
  EXPECT_EQ(rig.heartbeat_timeout.count(), 1500);
  // Two attempts, each its response timeout and the longest backoff, and a second more.
  EXPECT_EQ(rig.call_bound.count(), 2 * (300 + 700) + 1000);
  // Each make() is a table of its own (the e-stop worker's must not share the runner's link).
  auto a = c->turntable.device->make(), b = c->turntable.device->make();
  ASSERT_TRUE(a && b);
  EXPECT_NE(a.get(), b.get());
  EXPECT_FALSE(a->connected());  // making a table opens nothing
}

TEST(DriverRegistry, TheHmr2300sRateIsItsConfiguredRate) {
  auto c = config::parse_daemon_config(with_magnetometer(
      {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}, {"rate_sps", 50}}));
  ASSERT_TRUE(c) << c.error();
  EXPECT_DOUBLE_EQ(c->magnetometers.front().device->sample_rate_hz(), 50);
  auto m = c->magnetometers.front().device->make();
  ASSERT_TRUE(m);
  EXPECT_NEAR(m->resolution_nT(), 6.67, 0.01);  // the HMR2300's count, not the ASCII default
}

}  // namespace

// Several sensors (issue 26): `magnetometers`, each with its id and one magnetometer's keys, its
// own driver and its own readings a pose; the single `magnetometer` is the one sensor m0; every
// error names the sensor's place in the list and the key.
TEST(SensorConfig, SeveralSensorsEachWithItsOwnDriverAndKeysOrOneCalledM0) {
  json j{{"api", {{"unix_socket", "m.sock"}}},
         {"magnetometers",
          {{{"id", "probe-a"}, {"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}},
           {{"id", "flux_1"},
            {"driver", "ascii-line"},
            {"transport", "tcp"},
            {"port", 2},
            {"samples_per_pose", 8},
            {"discard_per_pose", 1}}}}};
  auto c = config::parse_daemon_config(j);
  ASSERT_TRUE(c) << c.error();
  ASSERT_EQ(c->magnetometers.size(), 2u);
  EXPECT_EQ(c->magnetometers[0].id, "probe-a");
  EXPECT_EQ(c->magnetometers[0].driver, "hmr2300");
  EXPECT_EQ(c->magnetometers[0].samples_per_pose, 20);
  EXPECT_EQ(c->magnetometers[1].id, "flux_1");
  EXPECT_EQ(c->magnetometers[1].driver, "ascii-line");
  EXPECT_EQ(c->magnetometers[1].samples_per_pose, 8);
  EXPECT_EQ(c->magnetometers[1].discard_per_pose, 1);
  EXPECT_TRUE(c->magnetometers[1].device->make());

  auto single = config::parse_daemon_config(with_magnetometer({{"transport", "tcp"}, {"port", 1}}));
  ASSERT_TRUE(single) << single.error();
  ASSERT_EQ(single->magnetometers.size(), 1u);
  EXPECT_EQ(single->magnetometers[0].id, "m0");

  const auto refused = [&](const json& list, const std::string& expect) {
    json bad = j;
    bad["magnetometers"] = list;
    const std::string e = error_of(bad);
    EXPECT_NE(e.find(expect), std::string::npos) << "expected «" << expect << "», got: " << e;
  };
  const json a{{"id", "a"}, {"transport", "tcp"}, {"port", 1}};
  json no_id = a;
  no_id.erase("id");
  refused(json::array({a, no_id}), "magnetometers[1].id: missing");
  refused(json::array({a, a}), "magnetometers[1].id: \"a\" is magnetometers[0]'s id too");
  json spaced = a;
  spaced["id"] = "left probe";
  refused(json::array({spaced}), "magnetometers[0].id: \"left probe\" is not an id");
  json number = a;
  number["id"] = 3;
  refused(json::array({number}), "magnetometers[0].id: must be");
  json typo = a;
  typo["baud_rate"] = 9600;
  refused(json::array({a, typo}), "magnetometers[1].baud_rate: unknown key");
  json zero = a;
  zero["samples_per_pose"] = 0;
  refused(json::array({a, zero}), "magnetometers[1].samples_per_pose: must be ≥ 1, got 0");
  json backoff = a;
  backoff["retry_backoff_ms"] = 900;
  backoff["retry_backoff_max_ms"] = 100;
  refused(json::array({backoff}), "magnetometers[0].retry_backoff_max_ms: must be ≥");
  refused(json::array(), "magnetometers: must be a list of 1 to 16 sensors");
  refused(a, "magnetometers: must be a list");
  refused(json::array({"a"}), "magnetometers[0]: must be an object");
  json both = j;
  both["magnetometer"] = a;
  EXPECT_NE(error_of(both).find("not both"), std::string::npos) << error_of(both);
}
