#pragma once
// The job runner: owns the devices' thread. One job at a time, the others queue. Per session:
// the operator step, then for each pose a synchronised move, settling, readings (first ones
// discarded), robust rejection of spikes, and the pose stored with its raw readings; then the
// fits and, with both sessions, the paper's Table 5 for the validation attitudes.
// It sees the devices only through the Turntable and Magnetometer interfaces.
//
// Split by concern: runner.cpp (control requests, the job state machine), runner_devices.cpp
// (device readiness, latched faults, RESET), measure_pose.cpp (move, settle, store),
// sensor_sampler.cpp (one magnetometer's burst at a pose: read, retry, statistics),
// fit_report.cpp (fits and Table 5).
#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "calib/calibration.hpp"
#include "config/daemon_config.hpp"
#include "daemon/clock.hpp"
#include "daemon/job_spec.hpp"
#include "daemon/keepalive.hpp"
#include "daemon/sensor_sampler.hpp"
#include "daemon/store.hpp"
#include "drivers/device.hpp"
#include "protocol/messages.hpp"

namespace magrig::daemon {

// A stored pose as the fits take it.
Observation observation_of(const PoseRecord& pose);

// The outcome of a control request: empty when done, else a stable code and a message.
struct RequestError {
  std::string code;  // not_found, invalid_state, store_error, rig_fault
  std::string message;
};
using RequestResult = std::optional<RequestError>;

class Runner {
 public:
  using EventSink = std::function<void(const nlohmann::json&)>;  // called on the runner's threads
  using EstopFn = std::function<void()>;  // asks the e-stop worker, which reports the outcome

  // One magnetometer device per configured sensor (config.magnetometers), in its order.
  Runner(const config::DaemonConfig& config, Store& store, drivers::Turntable& table,
         std::vector<drivers::Magnetometer*> magnetometers, EstopFn estop, EventSink sink,
         const Clock& clock = system_clock());
  Runner(const config::DaemonConfig& config, Store& store, drivers::Turntable& table,
         drivers::Magnetometer& magnetometer, EstopFn estop, EventSink sink,
         const Clock& clock = system_clock())
      : Runner(config, store, table, std::vector{&magnetometer}, std::move(estop), std::move(sink),
               clock) {}
  ~Runner();
  Runner(const Runner&) = delete;
  Runner& operator=(const Runner&) = delete;

  void start();
  // Ends the thread: a running job halts the table and becomes `interrupted` (RESUME goes on).
  void stop();

  // Refused (rig_fault) while the table has latched faults other than our own heartbeat's.
  Result<long, RequestError> submit(const JobSpec& spec);
  RequestResult confirm(long job);
  RequestResult abort(long job, const std::string& why = "aborted by request");
  RequestResult resume(long job);
  void estop();
  // Clears the table's latched faults once the operator has checked the rig: done on the
  // runner's thread when no job runs; the outcome follows as a `reset` event.
  RequestResult reset();
  protocol::RigEntry status() const;
  // A job's current state as a `state` event (with the pending prompt): what WATCH sends first.
  nlohmann::json snapshot_event(long job) const;
  // A job state the store could not take (disk full): kept here and written again until it is
  // stored, so JOB never says `running` for a job that is not. {state, reason}.
  std::optional<std::pair<JobState, std::string>> unsaved_state(long job) const;
  const Liveness& liveness() const { return liveness_; }
  // Where the table was last seen (a job's predicted time starts there).
  std::optional<Attitude> last_attitude() const;
  // Readings per second the instrument delivered in this daemon's bursts (readings, discarded
  // ones too, over the time each read took; a running mean), 0 before the first: the time
  // model's rate once known.
  double delivered_rate_hz() const { return sensors_.front()->delivered_rate_hz(); }

 private:
  struct Progress {
    long job = 0;
    std::optional<JobState> state;  // none: idle
    std::string reason, session, prompt;
    std::optional<Phase> phase;  // while measuring a pose
    int pose = 0, num_poses = 0;
    int poses_done = 0, poses_total = 0;  // over every session and phase of the job
    double started_s = 0;                 // when this run of the job began
    int measured_this_run = 0;            // poses measured since (for the time estimate)
  };
  struct JobFailure {
    std::string reason;
    bool aborted = false;
  };

