#include "daemon/job_spec.hpp"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <tuple>

#include "calib/attitude.hpp"
#include "calib/pose_order.hpp"
#include "calib/pose_planner.hpp"
#include "calib/pose_planning.hpp"
#include "daemon/session_time.hpp"
#include "protocol/attitude_json.hpp"
#include "protocol/json_reader.hpp"

#include <cmath>

namespace magrig::daemon {
namespace {

Result<std::vector<Attitude>, std::string> attitude_list(const nlohmann::json& a,
                                                         const std::string& where) {
  if (!a.is_array()) return where + ": must be a list of attitudes";
  std::vector<Attitude> out;
  for (size_t i = 0; i < a.size(); ++i) {
    auto t = protocol::parse_attitude(a[i], where + "[" + std::to_string(i) + "]");
    if (!t) return t.error();
    out.push_back(*t);
  }
  return out;
}

// {"plan": {"count": N, "criterion": "d", "model": "ellipsoid", "seed": S}}: optimal attitudes
// within the table's axis limits for the site's field (calib/pose_planner).
constexpr int kMaxPlannedPoses = 100;  // a vector plan of 100 takes about 3 s (on a worker)
Result<std::vector<Attitude>, std::string> planned(const nlohmann::json& v,
                                                   const std::string& where,
                                                   const config::DaemonConfig& config,
                                                   std::string* name) {
  const std::string at = where + ".plan";
  for (auto it = v.begin(); it != v.end(); ++it)
    if (it.key() != "plan") return where + "." + it.key() + ": unknown key beside \"plan\"";
  const auto& p = v["plan"];
  if (!p.is_object()) return at + ": must be an object such as {\"count\": 18}";
  PlanRequest req = rig_plan_request(config);
  for (auto it = p.begin(); it != p.end(); ++it) {
    const std::string key = it.key();
    const auto& x = it.value();
    if (key == "count") {
      const bool ok = (x.is_number_unsigned() && x.get<std::uint64_t>() >= 1 &&
                       x.get<std::uint64_t>() <= kMaxPlannedPoses) ||
                      (x.is_number_integer() && x.get<std::int64_t>() >= 1 &&
                       x.get<std::int64_t>() <= kMaxPlannedPoses);
      if (!ok)
        return at + ".count: must be a whole number up to " + std::to_string(kMaxPlannedPoses) +
               ", got " + x.dump();
      req.count = x.get<int>();
    } else if (key == "criterion") {
      const auto c = x.is_string() ? parse_plan_criterion(x.get<std::string>()) : std::nullopt;
      if (!c) return at + ".criterion: one of \"d\", \"a\", \"offset\", got " + x.dump();
      req.criterion = *c;
    } else if (key == "model") {
      const auto m = x.is_string() ? parse_method(x.get<std::string>()) : std::nullopt;
      if (!m || (*m != Method::ellipsoid && *m != Method::vector))
        return at + ".model: \"ellipsoid\" or \"vector\", got " + x.dump();
      req.model = *m;
    } else if (key == "seed") {
      if (!x.is_number_unsigned()) return at + ".seed: a whole number ≥ 0, got " + x.dump();
      req.seed = x.get<std::uint64_t>();
    } else {
      return at + "." + key + ": unknown key (count, criterion, model, seed)";
    }
  }
  if (!p.contains("count")) return at + ".count: required";
  auto plan = plan_attitudes(req);
  if (!plan) return at + ": " + plan.error().message;
  auto out = plan->attitudes;
  keep_yaw_within(out, req.reach.yaw);
  if (name)
    *name = "planned " + std::to_string(req.count) + " (" + std::string(to_string(req.criterion)) +
            ", " + std::string(to_string(req.model)) + ")";
  return out;
}

Result<std::vector<Attitude>, std::string> resolve(const nlohmann::json& v,
                                                   const std::string& where,
                                                   const Schedules& schedules,
                                                   const config::DaemonConfig& config,
                                                   std::string* name) {
  if (v.is_string()) {
    const auto it = schedules.find(v.get<std::string>());
    if (it == schedules.end()) {
      std::string known;
      for (const auto& [n, _] : schedules) known += (known.empty() ? "" : ", ") + n;
      return where + ": no schedule named \"" + v.get<std::string>() +
             "\" (known: " + (known.empty() ? "none" : known) + ")";
    }
    if (name) *name = it->first;
    return it->second;
  }
  if (v.is_object() && v.contains("plan")) return planned(v, where, config, name);
  if (v.is_object()) {
    // Range-checked as the 64-bit number it is: 4294967305 must not become 9.
    const auto& n = v.contains("count") ? v["count"] : nlohmann::json();
    const bool in_range =
        n.is_number_unsigned()  ? n.get<std::uint64_t>() >= 1 && n.get<std::uint64_t>() <= 1000
        : n.is_number_integer() ? n.get<std::int64_t>() >= 1 && n.get<std::int64_t>() <= 1000
                                : false;
    if (!in_range) return where + ".count: must be a whole number 1–1000, got " + n.dump();
    const std::uint64_t seed =
        v.contains("seed") && v["seed"].is_number_unsigned() ? v["seed"].get<std::uint64_t>() : 1;
    const auto& axes = config.turntable.rig().axes;
    AttitudeLimits limits{std::min(std::abs(axes[1].min_deg), std::abs(axes[1].max_deg)),
                          std::min(std::abs(axes[2].min_deg), std::abs(axes[2].max_deg))};
    // Planned for the site's field direction: how well attitudes fix the offset depends on it
    // (at −60° inclination a set planned for +57.4° gives 5–6× worse offsets).
    auto a = spread_attitudes(
        v["count"].get<int>(), limits,
        field_vector_lab(1, config.site_inclination_deg, config.site_declination_deg), seed);
    keep_yaw_within(a, {axes[0].min_deg, axes[0].max_deg});
    if (name) *name = "generated " + std::to_string(v["count"].get<int>());
    return a;
  }
  if (name) *name = "explicit";
  return attitude_list(v, where);
}

}  // namespace

bool spec_is_slow(const nlohmann::json& spec) {
  if (!spec.is_object()) return false;
  if (spec.contains("stop_when")) return true;
  for (const char* key : {"schedule", "validation"}) {
    const auto it = spec.find(key);
    if (it == spec.end() || !it->is_object()) continue;
    if (it->contains("plan")) return true;
    const auto count = it->find("count");
    if (count != it->end() && count->is_number() && count->get<double>() > 100) return true;
  }
  return false;
}

int adaptive_start_poses(Method method) {
  // Ellipsoid: 9 parameters and 6 degrees of freedom for the noise; vector: 14 parameters from
  // three residuals a pose, 10 to spare.
  return method == Method::vector ? 8 : 15;
}

Result<Schedules, std::string> load_schedules(const std::string& dir) {
  Schedules out;
  std::map<std::string, std::string> file_of;  // name → the file that defined it
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec))
    return "schedules_dir " + dir + ": " +
           (std::filesystem::exists(dir, ec) ? "not a directory" : "no such directory");
  std::vector<std::filesystem::path> files;
  for (const auto& entry : std::filesystem::directory_iterator(dir, ec))
    if (entry.path().extension() == ".json") files.push_back(entry.path());
  if (ec) return "schedules_dir " + dir + ": " + ec.message();
  std::sort(files.begin(), files.end());  // the same order, and so the same errors, every time
  for (const auto& path : files) {
    auto j = protocol::read_json_file(path.string());
    if (!j) return j.error();
    if (!j->is_object() || !j->contains("name") || !(*j)["name"].is_string() ||
        !j->contains("attitudes"))
      return path.string() + ": needs \"name\" and \"attitudes\"";
    auto a = attitude_list((*j)["attitudes"], path.filename().string() + ": attitudes");
    if (!a) return a.error();
    const std::string name = (*j)["name"].get<std::string>();
    if (auto seen = file_of.find(name); seen != file_of.end())
      return path.string() + ": schedule \"" + name + "\" is already defined by " + seen->second;
    file_of[name] = path.string();
    out[name] = *a;
  }
  return out;
}

