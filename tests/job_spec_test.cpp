// Generated schedules are planned for the site's field direction (site.inclination_deg,
// site.declination_deg), not the seed laboratory's: at a site with −60° inclination, the set
// planned for it determines the offset better than the same count planned for +57.4°.
#include "daemon/job_spec.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <tuple>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/pose_order.hpp"
#include "calib/pose_planning.hpp"
#include "config/daemon_config.hpp"
#include "daemon/plan_request.hpp"

using namespace magrig;

namespace {
config::DaemonConfig config_with(const nlohmann::json& site) {
  nlohmann::json j = {{"turntable", {{"port", 1}}},
                      {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}}};
  if (!site.is_null()) j["site"] = site;
  auto c = config::parse_daemon_config(j);
  EXPECT_TRUE(c) << c.error();
  return *c;
}

double worst_offset_sd(const std::vector<Attitude>& attitudes, const Vec3& field) {
  PoseSetTruth truth{field, Mat3::Identity(), Vec3::Zero(), 1.0, 4};
  auto p = predict_uncertainty(attitudes, truth, Method::ellipsoid, field.norm());
  EXPECT_TRUE(p) << p.error().message;
  return p ? p->offset_nT.maxCoeff() : 0;
}
}  // namespace

TEST(JobSpec, GeneratedSchedulesArePlannedForTheSitesField) {
  const nlohmann::json spec = {{"schedule", {{"count", 12}}}};
  const auto at_site = config_with({{"inclination_deg", -60}, {"declination_deg", 20}});
  const auto seed_lab = config_with(nullptr);
  auto planned = daemon::parse_job_spec(spec, {}, at_site);
  auto default_planned = daemon::parse_job_spec(spec, {}, seed_lab);
  ASSERT_TRUE(planned) << planned.error();
  ASSERT_TRUE(default_planned) << default_planned.error();
  const Vec3 field = field_vector_lab(50000, -60, 20);
  const double site_sd = worst_offset_sd(planned->attitudes, field);
  const double default_sd = worst_offset_sd(default_planned->attitudes, field);
  std::printf(
      "12 generated poses at inclination -60°: worst offset sd %.2f nT planned for the site, "
      "%.2f nT planned for +57.4° (per nT of reading noise, 4 readings)\n",
      site_sd, default_sd);
  EXPECT_LT(site_sd * 1.5, default_sd);
}

