#pragma once
// The API's message shapes (docs/api.md), one builder each, from plain data: STATUS, JOB, the
// poses (JOB, POSES, EXPORT), the readings (EXPORT raw), EVENT and a job's result. The daemon
// fills the structs; nothing else writes these shapes. Conventions: units in key names, omit
// rather than send null, an attitude always as `…attitude_deg` [yaw, pitch, roll].
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "calib/calibration.hpp"
#include "calib/compensation.hpp"
#include "calib/result.hpp"
#include "calib/types.hpp"
#include "protocol/attitude_json.hpp"
#include "protocol/job_state.hpp"
#include "protocol/phase.hpp"

namespace magrig::protocol {

// A measured pose (JOB's and POSES' `poses`, EXPORT's CSV), numbered from 1 as in events.
struct PoseEntry {
  std::string session;
  Phase phase = Phase::calibration;
  int pose = 1;
  Attitude attitude;  // the encoders'
  Vec3 field_nT = Vec3::Zero();
  double spread_nT = 0;
  int samples = 0, rejected = 0;
  std::string flags;          // "" or "non_stationary"
  std::string sensor = "m0";  // the configured sensor's id
};
nlohmann::json pose_json(const PoseEntry& p);
// EXPORT: the poses as the CSV `magrigctl fit` reads.
inline constexpr const char* kPosesCsvHeader =
    "session,phase,pose,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT,num_samples,spread_nT,sensor";
std::string pose_csv_row(const PoseEntry& p);  // with its newline
// POSES' reply fields: a page of the poses from `offset` (0-based) of `total`.
nlohmann::json poses_page_json(long job, long offset, std::size_t total,
                               const std::vector<PoseEntry>& page);
// EXPORT's reply fields: every pose as CSV, the header first.
nlohmann::json poses_export_json(long job, const std::vector<PoseEntry>& poses);

// A stored reading (EXPORT raw), its pose numbered from 1.
struct ReadingEntry {
  std::string session;
  Phase phase = Phase::calibration;
  int pose = 1;
  double t_s = 0;     // Unix time
  Attitude attitude;  // its pose's encoder attitude
  Vec3 field_nT = Vec3::Zero();
  bool rejected = false;
  std::string sensor = "m0";
};
// `sensor` last: the columns before it stay where scripts written for one sensor read them.
inline constexpr const char* kReadingsCsvHeader =
    "session,phase,pose,t_s,yaw_deg,pitch_deg,roll_deg,bx_nT,by_nT,bz_nT,rejected,sensor";
nlohmann::json reading_json(const ReadingEntry& r);
std::string reading_csv_row(const ReadingEntry& r);  // with its newline
// EXPORT raw's reply fields: one page of readings after a cursor.
struct ReadingsPage {
  long job = 0;
  long total = 0;  // readings stored
  long next = 0;   // the cursor to send as `after` for the next page
  bool more = false;
  bool json = false;        // `readings` as objects, else `csv`
  bool csv_header = false;  // the first page's CSV starts with the header
  std::vector<ReadingEntry> readings;
};
nlohmann::json readings_page_json(const ReadingsPage& p);

// A job's result as stored and sent in JOB's `result`.
// One sensor's part of a result: its fits by session, the fits that failed, its Table 5.
struct SensorResult {
  struct FitFailure {
    std::string code, message;
  };
  std::map<std::string, Calibration> sessions;  // by session name
  std::map<std::string, FitFailure> fit_errors;
  std::optional<SessionComparison> comparison;  // Table 5
  std::vector<FitWarning> comparison_warnings;
  std::string failed;  // where and why the sensor stopped answering, "" when it did not
  // Which unit: its serial, from the instrument ("instrument") or the spec ("spec"), "" unknown.
  std::string serial, serial_source;
};
// The job's result: its lead sensor's at the top level (the one sensor of a `magnetometer`);
// with several sensors, `sensors` holds every one's by id.
struct JobResult : SensorResult {
  std::map<std::string, nlohmann::json> session_time_s, adaptive;  // by session name
  std::map<std::string, SensorResult> sensors;
  std::map<std::string, std::string> serials;  // every sensor's known serial, by id
};
nlohmann::json result_json(const JobResult& r);

// Each sensor's part of a stored result (result_json's shape): its sessions, comparison, serial
// and failure. A result of several sensors has them under `sensors`; one of one sensor at its
// top level, which names no id: `lone_sensor` is it. Views into `result`, which must outlive
// them.
struct StoredSensorResult {
  std::string sensor;
  const nlohmann::json* result = nullptr;
  std::string serial;  // from `serials`; empty when the unit's is unknown
};
std::vector<StoredSensorResult> sensor_results(const nlohmann::json& result,
                                               const std::string& lone_sensor);

// JOB's reply: a stored job, its result as stored (JSON text, "" before a fit), its poses when
// asked for.
struct JobEntry {
  long job = 0;
  JobState state = JobState::queued;
  std::string reason;
  double created = 0, updated = 0;  // Unix seconds
  nlohmann::json spec;
  std::string result;
  std::size_t num_poses = 0;
  std::optional<std::vector<PoseEntry>> poses;
  long samples_stored = 0;
};
nlohmann::json job_json(const JobEntry& j);

// Where a run stands: STATUS's `current`, and the fields of the runner's state, progress and
// operator events.
struct ProgressEntry {
  std::optional<JobState> state;  // none: idle
  std::string reason, session, prompt;
  std::optional<Phase> phase;
  int pose = 0, num_poses = 0;  // pose from 1; num_poses 0 when not measuring
  // This run's clock, when a job runs: elapsed, poses done and to do over the whole job, and
  // the time left at this run's pace (none before its first pose).
  std::optional<double> elapsed_s, remaining_s;
  int poses_done = 0, poses_total = 0;
};
nlohmann::json progress_json(const ProgressEntry& p);

struct DeviceEntry {
  bool connected = false;
  std::string driver, error;  // error: why not connected, "" when none
  long connects = 0;          // successful connects since magrigd started (not in STATUS)
};
struct TurntableEntry : DeviceEntry {
  std::vector<std::string> faults;  // latched, by name
  bool estop = false;
  std::optional<Attitude> attitude;  // the encoders', once read
};
// What the runner knows of the rig and its work.
struct SensorEntry : DeviceEntry {
  std::string id;
};
struct RigEntry {
  TurntableEntry turntable;
  std::vector<SensorEntry> magnetometers;  // every configured sensor, the first first
  long job = 0;                            // the job `current` is about (0: none)
  ProgressEntry current;
  std::vector<long> queued;
};
struct StatusEntry {
  RigEntry rig;
  long pid = 0;
  double uptime_s = 0;
  std::size_t clients = 0, fits = 0, plans = 0, requests = 0;
  std::string store_path;
  bool store_read_only = false;
  // The delivery to the fleet's PostgreSQL (daemon/replicator.hpp), as it tells it.
  nlohmann::json replication = {{"enabled", false}};
};
nlohmann::json status_json(const StatusEntry& s);  // STATUS's fields (reply() adds class and id)

// An event: {"class": "EVENT", "event": kind, "time": Unix seconds, …fields}.
nlohmann::json event(std::string_view kind, double time_s,
                     nlohmann::json fields = nlohmann::json::object());

}  // namespace magrig::protocol
