// The API's message builders (protocol/messages.hpp): one encoding of an attitude in every shape
// the daemon sends, input read in both of the forms docs/api.md names, errors that say where.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "protocol/fit_json.hpp"
#include "protocol/messages.hpp"
#include "protocol/phase.hpp"
#include "protocol/plan_json.hpp"

namespace magrig::protocol {
namespace {

using nlohmann::json;

std::string error_of(const json& j) {
  auto r = parse_attitude(j, "spec.schedule[4]");
  return r ? std::string("(parsed)") : r.error();
}

TEST(Messages, AnAttitudeIsReadFromAListOrTheOlderObject) {
  auto list = parse_attitude(json::parse("[30, -45.5, 90]"), "at");
  ASSERT_TRUE(list) << list.error();
  EXPECT_EQ(list->yaw_deg, 30);
  EXPECT_EQ(list->pitch_deg, -45.5);
  EXPECT_EQ(list->roll_deg, 90);

  // The older object: an absent angle is 0, the keys in any order.
  auto object = parse_attitude(json::parse(R"({"roll_deg": 12, "yaw_deg": 200})"), "at");
  ASSERT_TRUE(object) << object.error();
  EXPECT_EQ(object->yaw_deg, 200);
  EXPECT_EQ(object->pitch_deg, 0);
  EXPECT_EQ(object->roll_deg, 12);

  // What is written reads back as the same attitude.
  auto again = parse_attitude(attitude_json(*object), "at");
  ASSERT_TRUE(again) << again.error();
  EXPECT_EQ(again->yaw_deg, 200);
  EXPECT_EQ(again->pitch_deg, 0);
  EXPECT_EQ(again->roll_deg, 12);
}

TEST(Messages, AnAttitudeThatIsNotOneIsRefusedWithWhereAndWhy) {
  EXPECT_EQ(error_of(json::parse("[1, 2]")),
            "spec.schedule[4]: must be [yaw, pitch, roll] in degrees or {yaw_deg, pitch_deg, "
            "roll_deg} (a list of 2)");
  EXPECT_EQ(error_of(json::parse("[1, 2, 3, 4]")).find("(a list of 4)") != std::string::npos, true);
  EXPECT_EQ(error_of(json::parse(R"([1, "2", 3])")), "spec.schedule[4][1]: must be a number");
  EXPECT_EQ(error_of(json::parse("[1, 2, null]")), "spec.schedule[4][2]: must be a number");
  // nlohmann keeps a non-finite double as a number; it is not an angle.
  EXPECT_EQ(error_of(json::array({0.0, std::numeric_limits<double>::infinity(), 0.0})),
            "spec.schedule[4][1]: must be a number");
  EXPECT_EQ(error_of(json::object({{"yaw_deg", std::nan("")}})),
            "spec.schedule[4].yaw_deg: must be a number");
  // The STATUS shape of proto_major 1 is not an input form: its keys have no unit.
  std::string e = error_of(json::parse(R"({"yaw": 10, "pitch": 0, "roll": 0})"));
  EXPECT_EQ(e.rfind("spec.schedule[4].", 0), 0u) << e;
  EXPECT_NE(e.find("unknown key"), std::string::npos) << e;
  EXPECT_EQ(error_of(json("north")),
            "spec.schedule[4]: must be [yaw, pitch, roll] in degrees or {yaw_deg, pitch_deg, "
            "roll_deg}");
  EXPECT_EQ(error_of(json(7)).rfind("spec.schedule[4]: must be", 0), 0u);
}

TEST(Messages, PhasesRoundTripByTheirStoredNames) {
  for (Phase p : kPhases) {
    auto back = parse_phase(to_string(p));
    ASSERT_TRUE(back);
    EXPECT_EQ(*back, p);
  }
  EXPECT_EQ(to_string(Phase::calibration), "calibration");
  EXPECT_EQ(to_string(Phase::validation), "validation");
  EXPECT_FALSE(parse_phase("verification"));
  EXPECT_FALSE(parse_phase("Calibration"));
  EXPECT_FALSE(parse_phase(""));
}

TEST(Messages, AnEventCarriesItsKindTimeAndFieldsAndCannotBeRenamedByThem) {
  json e = event("pose", 1766600000.25, {{"session", "with_iron"}, {"event", "forged"}});
  EXPECT_EQ(e.at("class"), "EVENT");
  EXPECT_EQ(e.at("event"), "pose");
  EXPECT_EQ(e.at("time"), 1766600000.25);
  EXPECT_EQ(e.at("session"), "with_iron");
  EXPECT_EQ(event("alarm", 1, json::array({1, 2})).size(), 3u);  // not an object: no fields
}

TEST(Messages, ProgressSendsOnlyWhatIsKnown) {
  EXPECT_EQ(progress_json({}), json::parse(R"({"state": "idle"})"));

  ProgressEntry p;
  p.state = JobState::running;
  p.session = "without_iron";
  p.phase = Phase::validation;
  p.pose = 3;
  p.num_poses = 8;
  p.elapsed_s = 61.5;
  p.poses_done = 21;
  p.poses_total = 52;
  json j = progress_json(p);
  EXPECT_EQ(j.at("state"), "running");
  EXPECT_EQ(j.at("phase"), "validation");
  EXPECT_EQ(j.at("pose"), 3);
  EXPECT_EQ(j.at("num_poses"), 8);
  EXPECT_EQ(j.at("poses_done"), 21);
  EXPECT_FALSE(j.contains("remaining_s"));  // none before a pace is known: omitted, not null
  EXPECT_FALSE(j.contains("reason"));
  EXPECT_FALSE(j.contains("prompt"));
}

TEST(Messages, PagesOfPosesAndReadingsSayWhereTheyAre) {
  PoseEntry pose;
  pose.session = "without_iron";
  pose.pose = 3;
  pose.attitude = {10, 20, 30};
  pose.field_nT = Vec3(1, 2, 3);
  pose.samples = 8;
  pose.spread_nT = 0.5;
  pose.sensor = "tail";
  json exported = poses_export_json(4, {pose});
  EXPECT_EQ(exported.at("job"), 4);
  EXPECT_EQ(
      exported.at("csv"),
      std::string(kPosesCsvHeader) +
          "\nwithout_iron,calibration,3,10.0000,20.0000,30.0000,1.000,2.000,3.000,8,0.500,tail\n");
  json page = poses_page_json(4, 1000, 1001, {pose});
  EXPECT_EQ(page.at("offset"), 1000);
  EXPECT_EQ(page.at("total"), 1001);
  ASSERT_EQ(page.at("poses").size(), 1u);
  EXPECT_EQ(page.at("poses").at(0).at("pose"), 3);

  ReadingsPage readings;
  readings.job = 4;
  readings.total = 2;
  readings.next = 17;
  readings.readings = {
      ReadingEntry{"with_iron", Phase::validation, 2, 1.5, {1, 2, 3}, Vec3(4, 5, 6), true, "nose"}};
  json first = readings_page_json([&] {
    auto p = readings;
    p.csv_header = true;
    return p;
  }());
  EXPECT_EQ(first.at("csv"), std::string(kReadingsCsvHeader) +
                                 "\nwith_iron,validation,2,1.500000,1.0000,2.0000,3.0000,4.000,"
                                 "5.000,6.000,1,nose\n");
  EXPECT_EQ(first.at("count"), 1);
  EXPECT_EQ(first.at("next"), 17);
  EXPECT_EQ(first.at("raw"), true);
  EXPECT_FALSE(first.contains("readings"));
  // A later page: no header; as JSON: objects and no CSV.
  EXPECT_EQ(readings_page_json(readings).at("csv").get<std::string>().rfind("with_iron,", 0), 0u);
  readings.json = true;
  json objects = readings_page_json(readings);
  EXPECT_FALSE(objects.contains("csv"));
  EXPECT_EQ(objects.at("readings").at(0).at("rejected"), true);
  EXPECT_EQ(objects.at("readings").at(0).at("phase"), "validation");
  EXPECT_EQ(objects.at("readings").at(0).at("sensor"), "nose");
}

// Where a message spells an attitude otherwise than as [yaw, pitch, roll] under a key ending in
// `attitude_deg` (or as an entry of `attitudes`): the paths of what is wrong, none when all hold.
void other_encodings(const json& j, const std::string& at, std::vector<std::string>& wrong) {
  if (j.is_array()) {
    for (std::size_t k = 0; k < j.size(); ++k)
      other_encodings(j[k], at + "[" + std::to_string(k) + "]", wrong);
    return;
  }
  if (!j.is_object()) return;
  for (const char* angle : {"yaw", "pitch", "roll", "yaw_deg", "pitch_deg", "roll_deg"})
    if (j.contains(angle)) wrong.push_back(at + "." + angle);
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& key = it.key();
    bool names_one = key.size() >= 12 && key.compare(key.size() - 12, 12, "attitude_deg") == 0;
    if (names_one || (key == "attitudes" && it->is_array())) {
      std::vector<json> each = names_one ? std::vector<json>{*it} : it->get<std::vector<json>>();
      for (const json& a : each) {
        bool three_numbers = a.is_array() && a.size() == 3;
        for (std::size_t k = 0; three_numbers && k < 3; ++k) three_numbers = a[k].is_number();
        if (!three_numbers) wrong.push_back(at + "." + key + ": " + a.dump());
      }
    }
    other_encodings(*it, at + "." + key, wrong);
  }
}

std::vector<std::string> other_encodings(const json& j, const std::string& at) {
  std::vector<std::string> wrong;
  other_encodings(j, at, wrong);
  return wrong;
}

using ::testing::IsEmpty;

TEST(Messages, EveryShapeSendsAnAttitudeAsOneList) {
  const Attitude att{345, -30, 60};
  const json expected = json::array({345.0, -30.0, 60.0});

  StatusEntry status;
  status.rig.turntable.connected = true;
  status.rig.turntable.driver = "modbus_turntable";
  status.rig.turntable.attitude = att;
  status.rig.current.state = JobState::running;
  json s = status_json(status);
  EXPECT_EQ(s.at("turntable").at("attitude_deg"), expected);
  EXPECT_THAT(other_encodings(s, "STATUS"), IsEmpty());
  status.rig.turntable.attitude.reset();  // never read: omitted
  EXPECT_FALSE(status_json(status).at("turntable").contains("attitude_deg"));

  PoseEntry pose;
  pose.session = "with_iron";
  pose.phase = Phase::validation;
  pose.attitude = att;
  pose.field_nT = Vec3(30000, -2000, 40000);
  pose.flags = "non_stationary";
  json p = pose_json(pose);
  EXPECT_EQ(p.at("attitude_deg"), expected);
  EXPECT_EQ(p.at("phase"), "validation");
  EXPECT_NEAR(p.at("total_nT").get<double>(), pose.field_nT.norm(), 1e-9);
  EXPECT_THAT(other_encodings(p, "pose"), IsEmpty());

  ReadingEntry reading;
  reading.attitude = att;
  json r = reading_json(reading);
  EXPECT_EQ(r.at("attitude_deg"), expected);
  EXPECT_THAT(other_encodings(r, "reading"), IsEmpty());

  SessionComparison table5;
  ValidationRow row;
  row.pose = 0;
  row.attitude = att;
  table5.rows.push_back(row);
  table5.rows.push_back(ValidationRow{});  // a row without an attitude (a CSV without one)
  JobResult result;
  result.comparison = table5;
  json c = result_json(result);
  EXPECT_EQ(c.at("comparison").at("rows").at(0).at("attitude_deg"), expected);
  EXPECT_FALSE(c.at("comparison").at("rows").at(1).contains("attitude_deg"));
  EXPECT_THAT(other_encodings(c, "result"), IsEmpty());

  ScheduleForecast plan;
  plan.name = "plan 2";
  plan.attitudes = {att, Attitude{0, 90, 0}};
  json f = to_json(plan);
  EXPECT_EQ(f.at("attitudes").at(0), expected);
  EXPECT_THAT(other_encodings(f, "PLAN"), IsEmpty());

  ProgressEntry next;
  next.state = JobState::running;
  json adaptive = event("adaptive", 0, {{"next_attitude_deg", attitude_json(att)}});
  EXPECT_THAT(other_encodings(adaptive, "adaptive"), IsEmpty());
  EXPECT_THAT(other_encodings(progress_json(next), "progress"), IsEmpty());

  // The check itself finds the old shapes (it is not a test that cannot fail).
  EXPECT_THAT(other_encodings(json::parse(R"({"attitude_deg": {"yaw": 1}})"), "old"),
              ::testing::ElementsAre(R"(old.attitude_deg: {"yaw":1})", "old.attitude_deg.yaw"));
  EXPECT_THAT(other_encodings(json::parse(R"({"t": [{"yaw": 1, "pitch": 2, "roll": 3}]})"), "old"),
              ::testing::ElementsAre("old.t[0].yaw", "old.t[0].pitch", "old.t[0].roll"));
  EXPECT_THAT(other_encodings(json::parse(R"({"attitudes": [[1, 2]]})"), "old"),
              ::testing::ElementsAre("old.attitudes: [1,2]"));
}

}  // namespace
}  // namespace magrig::protocol