TEST(JobSpec, TheSitesDirectionIsRangeChecked) {
  nlohmann::json j = {{"turntable", {{"port", 1}}},
                      {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
                      {"site", {{"inclination_deg", 95}}}};
  auto c = config::parse_daemon_config(j);
  ASSERT_FALSE(c);
  EXPECT_NE(c.error().find("site.inclination_deg"), std::string::npos) << c.error();
}

// {"plan": {...}}: optimal attitudes within the table's axis limits for the site, in the order of
// least travel at the axes' rates, better determined than the generated set of the same count.
TEST(JobSpec, PlannedSchedulesAreOptimalOrderedAndWithinTheAxes) {
  nlohmann::json j = {{"turntable",
                       {{"port", 1},
                        {"axes",
                         {{{"min_deg", -180}, {"max_deg", 180}},
                          {{"min_deg", -45}, {"max_deg", 30}},
                          {{"min_deg", -20}, {"max_deg", 50}}}}}},
                      {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}},
                      {"site", {{"inclination_deg", 65}, {"declination_deg", 3}}}};
  auto config = config::parse_daemon_config(j);
  ASSERT_TRUE(config) << config.error();
  auto planned = daemon::parse_job_spec(
      {{"schedule", {{"plan", {{"count", 18}, {"criterion", "d"}, {"model", "ellipsoid"}}}}}}, {},
      *config);
  auto generated = daemon::parse_job_spec({{"schedule", {{"count", 18}}}}, {}, *config);
  ASSERT_TRUE(planned) << planned.error();
  ASSERT_TRUE(generated) << generated.error();
  EXPECT_EQ(planned->schedule_name, "planned 18 (d, ellipsoid)");
  ASSERT_EQ(planned->attitudes.size(), 18u);
  for (const auto& a : planned->attitudes) {
    EXPECT_GE(a.yaw_deg, -180);
    EXPECT_LE(a.yaw_deg, 180);
    EXPECT_GE(a.pitch_deg, -45);
    EXPECT_LE(a.pitch_deg, 30);
    EXPECT_GE(a.roll_deg, -20);
    EXPECT_LE(a.roll_deg, 50);
  }
  const Vec3 field = field_vector_lab(50000, 65, 3);
  const double plan_sd = worst_offset_sd(planned->attitudes, field);
  const double generated_sd = worst_offset_sd(generated->attitudes, field);
  std::printf("18 poses within the axes: worst offset sd %.3f nT planned, %.3f nT generated\n",
              plan_sd, generated_sd);
  EXPECT_LT(plan_sd, generated_sd);
  // In the order of least travel: ordering it again finds nothing shorter.
  RigMotion motion;
  for (size_t k = 0; k < 3; ++k)
    motion[k] = {config->turntable.rig().axes[k].rate_deg_per_s,
                 config->turntable.rig().axes[k].acceleration_deg_per_s2, false};
  std::vector<int> given(18);
  for (int i = 0; i < 18; ++i) given[static_cast<size_t>(i)] = i;
  EXPECT_NEAR(travel_s(planned->attitudes, given, motion),
              order_attitudes(planned->attitudes, motion).travel_s, 1e-6);
  // The stored spec is the resolved attitudes: it parses back to the same job.
  auto again = daemon::parse_job_spec(planned->to_json(), {}, *config);
  ASSERT_TRUE(again) << again.error();
  EXPECT_EQ(again->attitudes.size(), 18u);
  EXPECT_EQ(again->attitudes.front().yaw_deg, planned->attitudes.front().yaw_deg);
}

TEST(JobSpec, PlanFormErrorsNameTheKey) {
  const auto config = config_with(nullptr);
  const std::pair<nlohmann::json, const char*> cases[] = {
      {{{"plan", {{"count", 0}}}}, "schedule.plan.count"},
      {{{"plan", {{"count", 101}}}}, "schedule.plan.count"},
      {{{"plan", {{"count", 8}}}}, "at least 9"},
      {{{"plan", {{"criterion", "d"}}}}, "schedule.plan.count: required"},
      {{{"plan", {{"count", 18}, {"criterion", "e"}}}}, "schedule.plan.criterion"},
      {{{"plan", {{"count", 18}, {"model", "paper"}}}}, "schedule.plan.model"},
      {{{"plan", {{"count", 18}, {"order", 1}}}}, "schedule.plan.order: unknown key"},
      {{{"plan", 18}}, "schedule.plan: must be an object"},
      {{{"plan", {{"count", 18}}}, {"count", 3}}, "schedule.count: unknown key"},
  };
  for (const auto& [schedule, expected] : cases) {
    auto spec = daemon::parse_job_spec({{"schedule", schedule}}, {}, config);
    ASSERT_FALSE(spec) << schedule.dump();
    EXPECT_NE(spec.error().find(expected), std::string::npos)
        << schedule.dump() << ": " << spec.error();
  }
}

