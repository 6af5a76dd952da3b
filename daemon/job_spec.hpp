#pragma once
// What a job asks for, validated at submit: nothing moves for a spec that cannot run.
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "calib/calibration.hpp"
#include "calib/result.hpp"
#include "config/daemon_config.hpp"

namespace magrig::daemon {

using Schedules = std::map<std::string, std::vector<Attitude>>;

// Named schedules from the *.json files of a directory: {"name": ..., "attitudes": [{"yaw_deg":
// ..., "pitch_deg": ..., "roll_deg": ...}, ...]}.
Result<Schedules, std::string> load_schedules(const std::string& dir);

struct JobSpec {
  std::string schedule_name;  // for people; "explicit" or "generated N" when not named
  std::vector<Attitude> attitudes;
  std::vector<SessionKind> sessions = {SessionKind::without_iron, SessionKind::with_iron};
  std::vector<Attitude> validation;
  // The first configured sensor's readings a pose (its own, or spec.samples_per_pose /
  // spec.discard_per_pose, which set every sensor's); each sensor's in `sensors`.
  int samples_per_pose = 20;
  int discard_per_pose = 3;
  // Every configured sensor's, by id, resolved at submit: spec.sensors.ID.samples_per_pose /
  // discard_per_pose, else the spec's for all, else the sensor's configuration. Stored with the
  // spec, so a resumed job reads as it began whatever the configuration says by then.
  struct SensorReadings {
    int samples_per_pose = 20;
    int discard_per_pose = 3;
    // spec.sensors.ID.serial (the first sensor's also spec.sensor.serial): which unit the job
    // is for. An instrument that says its own serial must say this one, or the job fails before
    // anything moves; one that cannot is known by it.
    std::string serial;
  };
  std::map<std::string, SensorReadings> sensors;
  // One sensor's: its entry in `sensors`, else the spec's for all (a spec stored before it had
  // `sensors`, or a sensor added to the configuration since).
  SensorReadings readings_of(const std::string& sensor) const {
    const auto it = sensors.find(sensor);
    return it != sensors.end() ? it->second
                               : SensorReadings{samples_per_pose, discard_per_pose, ""};
  }
  double settle_s = 0.5;
  Method method = Method::ellipsoid;
  std::optional<double> reference_field_nT;
  // spec.operator_steps: "wait" (a person confirms each step) or "auto" (a script or fixture
  // mounts the block: the prompt is still sent as an event, and the job goes on at once).
  bool operator_steps_auto = false;
  // For the report and the exports: who ran the job and on what (spec.operator; spec.sensor
  // {model, serial, notes}, each a string, all optional).
  std::string operator_name;
  std::string sensor_model, sensor_serial, sensor_notes;
  // spec.stop_when: an adaptive calibration phase. The schedule is its start; then, after each
  // pose, a fit, and the attitude that most reduces the offset's variance, until every axis'
  // offset sd is at most offset_sd_nT or max_poses are measured (calib/pose_planner).
  struct StopWhen {
    double offset_sd_nT = 0;
    int max_poses = 100;
  };
  std::optional<StopWhen> stop_when;
  nlohmann::json to_json() const;  // normalised: explicit attitudes, every field present
};

// Forms of "schedule" and "validation": a name, a list of attitudes, {"count": N, "seed": S}
// (well-spread attitudes within the axis limits), or {"plan": {"count": N, "criterion":
// "d|a|offset", "model": "ellipsoid|vector", "seed": S}} (optimal attitudes within the axis
// limits for the site's field). spec.order: "fastest" puts the schedule's attitudes in the
// order of least travel at the axes' rates and accelerations, "as_given" keeps them; named,
// generated and planned schedules are fastest unless as_given, an explicit list as given unless
// fastest (validation attitudes keep their order: Table 5's rows follow it). The normalised spec
// holds the visiting order. Errors name the field and the reason.
// Poses of an adaptive session's start when the spec names no schedule.
int adaptive_start_poses(Method method);
inline constexpr int kMaxAdaptivePoses = 1000;

// Whether expanding the spec is computation of seconds rather than milliseconds: a planned
// schedule or validation ({"plan": …}), an adaptive session (its start is planned), or a generated
// schedule of more than 100 poses (its visiting order). Decided on the raw JSON, before parsing:
// it picks the worker SUBMIT runs on.
bool spec_is_slow(const nlohmann::json& spec);

Result<JobSpec, std::string> parse_job_spec(const nlohmann::json& spec, const Schedules& schedules,
                                            const config::DaemonConfig& config);

}  // namespace magrig::daemon
