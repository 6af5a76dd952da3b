#pragma once
// The job store: SQLite in WAL mode in the state directory. Jobs, their specs, every raw reading,
// every pose, the fits and the reports. A pose and its readings are written in one transaction,
// so after a crash a pose is either complete or absent, and a resumed job continues with the
// next pose. Errors (disk full, read-only store) are returned, never thrown: they fail the job,
// not the daemon.
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "calib/result.hpp"
#include "calib/types.hpp"
#include "protocol/job_state.hpp"
#include "protocol/phase.hpp"

struct sqlite3;

namespace magrig::daemon {

using StoreStatus = Result<std::monostate, std::string>;

using protocol::JobState;
using protocol::Phase;

// A state the store holds that this magrigd does not know (a newer magrig's, a damaged row) is
// read as `failed`, its reason saying what was there; the row itself is left as it is. So is a
// job with poses of a phase it does not know: those poses are not served, and the reason names
// them.
struct JobRecord {
  long id = 0;
  std::string spec;  // JSON text, as submitted (normalised)
  JobState state = JobState::queued;
  std::string reason;
  double created = 0, updated = 0;  // Unix seconds
  std::string result;               // JSON text, empty until done
};

// A line of the job list: what JOBS shows, without reading any job's spec or result (a spec can
// hold a million attitudes).
struct JobSummary {
  long id = 0;
  JobState state = JobState::queued;
  std::string reason, schedule_name;
  double created = 0, updated = 0;  // Unix seconds
};

// Every pose and reading is one sensor's: its id in the configuration (`magnetometers[].id`; a
// configuration of one magnetometer calls it m0, as the store calls the poses of schema 1).
struct PoseRecord {
  long job = 0;
  std::string sensor = "m0";
  std::string session;  // without_iron | with_iron
  Phase phase = Phase::calibration;
  int pose = 0;
  Attitude target, actual;  // commanded and encoder attitude
  Vec3 mean_nT = Vec3::Zero();
  double spread_nT = 0;
  int num_samples = 0, num_rejected = 0;
  double t_start = 0, t_end = 0;
  // "non_stationary": the readings did not look like one attitude in any of the pose's
  // samplings (a trend, a step, a spread far above the rest); stored so, and said by the fit.
  std::string flags;
};

struct SampleRecord {
  double t = 0;
  Vec3 field_nT = Vec3::Zero();
  bool rejected = false;
};

// One stored reading with its pose's names and encoder attitude (EXPORT raw).
struct ReadingRecord {
  long rowid = 0;  // the store's order: a cursor for the next page
  std::string session;
  Phase phase = Phase::calibration;
  int pose = 0;  // 0-based, as PoseRecord
  double t = 0;  // Unix seconds
  Attitude actual;
  Vec3 field_nT = Vec3::Zero();
  bool rejected = false;  // left out of the pose's mean as a spike
  std::string sensor = "m0";
};

// A job whose final state (done, failed, aborted) is still to be delivered to the fleet's
// PostgreSQL. Written by the store itself (a trigger) in the transaction that records the
// state, so no final state is ever without its entry; removed once the server committed it.
struct OutboxEntry {
  long job = 0;
  std::string state;
  double queued = 0;  // Unix seconds: when it reached that state (its `updated`)
  int attempts = 0;
  std::string last_error;
};

struct OutboxStats {
  long pending = 0;
  std::optional<OutboxEntry> oldest;
  long set_aside = 0;                // beyond replication.max_backlog_jobs: kept, not retried
  std::vector<long> set_aside_jobs;  // the first ten
};

struct OutboxBound {
  std::vector<long> set_aside, readmitted;  // jobs, oldest first
};

class Store {
 public:
  // Read-write; if the file exists but cannot be written (a read-only filesystem or file), it is
  // opened read-only: stored jobs can still be read and exported, new ones are refused.
  static Result<std::unique_ptr<Store>, std::string> open(const std::string& path);
  bool read_only() const { return read_only_; }
  const std::string& read_only_reason() const { return read_only_reason_; }
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  Result<long, std::string> create_job(const std::string& spec_json,
                                       const std::string& schedule_name);
  StoreStatus set_state(long job, JobState state, const std::string& reason);
  StoreStatus set_result(long job, const std::string& result_json);
  // The job's normalised spec, rewritten (the serials its instruments said at its first start).
  StoreStatus set_spec(long job, const std::string& spec_json);
  StoreStatus add_pose(const PoseRecord& pose, const std::vector<SampleRecord>& samples);
  std::optional<JobRecord> job(long id);
  std::vector<JobSummary> jobs();
  // The jobs whose stored result holds `text` (a serial's JSON form, for HISTORY), in order,
  // each with its result's JSON text: a prefilter, the caller checks the result itself.
  std::vector<std::pair<JobSummary, std::string>> jobs_with_result_holding(const std::string& text);
  std::vector<PoseRecord> poses(long job);                             // every sensor's
  std::vector<PoseRecord> poses(long job, const std::string& sensor);  // one sensor's
  std::vector<SampleRecord> samples(long job, const std::string& session, Phase phase, int pose,
                                    const std::string& sensor = "m0");
  long count_samples(long job);
  // At most `limit` readings of the job stored after the reading `after` (0: from the first), in
  // the order they were stored.
  std::vector<ReadingRecord> readings(long job, long after, long limit);
  // Called after each pose is committed, with its number of readings (metrics); set once,
  // before the runner starts.
  void set_pose_observer(std::function<void(const PoseRecord&, std::size_t readings)> f) {
    pose_observer_ = std::move(f);
  }
  // This store's own random id, made with it (the fleet tells two stores under one rig.id
  // apart by it); empty for a store read-only from before it had one.
  std::string identity();
  // How many jobs the store holds in each state (metrics).
  std::map<std::string, long> count_jobs_by_state();