nlohmann::json JobSpec::to_json() const {
  nlohmann::json j;
  j["schedule_name"] = schedule_name;
  j["schedule"] = nlohmann::json::array();
  for (const auto& a : attitudes) j["schedule"].push_back(protocol::attitude_json(a));
  j["sessions"] = nlohmann::json::array();
  for (auto s : sessions) j["sessions"].push_back(std::string(to_string(s)));
  j["validation"] = nlohmann::json::array();
  for (const auto& a : validation) j["validation"].push_back(protocol::attitude_json(a));
  j["samples_per_pose"] = samples_per_pose;
  j["discard_per_pose"] = discard_per_pose;
  for (const auto& [id, r] : sensors) {
    j["sensors"][id] = {{"samples_per_pose", r.samples_per_pose},
                        {"discard_per_pose", r.discard_per_pose}};
    if (!r.serial.empty()) j["sensors"][id]["serial"] = r.serial;
  }
  j["settle_s"] = settle_s;
  j["method"] = std::string(to_string(method));
  if (reference_field_nT) j["reference_field_nT"] = *reference_field_nT;
  j["operator_steps"] = operator_steps_auto ? "auto" : "wait";
  j["order"] = "as_given";  // the schedule above is in visiting order already
  if (stop_when)
    j["stop_when"] = {{"offset_sd_nT", stop_when->offset_sd_nT},
                      {"max_poses", stop_when->max_poses}};
  if (!operator_name.empty()) j["operator"] = operator_name;
  nlohmann::json sensor = nlohmann::json::object();
  if (!sensor_model.empty()) sensor["model"] = sensor_model;
  if (!sensor_serial.empty()) sensor["serial"] = sensor_serial;
  if (!sensor_notes.empty()) sensor["notes"] = sensor_notes;
  if (!sensor.empty()) j["sensor"] = sensor;
  return j;
}