TEST(JobSpec, SensorAndOperatorAreKeptForTheReportAndBounded) {
  const auto c = config_with(nullptr);
  nlohmann::json spec{{"schedule", {{"count", 12}}},
                      {"operator", "A. Engineer"},
                      {"sensor", {{"model", "HMR2300"}, {"serial", "S/N 0042"}}}};
  auto s = daemon::parse_job_spec(spec, {}, c);
  ASSERT_TRUE(s) << s.error();
  const auto normal = s->to_json();
  EXPECT_EQ(normal["operator"], "A. Engineer");
  EXPECT_EQ(normal["sensor"], (nlohmann::json{{"model", "HMR2300"}, {"serial", "S/N 0042"}}));
  // The stored (normalised) spec reads back the same: the runner parses it again.
  auto again = daemon::parse_job_spec(normal, {}, c);
  ASSERT_TRUE(again) << again.error();
  EXPECT_EQ(again->to_json()["operator"], normal["operator"]);
  EXPECT_EQ(again->to_json()["sensor"], normal["sensor"]);
  EXPECT_FALSE(
      daemon::parse_job_spec({{"schedule", {{"count", 12}}}}, {}, c)->to_json().contains("sensor"));
  struct Case {
    nlohmann::json field;
    std::string expect;
  };
  for (const auto& [field, expect] : std::vector<Case>{
           {{{"sensor", "FVM-400"}}, "spec.sensor: must be an object"},
           {{{"sensor", {{"model", 400}}}}, "spec.sensor.model: must be a string"},
           {{{"sensor", {{"colour", "red"}}}}, "spec.sensor.colour"},
           {{{"operator", std::string(201, 'x')}}, "spec.operator: 201 characters; at most 200"},
           {{{"sensor", {{"notes", std::string(4001, 'n')}}}}, "spec.sensor.notes: 4001"}}) {
    nlohmann::json bad{{"schedule", {{"count", 12}}}};
    bad.update(field);
    auto r = daemon::parse_job_spec(bad, {}, c);
    ASSERT_FALSE(r) << bad.dump().substr(0, 100);
    EXPECT_NE(r.error().find(expect), std::string::npos) << r.error();
  }
}

// spec.order: a named schedule is put in the order of least travel unless the spec keeps its
// own; an explicit list keeps its order unless the spec asks for the fastest. Either way the
// set of attitudes is the same, and the stored spec reads back in the same visiting order.
TEST(JobSpec, NamedSchedulesAreOrderedUnlessAsGivenAndExplicitListsKeptUnlessFastest) {
  const auto c = config_with(nullptr);
  const daemon::Schedules named = {{"paper-18", paper_18_attitudes()}};
  RigMotion motion;
  for (size_t k = 0; k < 3; ++k)
    motion[k] = {c.turntable.rig().axes[k].rate_deg_per_s,
                 c.turntable.rig().axes[k].acceleration_deg_per_s2, false};
  const auto travel = [&](const std::vector<Attitude>& a) {
    std::vector<int> given(a.size());
    for (size_t i = 0; i < a.size(); ++i) given[i] = static_cast<int>(i);
    return travel_s(a, given, motion);
  };
  const auto key = [](std::vector<Attitude> a) {
    std::vector<std::tuple<double, double, double>> k;
    for (const auto& t : a) k.emplace_back(t.yaw_deg, t.pitch_deg, t.roll_deg);
    std::sort(k.begin(), k.end());
    return k;
  };
  auto fastest = daemon::parse_job_spec({{"schedule", "paper-18"}}, named, c);
  auto as_given =
      daemon::parse_job_spec({{"schedule", "paper-18"}, {"order", "as_given"}}, named, c);
  ASSERT_TRUE(fastest) << fastest.error();
  ASSERT_TRUE(as_given) << as_given.error();
  const double t_fast = travel(fastest->attitudes), t_given = travel(as_given->attitudes);
  std::printf("paper-18 on the default axes: %.1f s of moves as given, %.1f s ordered\n", t_given,
              t_fast);
  EXPECT_LT(t_fast, 0.9 * t_given);
  EXPECT_NEAR(t_fast, order_attitudes(paper_18_attitudes(), motion).travel_s, 1e-9);
  EXPECT_EQ(key(fastest->attitudes), key(paper_18_attitudes()));
  EXPECT_NEAR(t_given, travel(paper_18_attitudes()), 1e-9);  // untouched
  // An explicit list: as given by default, ordered on request.
  nlohmann::json list = nlohmann::json::array();
  for (const auto& a : paper_18_attitudes())
    list.push_back({{"yaw_deg", a.yaw_deg}, {"pitch_deg", a.pitch_deg}, {"roll_deg", a.roll_deg}});
  auto explicit_kept = daemon::parse_job_spec({{"schedule", list}}, {}, c);
  auto explicit_fast = daemon::parse_job_spec({{"schedule", list}, {"order", "fastest"}}, {}, c);
  ASSERT_TRUE(explicit_kept && explicit_fast);
  EXPECT_NEAR(travel(explicit_kept->attitudes), t_given, 1e-9);
  EXPECT_NEAR(travel(explicit_fast->attitudes), t_fast, 1e-9);
  // The normalised spec holds the visiting order and says so.
  const auto stored = fastest->to_json();
  EXPECT_EQ(stored["order"], "as_given");
  auto again = daemon::parse_job_spec(stored, {}, c);
  ASSERT_TRUE(again) << again.error();
  EXPECT_NEAR(travel(again->attitudes), t_fast, 1e-9);
  auto bad = daemon::parse_job_spec({{"schedule", "paper-18"}, {"order", "shortest"}}, named, c);
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().find("spec.order"), std::string::npos) << bad.error();
}

