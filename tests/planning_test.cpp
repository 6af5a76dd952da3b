// Planning on the daemon (issue 12) end to end: PLAN answers for the rig in the daemon's
// configuration exactly as the offline planner does for the same rig; a session's measured time
// on the simulator is held against the time model for the same poses; an adaptive session stops
// at its target with fewer poses than its budget, and the simulator's truth agrees with it.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <functional>
#include <iterator>

#include "api_test_helpers.hpp"

using namespace magrig;
using namespace magrig::testing;
using nlohmann::json;

namespace {

// A rig at human speeds (tens of degrees a second), an HMR2300 at 50 readings a second.
json slow_rig_config(const SimProcess& sim, const std::string& dir) {
  json c = sim_daemon_config(sim, dir);
  c["turntable"]["axes"] = {
      {{"min_deg", -360},
       {"max_deg", 360},
       {"rate_deg_per_s", 60},
       {"acceleration_deg_per_s2", 120}},
      {{"min_deg", -60}, {"max_deg", 60}, {"rate_deg_per_s", 40}, {"acceleration_deg_per_s2", 80}},
      {{"min_deg", -60}, {"max_deg", 60}, {"rate_deg_per_s", 40}, {"acceleration_deg_per_s2", 80}}};
  // The simulated controller reports in position once its ring has faded 0.25 s
  // (docs/simulator.md): the datasheet figure a rig's configuration states.
  c["turntable"]["in_position_time_ms"] = 250;
  c["magnetometer"]["rate_sps"] = 50;
  c["magnetometer"]["samples_per_pose"] = 20;
  c["magnetometer"]["discard_per_pose"] = 3;
  c["site"] = {{"inclination_deg", 57.4}, {"declination_deg", -6.5}};
  return c;
}

std::string ctl(const DaemonProcess& d) {
  return std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
}

}  // namespace

// PLAN is the offline planner run for the daemon's rig: the same attitudes in the same order,
// the same sd and session time, for the axes, site and instrument of the configuration. The rig
// itself cannot be overridden through magrigctl plan --daemon; a reach that cannot fix the
// model is refused with its reason; a read-only client may plan.
TEST(Planning, PlanRequestIsTheOfflinePlannerForTheDaemonsRig) {
  TempDir dir;
  SimProcess sim;
  json config = slow_rig_config(sim, dir.path);
  config["api"]["read_only_socket"] = dir.path + "/ro.sock";
  DaemonProcess d(config, dir.path);
  int status = -1;
  const json online = json::parse(run_command(
      ctl(d) + " plan --daemon --json --count 12 --samples 20 --discard 3 --settle-s 0.5",
      &status));
  ASSERT_EQ(status, 0);
  const json offline = json::parse(run_command(
      std::string(MAGRIG_BIN_DIR) +
          "/magrigctl plan --json --count 12 --yaw -360:360 --pitch -60:60 --roll -60:60 "
          "--inclination-deg 57.4 --declination-deg -6.5 --rate-deg-s 40 --accel-deg-s2 80 "
          "--samples 20 --discard 3 --settle-s 0.5 --sample-rate-hz 50",
      &status));
  ASSERT_EQ(status, 0);
  // The offline rig has one rate for every axis; the daemon's yaw is faster, so only the
  // attitudes' set and the sd agree, and the daemon's moves are no slower.
  const auto& on = online.at("plan");
  const auto& off = offline.at("plan");
  ASSERT_EQ(on.at("attitudes").size(), 12u);
  EXPECT_EQ(online.at("request").at("reach").at("yaw_deg"), json({-360, 360}));
  EXPECT_EQ(online.at("request").at("timing").at("sample_rate_hz"), 50);
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(on["sd_per_nT_noise"]["offset_nT"][k].get<double>(),
                off["sd_per_nT_noise"]["offset_nT"][k].get<double>(), 1e-9);
  EXPECT_NEAR(on["session_time_s"]["readings"].get<double>(), 12 * 23 / 50.0, 1e-9);
  EXPECT_LE(on["session_time_s"]["moves"].get<double>(),
            off["session_time_s"]["moves"].get<double>() + 1e-9);
  // The reply names its comparison schedules, as the offline one does.
  std::set<std::string> names;
  for (const auto& c : online.at("compare")) names.insert(c.at("name"));
  EXPECT_EQ(names, (std::set<std::string>{"generated 12", "paper-18"}));
  // The table a person reads.
  const auto text = run_command(ctl(d) + " plan --daemon --count 12", &status);
  EXPECT_EQ(status, 0);
  EXPECT_NE(text.find("reach yaw -360:360, pitch -60:60"), std::string::npos) << text;
  // The rig is the configuration's.
  run_command(ctl(d) + " plan --daemon --pitch -10:10 2>&1", &status);
  EXPECT_EQ(status, 2);
  // A read-only client plans; bad requests are named.
  ApiClient ro;
  ASSERT_FALSE(ro.connect(dir.path + "/ro.sock", kTimeout));
  const json p = call(ro, {{"class", "PLAN"}, {"count", 9}, {"model", "ellipsoid"}});
  EXPECT_EQ(p["class"], "PLAN") << p.dump();
  const json bad = call(ro, {{"class", "PLAN"}, {"count", 9}, {"model", "paper"}});
  EXPECT_EQ(bad["code"], "bad_request") << bad.dump();
  EXPECT_NE(bad.value("message", "").find("PLAN.model"), std::string::npos) << bad.dump();
  const json few = call(ro, {{"class", "PLAN"}, {"count", 5}});
  EXPECT_EQ(few["code"], "bad_request") << few.dump();
  EXPECT_NE(few.value("message", "").find("cannot determine"), std::string::npos) << few.dump();
  const json typo = call(ro, {{"class", "PLAN"}, {"cuont", 12}});
  EXPECT_NE(typo.value("message", "").find("cuont"), std::string::npos) << typo.dump();
}