namespace {

// A serial is looked up across jobs (HISTORY): bounded, and no control characters.
std::string serial_problem(const std::string& serial) {
  if (serial.size() > 200) return std::to_string(serial.size()) + " characters; at most 200";
  for (const char c : serial)
    if (static_cast<unsigned char>(c) < ' ' || c == 0x7f) return "a control character";
  return "";
}

// spec.samples_per_pose / discard_per_pose (every sensor's) and spec.sensors.ID.* (one sensor's,
// which wins): each configured sensor's readings, the rest from its configuration.
std::optional<std::string> parse_sensor_readings(const nlohmann::json& j, protocol::Reader& r,
                                                 const config::DaemonConfig& config, JobSpec& s) {
  std::optional<int> samples, discard;
  if (r.has("samples_per_pose")) r.integer("samples_per_pose", samples.emplace(), 1, 10000);
  if (r.has("discard_per_pose")) r.integer("discard_per_pose", discard.emplace(), 0, 10000);
  for (const auto& m : config.magnetometers)
    s.sensors[m.id] = {samples.value_or(m.samples_per_pose), discard.value_or(m.discard_per_pose),
                       ""};
  if (auto list = r.object("sensors")) {
    for (const auto& [id, _] : j["sensors"].items()) {
      list->known(id);
      const auto it = s.sensors.find(id);
      if (it == s.sensors.end()) {
        std::string ids;
        for (const auto& m : config.magnetometers) ids += (ids.empty() ? "" : ", ") + m.id;
        return "spec.sensors." + id + ": no such sensor (configured: " + ids + ")";
      }
      auto one = list->object(id);
      if (!one) return list->finish();
      one->integer("samples_per_pose", it->second.samples_per_pose, 1, 10000);
      one->integer("discard_per_pose", it->second.discard_per_pose, 0, 10000);
      one->text("serial", it->second.serial);
      if (auto e = one->finish()) return e;
      if (auto why = serial_problem(it->second.serial); !why.empty())
        return "spec.sensors." + id + ".serial: " + why;
    }
    if (auto e = list->finish()) return e;
  }
  if (!config.magnetometers.empty()) {
    const auto& first = s.sensors.at(config.magnetometers.front().id);
    s.samples_per_pose = first.samples_per_pose;
    s.discard_per_pose = first.discard_per_pose;
  }
  return std::nullopt;
}

}  // namespace