// spec.stop_when: an adaptive session; without a schedule it starts from a small plan; its
// errors name the key.
TEST(JobSpec, StopWhenStartsFromASmallPlanAndNamesItsErrors) {
  const auto c = config_with(nullptr);
  auto s = daemon::parse_job_spec({{"stop_when", {{"offset_sd_nT", 2}, {"max_poses", 40}}}}, {}, c);
  ASSERT_TRUE(s) << s.error();
  ASSERT_TRUE(s->stop_when);
  EXPECT_EQ(s->stop_when->offset_sd_nT, 2);
  EXPECT_EQ(s->stop_when->max_poses, 40);
  EXPECT_EQ(static_cast<int>(s->attitudes.size()), daemon::adaptive_start_poses(Method::ellipsoid));
  auto again = daemon::parse_job_spec(s->to_json(), {}, c);
  ASSERT_TRUE(again) << again.error();
  ASSERT_TRUE(again->stop_when);
  EXPECT_EQ(again->stop_when->max_poses, 40);
  EXPECT_EQ(again->attitudes.size(), s->attitudes.size());
  struct Case {
    nlohmann::json spec;
    std::string expect;
  };
  for (const auto& [spec, expect] : std::vector<Case>{
           {{{"stop_when", {{"max_poses", 40}}}}, "spec.stop_when.offset_sd_nT: required"},
           {{{"stop_when", {{"offset_sd_nT", 0}}}}, "spec.stop_when.offset_sd_nT"},
           {{{"stop_when", {{"offset_sd_nT", 1}, {"max_poses", 5000}}}},
            "spec.stop_when.max_poses"},
           {{{"stop_when", {{"offset_sd_nT", 1}, {"max_poses", 10}}}},
            "spec.stop_when.max_poses: 10, fewer than the 15 poses of the start"},
           {{{"stop_when", {{"offset_sd_nT", 1}}}, {"method", "paper"}},
            "spec.stop_when: adaptive sessions choose poses for the ellipsoid or vector model"},
           {{{"stop_when", {{"offset_sd_nT", 1}, {"after", 3}}}}, "spec.stop_when.after"},
           {{{"stop_when", 3}}, "spec.stop_when: must be an object"}}) {
    auto r = daemon::parse_job_spec(spec, {}, c);
    ASSERT_FALSE(r) << spec.dump();
    EXPECT_NE(r.error().find(expect), std::string::npos) << spec.dump() << ": " << r.error();
  }
}

// PLAN's cost is capped at count × restarts 800, named in the refusal (issue 24: one PLAN of 100
// vector poses × 50 restarts held the worker for 45 s); the largest allowed ones are planned.
TEST(PlanRequest, CountTimesRestartsIsCappedAndTheRefusalSaysSo) {
  const auto config = config_with(nullptr);
  const auto refused = daemon::plan_reply(
      {{"class", "PLAN"}, {"count", 100}, {"model", "vector"}, {"restarts", 50}}, config, 10);
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, "bad_request");
  EXPECT_NE(refused.error().message.find("count × restarts is at most 800"), std::string::npos)
      << refused.error().message;
  EXPECT_NE(refused.error().message.find("100 × 50 = 5000"), std::string::npos);
  EXPECT_FALSE(daemon::plan_reply({{"count", 18}, {"restarts", 45}}, config, 10));
  const auto largest = daemon::plan_reply({{"count", 18}, {"restarts", 44}}, config, 10);
  ASSERT_TRUE(largest) << largest.error().message;
  EXPECT_EQ((*largest)["plan"]["attitudes"].size(), 18u);
}