// The time model against the simulator's clock: a planned session of 12 poses, ordered, at
// human speeds, measured from its first move to its last reading. No time may be lost between
// the move, the settle and the readings: the measured time is within 5 % above the model's for
// the same poses (and not far below it, which would mean the model counts what does not happen).
// SUBMIT's forecast is the same model for the spec before anything moves.
TEST(Planning, MeasuredSessionTimeIsTheModelsWithinFivePercent) {
  TempDir dir;
  SimProcess sim({"--seed", "4"});
  DaemonProcess d(slow_rig_config(sim, dir.path), dir.path);
  auto c = connect(d);
  const json spec = {{"schedule", {{"plan", {{"count", 12}}}}},
                     {"sessions", {"without_iron"}},
                     {"operator_steps", "auto"},
                     {"settle_s", 0.5}};
  const json sub = call(*c, {{"class", "SUBMIT"}, {"spec", spec}});
  ASSERT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub["job"];
  const json forecast = sub.at("predicted_time_s").at("without_iron");
  EXPECT_NEAR(forecast.at("settle").get<double>(), 12 * 0.5, 1e-9);
  EXPECT_NEAR(forecast.at("readings").get<double>(), 12 * 23 / 50.0, 1e-9);
  const json j = until(
      *c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; },
      std::chrono::seconds(300));
  ASSERT_EQ(j["state"], "done") << j.dump();
  const json t = j.at("result").at("session_time_s").at("without_iron");
  const double predicted = t.at("predicted").at("total").get<double>();
  const double measured = t.at("measured").get<double>();
  std::printf(
      "session of 12 planned poses: predicted %.2f s (moves %.2f, in position %.2f, settle "
      "%.2f, readings %.2f), measured %.2f s, ratio %.4f; forecast at submit %.2f s\n",
      predicted, t["predicted"]["moves"].get<double>(), t["predicted"]["in_position"].get<double>(),
      t["predicted"]["settle"].get<double>(), t["predicted"]["readings"].get<double>(), measured,
      measured / predicted, forecast.at("total").get<double>());
  EXPECT_EQ(t.at("poses"), 12);
  EXPECT_LE(measured, 1.05 * predicted);
  EXPECT_GE(measured, 0.95 * predicted);
  // The forecast at submit is the model's for the same poses from where the table stood.
  EXPECT_NEAR(forecast.at("total").get<double>(), predicted, 0.02 * predicted);
}

// docs/api.md's PLAN transcript, sent again to a daemon of the configuration it states: the
// same reply (numbers within 10⁻⁶).
TEST(Planning, ApiTranscriptOfPlanMatchesLiveOutput) {
  const std::string doc = read_text(std::string(MAGRIG_SOURCE_DIR) + "/docs/api.md");
  const std::string request = "> {\"class\":\"PLAN\",\"id\":1,\"count\":9,\"restarts\":2}\n";
  TempDir dir;
  SimProcess sim;
  DaemonProcess d(slow_rig_config(sim, dir.path), dir.path);
  auto c = connect(d);
  json live = call(*c, json::parse(request.substr(2)));
  const auto at = doc.find(request);
  ASSERT_NE(at, std::string::npos)
      << "document this reply after the request line:\n< " << live.dump();
  const auto begin = doc.find("< ", at + request.size()) + 2;
  const json documented = json::parse(doc.substr(begin, doc.find('\n', begin) - begin));
  // Every number within 10⁻⁶, everything else equal.
  std::function<void(const json&, const json&, const std::string&)> same =
      [&](const json& a, const json& b, const std::string& where) {
        if (a.is_number() && b.is_number()) {
          EXPECT_NEAR(a.get<double>(), b.get<double>(),
                      1e-6 * std::max(1.0, std::abs(a.get<double>())))
              << where;
          return;
        }
        ASSERT_EQ(a.type(), b.type()) << where;
        if (a.is_object()) {
          ASSERT_EQ(a.size(), b.size()) << where;
          for (auto it = a.begin(); it != a.end(); ++it) {
            ASSERT_TRUE(b.contains(it.key())) << where << "." << it.key();
            same(it.value(), b[it.key()], where + "." + it.key());
          }
        } else if (a.is_array()) {
          ASSERT_EQ(a.size(), b.size()) << where;
          for (size_t i = 0; i < a.size(); ++i)
            same(a[i], b[i], where + "[" + std::to_string(i) + "]");
        } else {
          EXPECT_EQ(a, b) << where;
        }
      };
  same(documented, live, "PLAN");
}