  protocol::ProgressEntry progress_entry(const Progress& p) const;
  void thread_main();
  void run_job(long id);
  void end_job(long id, JobState state, const std::string& reason);
  void store_unsaved_states();  // retried from the idle loop
  std::optional<JobFailure> run_sessions(long id, const JobSpec& spec);
  std::optional<JobFailure> operator_step(long id, SessionKind kind, bool resuming,
                                          const JobSpec& spec);
  // `sensors`: the indices of the sensors this pose is measured for (those without it stored
  // and not failed in this run).
  std::optional<JobFailure> measure_pose(long id, const std::string& session, Phase phase, int k,
                                         const Attitude& target, const JobSpec& spec,
                                         const std::vector<std::size_t>& sensors);
  // The sensors' bursts at a pose, read at once (one thread each beyond the first).
  std::vector<Result<SensorSampler::Burst, SensorSampler::Failure>> sample_sensors(
      const PoseRecord& pose, const JobSpec& spec, const std::string& where,
      const std::vector<std::size_t>& sensors);
  std::vector<std::size_t> active_sensors() const;  // not failed in this run of the job
  std::size_t lead_sensor() const;  // the first still answering (the first of all if none)
  // "" when no sensor failed, else each failed sensor with where and why (the job's reason).
  std::string failed_sensors_reason() const;
  // Each active sensor's serial, from its instrument where it says one, else from the spec;
  // "" when all agree, else why the job must not start (another unit than the spec names). A
  // serial the spec lacks is written into it (and the stored spec): a resumed job then finds a
  // unit swapped while it was interrupted.
  std::string identify_sensors(long job, JobSpec& spec);
  // The sensors a job needs at (session, phase, pose): configured, not failed in this run, and
  // without that pose stored.
  std::vector<std::size_t> sensors_missing(
      const std::set<std::tuple<std::string, std::string, Phase, int>>& stored,
      const std::string& session, Phase phase, int k) const;
  std::optional<JobFailure> fit_and_report(long id, const JobSpec& spec);
  FitOptions fit_options(const JobSpec& spec) const;  // the job's (site's reference field)
  nlohmann::json session_time_json(const std::string& session, const std::vector<PoseRecord>& poses,
                                   const JobSpec& spec) const;

  // adaptive_session.cpp: spec.stop_when. After each pose of the calibration phase a fit of the
  // session's poses so far; the next attitude, or why the session stops (kept for the result).
  struct AdaptiveStep {
    std::optional<Attitude> next;  // empty: stop
    nlohmann::json outcome;        // {poses, offset_sd_nT, target_offset_sd_nT, reason, ...}
  };
  AdaptiveStep adaptive_step(long id, const std::string& session, const JobSpec& spec);
  void note_adaptive_stop(const std::string& session, const nlohmann::json& outcome,
                          const JobSpec& spec);
  std::optional<JobFailure> run_adaptive(long id, const std::string& session, const JobSpec& spec,
                                         int first_pose);

  // A session measured from its first move to its last pose within one run of the job: its
  // time, held against the time model for the same poses in the result.
  struct SessionClock {
    double start_s = 0, end_s = 0;
    Attitude start;
    bool whole = false;  // false when it began in an earlier run (interrupted, resumed)
  };
  std::optional<JobFailure> aborted() const;  // the abort's failure, with its reason

  // runner_devices.cpp
  std::string ensure_devices();  // "" when both are ready for a job, else why not
  bool connect_table();
  bool connect_magnetometer(std::size_t k);
  bool connect_magnetometers();  // every sensor not connected; true when all are
  void refresh_table_state();    // idle: attitude and latched faults; a lost link noticed
  void note_state(const drivers::TurntableState& st);
  bool clear_own_heartbeat_latch(const drivers::TurntableState& st);
  void do_reset();
  std::vector<std::string> latched_faults_locked() const;
  // Under mutex_: what STATUS shows, and a log line when the condition changes.
  void set_table_error(const std::string& error);
  void set_sensor_error(std::size_t k, const std::string& error);

  void set_progress(const std::function<void(Progress&)>& change, const char* event = "progress");
  void release_claim();  // the runner thread is done with the job it took off the queue
  bool wait_interruptible(double seconds);  // false when aborted
  void emit(nlohmann::json event);

  const config::DaemonConfig& config_;
  Store& store_;
  drivers::Turntable& table_;
  EstopFn estop_fn_;
  EventSink sink_;
  const Clock& clock_;
  Liveness liveness_;
  // Each configured sensor's part of each pose, in the configuration's order.
  std::vector<std::unique_ptr<SensorSampler>> sensors_;

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<long> queue_;
  // The job taken off the queue and not yet ended: between the two, ABORT must still take
  // (before run_job starts it, by ending it here; after, through abort_).
  long claimed_ = 0;
  bool claimed_started_ = false;
  bool claimed_cancelled_ = false;
  Progress progress_;
  bool confirmed_ = false;
  std::atomic<bool> abort_{false};
  std::string abort_reason_;
  bool stopping_ = false;
  bool reset_requested_ = false;
  // What the runner knows of the devices (under mutex_).
  bool table_connected_ = false, table_active_ = false;
  long table_connects_ = 0;  // successful connects since start (metrics: reconnects)
  std::string table_error_;
  struct SensorLink {
    bool ready = false;
    std::string error;
    long connects = 0;  // successful connects since start (metrics: reconnects)
  };
  std::vector<SensorLink> links_;          // by sensor
  std::vector<std::string> table_faults_;  // latched, as last read
  bool estop_requested_ = false;           // until a RESET reads the e-stop released
  std::optional<Attitude> last_attitude_;
  // Of the job being run, by session (runner thread only).
  std::map<std::string, SessionClock> clocks_;
  std::map<std::string, nlohmann::json> adaptive_outcomes_;
  // Sensors that stopped answering in this run of the job (after their pose_attempts): id →
  // where and why. The others go on; the job names them when it ends.
  std::map<std::string, std::string> failed_sensors_;
  std::vector<std::string> failed_fits_;  // "ID: fit of SESSION: …", with several sensors
  // Each sensor's unit in this run of the job: id → {serial, "instrument" or "spec"}.
  std::map<std::string, std::pair<std::string, std::string>> serials_;
  std::map<long, std::pair<JobState, std::string>> unsaved_;  // job → {state, reason}
  std::thread thread_;
};

}  // namespace magrig::daemon