// Which SUBMITs go to the plan worker: those whose expansion plans, or orders many poses.
TEST(JobSpec, SlowSpecsAreThoseThatPlan) {
  using daemon::spec_is_slow;
  EXPECT_FALSE(spec_is_slow({{"schedule", "paper-18"}}));
  EXPECT_FALSE(spec_is_slow({{"schedule", {{"count", 100}}}}));
  EXPECT_FALSE(spec_is_slow({{"schedule", nlohmann::json::array({{{"yaw_deg", 1}}})}}));
  EXPECT_FALSE(spec_is_slow(nlohmann::json::array()));
  EXPECT_TRUE(spec_is_slow({{"schedule", {{"count", 101}}}}));
  EXPECT_TRUE(spec_is_slow({{"schedule", {{"plan", {{"count", 9}}}}}}));
  EXPECT_TRUE(spec_is_slow({{"schedule", "paper-18"}, {"validation", {{"plan", {{"count", 9}}}}}}));
  EXPECT_TRUE(spec_is_slow({{"stop_when", {{"offset_sd_nT", 1}}}}));
}

// An attitude is read in either form (proto_major 2's [yaw, pitch, roll], and the object every
// older spec, schedule file and stored job holds), and written in one: the stored spec a resumed
// job reads back is the same job.
TEST(JobSpec, AttitudesAreReadInBothFormsAndWrittenInOne) {
  const auto config = config_with(nullptr);
  auto spec = nlohmann::json::parse(R"({
      "schedule": [[10, 20, 30], {"yaw_deg": 10, "pitch_deg": 20, "roll_deg": 30}, {"roll_deg": 5}],
      "validation": [[-90, 0, 45.5]]})");
  for (int k = 1; k <= 6; ++k)  // the ellipsoid's nine poses
    spec["schedule"].push_back({50.0 * k, 10.0 * (k % 3) - 10, 15.0 * (k % 4) - 20});
  auto parsed = daemon::parse_job_spec(spec, {}, config);
  ASSERT_TRUE(parsed) << parsed.error();
  ASSERT_EQ(parsed->attitudes.size(), 9u);
  for (const Attitude& a : {parsed->attitudes[0], parsed->attitudes[1]}) {
    EXPECT_EQ(a.yaw_deg, 10);
    EXPECT_EQ(a.pitch_deg, 20);
    EXPECT_EQ(a.roll_deg, 30);
  }
  EXPECT_EQ(parsed->attitudes[2].yaw_deg, 0);  // an absent angle of the object form is 0
  EXPECT_EQ(parsed->attitudes[2].roll_deg, 5);
  const auto stored = parsed->to_json();
  EXPECT_EQ(stored.at("schedule").at(1), nlohmann::json::parse("[10, 20, 30]"));
  EXPECT_EQ(stored.at("validation").at(0), nlohmann::json::parse("[-90, 0, 45.5]"));
  auto again = daemon::parse_job_spec(stored, {}, config);
  ASSERT_TRUE(again) << again.error();
  ASSERT_EQ(again->attitudes.size(), 9u);
  for (size_t k = 0; k < 9; ++k) {
    EXPECT_EQ(again->attitudes[k].yaw_deg, parsed->attitudes[k].yaw_deg);
    EXPECT_EQ(again->attitudes[k].pitch_deg, parsed->attitudes[k].pitch_deg);
    EXPECT_EQ(again->attitudes[k].roll_deg, parsed->attitudes[k].roll_deg);
  }
  // What is wrong is named where it is.
  for (const auto& [bad, where] :
       {std::pair{"[[1, 2]]", "schedule[0]: must be [yaw, pitch, roll]"},
        std::pair{"[[0, 0, 0], [1, \"up\", 3]]", "schedule[1][1]: must be a number"},
        std::pair{"[{\"yaw\": 1}]", "schedule[0].yaw: unknown key"}}) {
    auto r = daemon::parse_job_spec({{"schedule", nlohmann::json::parse(bad)}}, {}, config);
    ASSERT_FALSE(r) << bad;
    EXPECT_NE(r.error().find(where), std::string::npos) << r.error();
  }
}

