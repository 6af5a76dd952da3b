#include "protocol/messages.hpp"

#include <cmath>
#include <cstdio>

#include "protocol/fit_json.hpp"

namespace magrig::protocol {

nlohmann::json pose_json(const PoseEntry& p) {
  nlohmann::json j{{"sensor", p.sensor},
                   {"session", p.session},
                   {"phase", to_string(p.phase)},
                   {"pose", p.pose},
                   {"attitude_deg", attitude_json(p.attitude)},
                   {"field_nT", vec_json(p.field_nT)},
                   {"total_nT", p.field_nT.norm()},
                   {"spread_nT", p.spread_nT},
                   {"samples", p.samples},
                   {"rejected", p.rejected}};
  if (!p.flags.empty()) j["flags"] = {p.flags};
  return j;
}

std::string pose_csv_row(const PoseEntry& p) {
  char line[256];
  std::snprintf(line, sizeof line, "%s,%s,%d,%.4f,%.4f,%.4f,%.3f,%.3f,%.3f,%d,%.3f,%s\n",
                p.session.c_str(), std::string(to_string(p.phase)).c_str(), p.pose,
                p.attitude.yaw_deg, p.attitude.pitch_deg, p.attitude.roll_deg, p.field_nT.x(),
                p.field_nT.y(), p.field_nT.z(), p.samples, p.spread_nT, p.sensor.c_str());
  return line;
}

nlohmann::json poses_page_json(long job, long offset, std::size_t total,
                               const std::vector<PoseEntry>& page) {
  auto poses = nlohmann::json::array();
  for (const auto& p : page) poses.push_back(pose_json(p));
  return {{"job", job}, {"offset", offset}, {"total", total}, {"poses", std::move(poses)}};
}

nlohmann::json poses_export_json(long job, const std::vector<PoseEntry>& poses) {
  std::string csv = std::string(kPosesCsvHeader) + "\n";
  for (const auto& p : poses) csv += pose_csv_row(p);
  return {{"job", job}, {"csv", std::move(csv)}};
}

nlohmann::json reading_json(const ReadingEntry& r) {
  return {{"sensor", r.sensor},
          {"session", r.session},
          {"phase", to_string(r.phase)},
          {"pose", r.pose},
          {"t_s", r.t_s},
          {"attitude_deg", attitude_json(r.attitude)},
          {"field_nT", vec_json(r.field_nT)},
          {"rejected", r.rejected}};
}

std::string reading_csv_row(const ReadingEntry& r) {
  char line[256];
  std::snprintf(line, sizeof line, "%s,%s,%d,%.6f,%.4f,%.4f,%.4f,%.3f,%.3f,%.3f,%d,%s\n",
                r.session.c_str(), std::string(to_string(r.phase)).c_str(), r.pose, r.t_s,
                r.attitude.yaw_deg, r.attitude.pitch_deg, r.attitude.roll_deg, r.field_nT.x(),
                r.field_nT.y(), r.field_nT.z(), r.rejected ? 1 : 0, r.sensor.c_str());
  return line;
}

nlohmann::json readings_page_json(const ReadingsPage& p) {
  nlohmann::json j{{"job", p.job},     {"raw", true},
                   {"total", p.total}, {"count", p.readings.size()},
                   {"next", p.next},   {"more", p.more}};
  if (p.json) {
    auto list = nlohmann::json::array();
    for (const auto& r : p.readings) list.push_back(reading_json(r));
    j["readings"] = std::move(list);
  } else {
    std::string csv = p.csv_header ? std::string(kReadingsCsvHeader) + "\n" : std::string();
    for (const auto& r : p.readings) csv += reading_csv_row(r);
    j["csv"] = std::move(csv);
  }
  return j;
}

namespace {

void add_sensor_result(nlohmann::json& j, const SensorResult& r) {
  if (!r.serial.empty()) {
    j["serial"] = r.serial;
    j["serial_source"] = r.serial_source;
  }
  for (const auto& [session, cal] : r.sessions) j["sessions"][session] = to_json(cal);
  for (const auto& [session, f] : r.fit_errors)
    j["fit_errors"][session] = {{"code", f.code}, {"message", f.message}};
  if (r.comparison) {
    j["comparison"] = to_json(*r.comparison);
    if (!r.comparison_warnings.empty()) {
      auto warnings = nlohmann::json::array();
      for (const auto& w : r.comparison_warnings)
        warnings.push_back({{"code", w.code}, {"message", w.message}});
      j["comparison"]["warnings"] = warnings;
    }
  }
}

}  // namespace

nlohmann::json result_json(const JobResult& r) {
  nlohmann::json j = nlohmann::json::object();
  add_sensor_result(j, r);
  for (const auto& [session, a] : r.adaptive) j["adaptive"][session] = a;
  for (const auto& [session, t] : r.session_time_s) j["session_time_s"][session] = t;
  for (const auto& [id, s] : r.sensors) {
    nlohmann::json one = nlohmann::json::object();
    add_sensor_result(one, s);
    if (!s.failed.empty()) one["failed"] = s.failed;
    j["sensors"][id] = std::move(one);
  }
  // Every sensor's serial by id, the one sensor's too: what HISTORY looks a unit up by.
  for (const auto& [id, s] : r.serials) j["serials"][id] = s;
  return j;
}

std::vector<StoredSensorResult> sensor_results(const nlohmann::json& result,
                                               const std::string& lone_sensor) {
  std::vector<StoredSensorResult> out;
  if (!result.is_object()) return out;
  auto serial_of = [&](const std::string& id) -> std::string {
    const auto s = result.find("serials");
    if (s == result.end() || !s->is_object()) return "";
    const auto it = s->find(id);
    return it != s->end() && it->is_string() ? it->get<std::string>() : "";
  };
  const auto sensors = result.find("sensors");
  if (sensors != result.end() && sensors->is_object() && !sensors->empty()) {
    for (auto it = sensors->begin(); it != sensors->end(); ++it)
      if (it->is_object()) out.push_back({it.key(), &*it, serial_of(it.key())});
    return out;
  }
  // One sensor: its id is the one `serials` names, if any.
  std::string id = lone_sensor;
  if (const auto s = result.find("serials"); s != result.end() && s->is_object() && s->size() == 1)
    id = s->begin().key();
  out.push_back({id, &result, serial_of(id)});
  return out;
}

nlohmann::json job_json(const JobEntry& e) {
  nlohmann::json j{{"job", e.job},
                   {"state", to_string(e.state)},
                   {"created", e.created},
                   {"updated", e.updated},
                   {"spec", e.spec},
                   {"num_poses", e.num_poses},
                   {"samples_stored", e.samples_stored}};
  if (!e.reason.empty()) j["reason"] = e.reason;
  if (!e.result.empty()) j["result"] = nlohmann::json::parse(e.result);
  if (e.poses) {
    auto poses = nlohmann::json::array();
    for (const auto& p : *e.poses) poses.push_back(pose_json(p));
    j["poses"] = std::move(poses);
  }
  return j;
}

nlohmann::json progress_json(const ProgressEntry& p) {
  nlohmann::json j{{"state", p.state ? to_string(*p.state) : "idle"}};
  if (!p.reason.empty()) j["reason"] = p.reason;
  if (!p.session.empty()) j["session"] = p.session;
  if (p.phase) j["phase"] = to_string(*p.phase);
  if (p.num_poses) {
    j["pose"] = p.pose;
    j["num_poses"] = p.num_poses;
  }
  if (!p.prompt.empty()) j["prompt"] = p.prompt;
  if (p.elapsed_s) {
    j["elapsed_s"] = *p.elapsed_s;
    j["poses_done"] = p.poses_done;
    j["poses_total"] = p.poses_total;
    if (p.remaining_s) j["remaining_s"] = *p.remaining_s;
  }
  return j;
}

nlohmann::json status_json(const StatusEntry& s) {
  const auto& t = s.rig.turntable;
  nlohmann::json table{
      {"connected", t.connected}, {"driver", t.driver}, {"faults", t.faults}, {"estop", t.estop}};
  if (!t.error.empty()) table["error"] = t.error;
  if (t.attitude) table["attitude_deg"] = attitude_json(*t.attitude);
  // `magnetometer`: the first sensor, as it always was; `magnetometers`: every sensor.
  nlohmann::json mags = nlohmann::json::array();
  for (const auto& m : s.rig.magnetometers) {
    nlohmann::json one{{"id", m.id}, {"connected", m.connected}, {"driver", m.driver}};
    if (!m.error.empty()) one["error"] = m.error;
    mags.push_back(std::move(one));
  }
  nlohmann::json mag = mags.empty() ? nlohmann::json::object() : mags.front();
  mag.erase("id");
  nlohmann::json current = progress_json(s.rig.current);
  if (s.rig.job) current["job"] = s.rig.job;
  return {{"turntable", table},
          {"magnetometer", mag},
          {"magnetometers", mags},
          {"current", current},
          {"queued", s.rig.queued},
          {"daemon",
           {{"pid", s.pid},
            {"uptime_s", s.uptime_s},
            {"clients", s.clients},
            {"fits", s.fits},
            {"plans", s.plans},
            {"requests", s.requests}}},
          {"store", {{"path", s.store_path}, {"read_only", s.store_read_only}}},
          {"replication", s.replication}};
}

nlohmann::json event(std::string_view kind, double time_s, nlohmann::json fields) {
  if (!fields.is_object()) fields = nlohmann::json::object();
  fields["class"] = "EVENT";
  fields["event"] = kind;
  fields["time"] = time_s;
  return fields;
}

}  // namespace magrig::protocol