  // The outbox, oldest first: at most `limit` entries waiting for delivery.
  std::vector<OutboxEntry> outbox(long limit);
  // Delivered: removed, unless the job reached a final state again meanwhile (a later
  // `queued`), which is then delivered in its turn.
  StoreStatus outbox_delivered(long job, double queued);
  StoreStatus outbox_failed(long job, const std::string& why);
  OutboxStats outbox_stats();
  // Holds the outbox to `max_pending` waiting entries: the oldest beyond it are set aside, and
  // set-aside ones come back, oldest first, while there is room.
  OutboxBound outbox_bound(long max_pending);

  // At start-up: jobs left running (or waiting for the operator, or fitting) by a crash become
  // `interrupted`; returns their ids.
  std::vector<long> mark_interrupted(const std::string& reason);

 private:
  bool read_only_ = false;
  std::string path_, read_only_reason_;
  explicit Store(sqlite3* db) : db_(db) {}
  StoreStatus exec(const std::string& sql);
  StoreStatus migrate();
  bool has_sensor_column();
  std::optional<std::string> newer_schema();
  struct Identity {
    enum Kind { unknown, ours, empty, earlier, foreign, unreadable } kind = unknown;
    std::string detail;  // what a foreign or unreadable one holds, for the message
  };
  Identity identify();
  struct Integrity {
    std::string damaged;  // what quick_check found; empty when nothing
    std::string error;    // could not check for a reason that says nothing of the data
  };
  Integrity check_integrity();
  static Result<std::unique_ptr<Store>, std::string> open_read_only(
      const std::string& path, const std::string& why_not_writable);
  struct UnknownPhases {
    int count = 0;
    std::string list;  // the first three, "without_iron 'verification' pose 2, …"
  };
  std::map<long, UnknownPhases> unknown_phase_poses(std::optional<long> job);
  static void mark_unknown_phases(const std::map<long, UnknownPhases>& odd, long job,
                                  JobState& state, std::string& reason);
  sqlite3* db_;
  std::function<void(const PoseRecord&, std::size_t)> pose_observer_;
  std::mutex mutex_;  // the runner thread writes, the API thread reads
};

}  // namespace magrig::daemon