// Several sensors (issue 26): each sensor's readings a pose resolved at submit — spec.sensors.ID
// over the spec's own over the sensor's configuration — and stored with the spec, so the
// normalised spec parses back to the same; an id that is not configured is refused naming the ids.
TEST(JobSpec, EachSensorsReadingsAreResolvedAtSubmitAndSurviveTheStoredSpec) {
  nlohmann::json j = {
      {"turntable", {{"port", 1}}},
      {"magnetometers",
       {{{"id", "a"}, {"transport", "tcp"}, {"port", 1}, {"samples_per_pose", 12}},
        {{"id", "b"}, {"transport", "tcp"}, {"port", 2}, {"discard_per_pose", 0}}}}};
  auto config = config::parse_daemon_config(j);
  ASSERT_TRUE(config) << config.error();
  const nlohmann::json base = {{"schedule", {{"count", 9}}}};
  auto own = daemon::parse_job_spec(base, {}, *config);
  ASSERT_TRUE(own) << own.error();
  EXPECT_EQ(own->sensors.at("a").samples_per_pose, 12);
  EXPECT_EQ(own->sensors.at("a").discard_per_pose, 3);
  EXPECT_EQ(own->sensors.at("b").samples_per_pose, 20);
  EXPECT_EQ(own->sensors.at("b").discard_per_pose, 0);
  EXPECT_EQ(own->samples_per_pose, 12) << "the first sensor's";

  nlohmann::json spec = base;
  spec["samples_per_pose"] = 5;
  spec["sensors"] = {{"b", {{"samples_per_pose", 7}, {"discard_per_pose", 2}}}};
  auto mixed = daemon::parse_job_spec(spec, {}, *config);
  ASSERT_TRUE(mixed) << mixed.error();
  EXPECT_EQ(mixed->sensors.at("a").samples_per_pose, 5);
  EXPECT_EQ(mixed->sensors.at("b").samples_per_pose, 7);
  EXPECT_EQ(mixed->sensors.at("b").discard_per_pose, 2);
  // The stored (normalised) spec reads back the same, whatever the configuration says later.
  auto again = daemon::parse_job_spec(mixed->to_json(), {}, *config);
  ASSERT_TRUE(again) << again.error();
  for (const char* id : {"a", "b"}) {
    EXPECT_EQ(again->sensors.at(id).samples_per_pose, mixed->sensors.at(id).samples_per_pose);
    EXPECT_EQ(again->sensors.at(id).discard_per_pose, mixed->sensors.at(id).discard_per_pose);
  }

  spec["sensors"] = {{"c", {{"samples_per_pose", 7}}}};
  auto unknown = daemon::parse_job_spec(spec, {}, *config);
  ASSERT_FALSE(unknown);
  EXPECT_NE(unknown.error().find("spec.sensors.c: no such sensor (configured: a, b)"),
            std::string::npos)
      << unknown.error();
  spec["sensors"] = {{"b", {{"samples_per_pose", 0}}}};
  auto zero = daemon::parse_job_spec(spec, {}, *config);
  ASSERT_FALSE(zero);
  EXPECT_NE(zero.error().find("spec.sensors.b.samples_per_pose: must be ≥ 1"), std::string::npos)
      << zero.error();
  spec["sensors"] = {{"b", {{"samples", 3}}}};
  auto typo = daemon::parse_job_spec(spec, {}, *config);
  ASSERT_FALSE(typo);
  EXPECT_NE(typo.error().find("spec.sensors.b.samples: unknown key"), std::string::npos)
      << typo.error();
}