Result<JobSpec, std::string> parse_job_spec(const nlohmann::json& j, const Schedules& schedules,
                                            const config::DaemonConfig& config) {
  if (!j.is_object()) return std::string("spec: must be an object");
  JobSpec s;
  protocol::Reader r(j, "spec");
  r.known("schedule");
  r.known("validation");
  r.known("sessions");
  r.known("schedule_name");
  if (auto e = parse_sensor_readings(j, r, config, s)) return *e;
  r.number("settle_s", s.settle_s, 0, 600);
  std::string method = "ellipsoid";
  r.choice("method", method, {"paper", "sphere", "diagonal", "ellipsoid", "vector", "auto"});
  s.method = *parse_method(method);
  std::string steps = "wait";
  r.choice("operator_steps", steps, {"wait", "auto"});
  s.operator_steps_auto = steps == "auto";
  double ref = 0;
  r.number("reference_field_nT", ref, 1000, 100000);
  if (r.has("reference_field_nT")) s.reference_field_nT = ref;
  std::string order;  // empty: the schedule's form decides
  if (r.has("order")) r.choice("order", order, {"fastest", "as_given"});
  if (auto stop = r.object("stop_when")) {
    JobSpec::StopWhen w;
    stop->number("offset_sd_nT", w.offset_sd_nT, 1e-6, 1e5);
    stop->integer("max_poses", w.max_poses, 1, kMaxAdaptivePoses);
    if (!stop->has("offset_sd_nT"))
      stop->fail("offset_sd_nT", "required: the offset sd (nT, every axis) at which to stop");
    if (auto e = stop->finish()) return *e;
    s.stop_when = w;
  }
  r.text("operator", s.operator_name);
  if (auto sensor = r.object("sensor")) {
    sensor->text("model", s.sensor_model);
    sensor->text("serial", s.sensor_serial);
    sensor->text("notes", s.sensor_notes);
    if (auto e = sensor->finish()) return *e;
    if (!s.sensor_serial.empty() && !config.magnetometers.empty()) {
      auto& first = s.sensors.at(config.magnetometers.front().id);
      if (!first.serial.empty() && first.serial != s.sensor_serial)
        return "spec.sensor.serial '" + s.sensor_serial + "' and spec.sensors." +
               config.magnetometers.front().id + ".serial '" + first.serial +
               "' name two units for one sensor";
      if (auto why = serial_problem(s.sensor_serial); !why.empty())
        return "spec.sensor.serial: " + why;
      first.serial = s.sensor_serial;
    }
  }
  if (auto e = r.finish()) return *e;
  // Words for people, bounded: a report is not a place for a megabyte of notes.
  for (auto [key, text, max] : {std::tuple{"spec.operator", &s.operator_name, 200u},
                                std::tuple{"spec.sensor.model", &s.sensor_model, 200u},
                                std::tuple{"spec.sensor.serial", &s.sensor_serial, 200u},
                                std::tuple{"spec.sensor.notes", &s.sensor_notes, 4000u}})
    if (text->size() > max)
      return std::string(key) + ": " + std::to_string(text->size()) + " characters; at most " +
             std::to_string(max);
  if (s.stop_when && s.method != Method::ellipsoid && s.method != Method::vector)
    return "spec.stop_when: adaptive sessions choose poses for the ellipsoid or vector model, "
           "not " +
           method;
  if (!j.contains("schedule") && !s.stop_when)
    return std::string(
        "spec.schedule: required (a schedule name, a list of attitudes, or {\"count\": N})");
  // Counted before anything is parsed: the cost of a spec is bounded whatever it holds.
  std::size_t listed = 0;
  for (const char* key : {"schedule", "validation"})
    if (j.contains(key) && j[key].is_array()) listed += j[key].size();
  if (listed > static_cast<std::size_t>(config.limits.max_attitudes_per_job))
    return "spec: " + std::to_string(listed) + " attitudes; at most " +
           std::to_string(config.limits.max_attitudes_per_job) +
           " per job (limits.max_attitudes_per_job)";
  // An adaptive session without a schedule starts from a small plan that determines the model
  // with a few degrees of freedom to spare for the noise.
  const nlohmann::json schedule =
      j.contains("schedule") ? j["schedule"]
                             : nlohmann::json{{"plan",
                                               {{"count", adaptive_start_poses(s.method)},
                                                {"model", std::string(to_string(s.method))}}}};
  auto a = resolve(schedule, "spec.schedule", schedules, config, &s.schedule_name);
  if (!a) return a.error();
  s.attitudes = *a;
  // Visiting order: least travel, unless the spec keeps its own (an explicit list keeps it by
  // default: a script that lists attitudes may count on pose k being its k-th).
  if (order.empty() ? s.schedule_name != "explicit" : order == "fastest") {
    const auto o = order_attitudes(s.attitudes, rig_motion(config));
    std::vector<Attitude> visiting;
    for (int i : o.order) visiting.push_back(s.attitudes[static_cast<size_t>(i)]);
    s.attitudes = std::move(visiting);
  }
  if (s.stop_when && s.stop_when->max_poses < static_cast<int>(s.attitudes.size()))
    return "spec.stop_when.max_poses: " + std::to_string(s.stop_when->max_poses) +
           ", fewer than the " + std::to_string(s.attitudes.size()) + " poses of the start";
  if (j.contains("validation")) {
    auto v = resolve(j["validation"], "spec.validation", schedules, config, nullptr);
    if (!v) return v.error();
    s.validation = *v;
  }
  // Counted again once generated, planned and named schedules are expanded: the count above
  // bounds parsing, this one the job ({"count": 1000} with 9 001 listed was 10 001).
  const std::size_t poses =
      std::max<std::size_t>(s.attitudes.size(), s.stop_when ? s.stop_when->max_poses : 0);
  if (poses + s.validation.size() > static_cast<std::size_t>(config.limits.max_attitudes_per_job))
    return "spec: " + std::to_string(poses + s.validation.size()) + " attitudes (" +
           std::to_string(poses) + " in the schedule, " + std::to_string(s.validation.size()) +
           " in the validation) once expanded; at most " +
           std::to_string(config.limits.max_attitudes_per_job) +
           " per job (limits.max_attitudes_per_job)";
  if (j.contains("sessions")) {
    const auto& ss = j["sessions"];
    if (!ss.is_array() || ss.empty() || ss.size() > 2)
      return std::string("spec.sessions: must list without_iron, with_iron or both");
    s.sessions.clear();
    for (const auto& e : ss) {
      auto k = e.is_string() ? parse_session(e.get<std::string>()) : std::nullopt;
      if (!k) return "spec.sessions: " + e.dump() + " is neither without_iron nor with_iron";
      if (std::find(s.sessions.begin(), s.sessions.end(), *k) != s.sessions.end())
        return "spec.sessions: " + e.dump() + " twice";
      s.sessions.push_back(*k);
    }
    std::sort(s.sessions.begin(), s.sessions.end());  // without iron first: it is the reference
  }
  auto check = [&](const std::vector<Attitude>& list,
                   const std::string& where) -> std::optional<std::string> {
    for (size_t i = 0; i < list.size(); ++i) {
      const double v[3] = {list[i].yaw_deg, list[i].pitch_deg, list[i].roll_deg};
      for (int n = 0; n < 3; ++n) {
        const auto& l = config.turntable.rig().axes[static_cast<size_t>(n)];
        if (v[n] < l.min_deg || v[n] > l.max_deg) {
          char buf[160];
          std::snprintf(buf, sizeof buf,
                        "%s[%zu]: %s %.2f° is beyond the turntable's limits [%.1f, %.1f]°",
                        where.c_str(), i, drivers::kAxisNames[static_cast<size_t>(n)], v[n],
                        l.min_deg, l.max_deg);
          return std::string(buf);
        }
      }
    }
    return std::nullopt;
  };
  if (auto e = check(s.attitudes, "spec.schedule")) return *e;
  if (auto e = check(s.validation, "spec.validation")) return *e;
  const int needed = min_poses(s.method);
  if (static_cast<int>(s.attitudes.size()) < needed)
    return "spec.schedule: " + std::to_string(s.attitudes.size()) + " poses; the " + method +
           " method needs at least " + std::to_string(needed);
  return s;
}

}  // namespace magrig::daemon
