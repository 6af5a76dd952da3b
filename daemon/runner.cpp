#include "daemon/runner.hpp"

#include "daemon/journal_log.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <stdexcept>

namespace magrig::daemon {
namespace {

std::string prompt_for(SessionKind s, bool resuming) {
  if (resuming)  // once, for the steps not yet done: the rig must be as it was
    return s == SessionKind::with_iron
               ? "resuming the with-iron session: check that the iron block is still mounted as "
                 "before, then confirm"
               : "resuming the without-iron session: check that the sensor is still alone (no "
                 "iron block), as before, then confirm";
  return s == SessionKind::with_iron
             ? "mount the iron block on the probe, then confirm"
             : "remove the iron block from the probe (sensor alone), then confirm";
}

}  // namespace

Runner::Runner(const config::DaemonConfig& config, Store& store, drivers::Turntable& table,
               std::vector<drivers::Magnetometer*> magnetometers, EstopFn estop, EventSink sink,
               const Clock& clock)
    : config_(config),
      store_(store),
      table_(table),
      estop_fn_(std::move(estop)),
      sink_(std::move(sink)),
      clock_(clock),
      links_(config.magnetometers.size()) {
  if (magnetometers.size() != config.magnetometers.size() || magnetometers.empty())
    throw std::invalid_argument("Runner: one magnetometer device per configured sensor");
  for (std::size_t k = 0; k < magnetometers.size(); ++k)
    sensors_.push_back(std::make_unique<SensorSampler>(
        config.magnetometers[k].id, *magnetometers[k], config.magnetometers[k], store, clock));
  table_.set_cancel_flag(&abort_);
  table_.set_poll_hook([this] { liveness_.beat(); });  // a move in progress is a live runner
  for (const auto& j : store_.jobs())
    if (j.state == JobState::queued)
      queue_.push_back(j.id);  // queued before a restart: still queued
}

Runner::~Runner() {
  stop();
}

void Runner::start() {
  thread_ = std::thread([this] { thread_main(); });
}

void Runner::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    abort_ = true;
    abort_reason_ = "magrigd is stopping";
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Runner::emit(nlohmann::json event) {
  const std::string kind = event.value("event", "");
  event.erase("event");
  if (sink_) sink_(protocol::event(kind, clock_.now_s(), std::move(event)));
}

// The fields a progress event, the STATUS snapshot and WATCH's first event share.
protocol::ProgressEntry Runner::progress_entry(const Progress& p) const {
  protocol::ProgressEntry e;
  e.state = p.state;
  e.reason = p.reason;
  e.session = p.session;
  e.prompt = p.prompt;
  e.phase = p.phase;
  e.pose = p.pose;
  e.num_poses = p.num_poses;
  if (p.job && p.started_s > 0) {
    const double elapsed = clock_.now_s() - p.started_s;
    e.elapsed_s = elapsed;
    e.poses_done = p.poses_done;
    e.poses_total = p.poses_total;
    // From this run's own pace (operator waits included, so it errs long).
    if (p.measured_this_run > 0)
      e.remaining_s = elapsed / p.measured_this_run * (p.poses_total - p.poses_done);
  }
  return e;
}

void Runner::set_progress(const std::function<void(Progress&)>& change, const char* event) {
  nlohmann::json e;
  {
    std::lock_guard lock(mutex_);
    change(progress_);
    e = protocol::progress_json(progress_entry(progress_));
    e["event"] = event;
    e["job"] = progress_.job;
  }
  emit(e);
}

Result<long, RequestError> Runner::submit(const JobSpec& spec) {
  {
    std::lock_guard lock(mutex_);
    std::vector<std::string> faults;
    for (const auto& f : latched_faults_locked())
      if (f != "heartbeat_lost") faults.push_back(f);  // ours: cleared when the job starts
    if (!faults.empty()) {
      std::string list;
      for (const auto& f : faults) list += (list.empty() ? "" : ", ") + f;
      return RequestError{"rig_fault", "the turntable has latched faults (" + list +
                                           "); check the rig, then RESET (magrigctl reset)"};
    }
  }
  {
    std::lock_guard lock(mutex_);
    const auto limit = static_cast<std::size_t>(config_.limits.max_queued_jobs);
    if (queue_.size() >= limit)
      return RequestError{"queue_full", std::to_string(queue_.size()) +
                                            " jobs are queued (limits.max_queued_jobs " +
                                            std::to_string(limit) + "); try again later"};
  }
  auto id = store_.create_job(spec.to_json().dump(), spec.schedule_name);
  if (!id) return RequestError{"store_error", id.error()};
  // Said before the runner can see it, so `queued` never follows `running`.
  emit({{"event", "state"}, {"job", *id}, {"state", to_string(JobState::queued)}});
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(*id);
  }
  cv_.notify_all();
  return *id;
}

RequestResult Runner::confirm(long job) {
  std::lock_guard lock(mutex_);
  if (progress_.job != job || progress_.state != JobState::awaiting_operator)
    return RequestError{"invalid_state",
                        "job " + std::to_string(job) + " is not waiting for the operator"};
  confirmed_ = true;
  cv_.notify_all();
  return std::nullopt;
}

RequestResult Runner::abort(long job, const std::string& why) {
  auto rec = store_.job(job);
  if (!rec) return RequestError{"not_found", "no job " + std::to_string(job)};
  {
    std::lock_guard lock(mutex_);
    const bool claimed = claimed_ == job && !claimed_cancelled_;
    if ((progress_.job == job && progress_.state) || (claimed && claimed_started_)) {
      abort_reason_ = why;
      abort_ = true;
      cv_.notify_all();
      return std::nullopt;
    }
    if (claimed) {
      claimed_cancelled_ = true;  // off the queue, not started: run_job will not start it
    } else {
      const auto it = std::find(queue_.begin(), queue_.end(), job);
      if (it == queue_.end())
        return RequestError{"invalid_state", "job " + std::to_string(job) + " is " +
                                                 std::string(to_string(rec->state)) +
                                                 "; only queued or running jobs can be aborted"};
      queue_.erase(it);
    }
  }
  if (auto s = store_.set_state(job, JobState::aborted, why); !s)
    return RequestError{"store_error", s.error()};
  emit(
      {{"event", "state"}, {"job", job}, {"state", to_string(JobState::aborted)}, {"reason", why}});
  return std::nullopt;
}

std::optional<std::pair<JobState, std::string>> Runner::unsaved_state(long job) const {
  std::lock_guard lock(mutex_);
  const auto it = unsaved_.find(job);
  if (it == unsaved_.end()) return std::nullopt;
  return it->second;
}

void Runner::store_unsaved_states() {
  std::map<long, std::pair<JobState, std::string>> pending;
  {
    std::lock_guard lock(mutex_);
    pending = unsaved_;
  }
  for (const auto& [id, sr] : pending)
    if (store_.set_state(id, sr.first, sr.second)) {
      spdlog::info("job {}: its state {} is stored now", id, to_string(sr.first));
      std::lock_guard lock(mutex_);
      unsaved_.erase(id);
    }
}

RequestResult Runner::resume(long job) {
  auto rec = store_.job(job);
  if (!rec) return RequestError{"not_found", "no job " + std::to_string(job)};
  if (auto unsaved = unsaved_state(job)) rec->state = unsaved->first;
  if (rec->state != JobState::interrupted && rec->state != JobState::failed &&
      rec->state != JobState::aborted)
    return RequestError{"invalid_state", "job " + std::to_string(job) + " is " +
                                             std::string(to_string(rec->state)) +
                                             "; only interrupted, failed or aborted jobs resume"};
  if (auto s = store_.set_state(job, JobState::queued, "resumed"); !s)
    return RequestError{"store_error", s.error()};
  {
    std::lock_guard lock(mutex_);
    unsaved_.erase(job);  // superseded
  }
  emit({{"event", "state"},
        {"job", job},
        {"state", to_string(JobState::queued)},
        {"reason", "resumed"}});
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(job);
  }
  cv_.notify_all();
  return std::nullopt;
}

void Runner::estop() {
  {
    std::lock_guard lock(mutex_);
    estop_requested_ = true;  // latched for us too, until a RESET finds it released
    if (progress_.state) {
      abort_reason_ = "emergency stop";
      abort_ = true;
    }
  }
  cv_.notify_all();
  if (estop_fn_) estop_fn_();  // its worker sends the one `alarm` event, after the write
}

RequestResult Runner::reset() {
  std::lock_guard lock(mutex_);
  if (progress_.state)
    return RequestError{"invalid_state", "job " + std::to_string(progress_.job) + " is " +
                                             std::string(to_string(*progress_.state)) +
                                             "; RESET only when no job runs (abort it first)"};
  reset_requested_ = true;
  cv_.notify_all();
  return std::nullopt;
}

std::optional<Attitude> Runner::last_attitude() const {
  std::lock_guard lock(mutex_);
  return last_attitude_;
}

protocol::RigEntry Runner::status() const {
  std::lock_guard lock(mutex_);
  protocol::RigEntry r;
  r.turntable.connected = table_connected_;
  r.turntable.driver = config_.turntable.driver;
  r.turntable.faults = latched_faults_locked();
  r.turntable.estop = estop_requested_ ||
                      std::count(table_faults_.begin(), table_faults_.end(), "emergency_stop") > 0;
  r.turntable.error = table_error_;
  r.turntable.attitude = last_attitude_;
  r.turntable.connects = table_connects_;
  for (std::size_t k = 0; k < sensors_.size(); ++k) {
    protocol::SensorEntry e;
    e.id = sensors_[k]->id();
    e.connected = links_[k].ready;
    e.driver = sensors_[k]->config().driver;
    e.error = links_[k].error;
    e.connects = links_[k].connects;
    r.magnetometers.push_back(std::move(e));
  }
  r.job = progress_.job;
  r.current = progress_entry(progress_);
  r.queued.assign(queue_.begin(), queue_.end());
  return r;
}

nlohmann::json Runner::snapshot_event(long job) const {
  nlohmann::json e;
  {
    std::lock_guard lock(mutex_);
    if (progress_.job == job && progress_.state)
      e = protocol::progress_json(progress_entry(progress_));
  }
  if (e.is_null()) {
    auto rec = store_.job(job);
    if (!rec) return nullptr;
    e = {{"state", to_string(rec->state)}};
    if (!rec->reason.empty()) e["reason"] = rec->reason;
  }
  e["job"] = job;
  e["snapshot"] = true;  // the present, not a change
  return protocol::event("state", clock_.now_s(), std::move(e));
}

void Runner::thread_main() {
  double next_connect_s = clock_.monotonic_s();
  while (true) {
    liveness_.beat();
    long job = 0;
    bool reset = false;
    {
      std::unique_lock lock(mutex_);
      if (!stopping_ && queue_.empty() && !reset_requested_) clock_.wait(lock, cv_, 0.25);
      if (stopping_) return;
      if (reset_requested_) {
        reset_requested_ = false;
        reset = true;
      } else if (!queue_.empty()) {
        job = queue_.front();
        queue_.pop_front();
        claimed_ = job;
        claimed_started_ = claimed_cancelled_ = false;
        abort_ = false;  // an abort from here on is this job's
      }
    }
    liveness_.beat();
    // Nothing that goes wrong in a device call (an exception a library throws, out of
    // descriptors) may end this thread: the job fails naming it, the daemon goes on.
    try {
      if (reset) {
        do_reset();
        continue;
      }
      if (job) {
        run_job(job);
        release_claim();
        continue;
      }
    } catch (const std::exception& e) {
      spdlog::error("runner: {}", e.what());
      if (job) end_job(job, JobState::failed, std::string("internal error: ") + e.what());
      release_claim();
      continue;
    }
    // Idle: watch the table (attitude, latched faults); reconnect what is down, not too often.
    bool table_up, mag_up;
    {
      std::lock_guard lock(mutex_);
      table_up = table_connected_;
      mag_up = std::all_of(links_.begin(), links_.end(), [](const auto& l) { return l.ready; });
    }
    try {
      store_unsaved_states();
      if (table_up) refresh_table_state();
      if ((!table_up || !mag_up) && clock_.monotonic_s() >= next_connect_s) {
        if (!table_up) connect_table();
        if (!mag_up) connect_magnetometers();
        next_connect_s = clock_.monotonic_s() + 2;
      }
    } catch (const std::exception& e) {
      spdlog::error("runner: {}", e.what());
      next_connect_s = clock_.monotonic_s() + 2;
    }
  }
}

void Runner::release_claim() {
  std::lock_guard lock(mutex_);
  claimed_ = 0;
}

bool Runner::wait_interruptible(double seconds) {
  const double until_s = clock_.monotonic_s() + seconds;
  std::unique_lock lock(mutex_);
  for (double left_s; !abort_ && (left_s = until_s - clock_.monotonic_s()) > 0;) {
    clock_.wait(lock, cv_, std::min(left_s, 0.1));
    liveness_.beat();
  }
  return !abort_;
}

std::optional<Runner::JobFailure> Runner::aborted() const {
  std::lock_guard lock(mutex_);
  return JobFailure{abort_reason_, true};
}

void Runner::end_job(long id, JobState state, const std::string& reason) {
  if (state != JobState::done) {
    (void)table_.halt();
    refresh_table_state();  // the fault that ended it, for STATUS and the next SUBMIT
  }
  if (auto s = store_.set_state(id, state, reason); !s) {
    spdlog::error("job {}: could not store its state {} ({}); kept and retried", id,
                  to_string(state), s.error());
    std::lock_guard lock(mutex_);
    unsaved_[id] = {state, reason};
  }
  {
    std::lock_guard lock(mutex_);
    progress_ = Progress{};
    if (claimed_ == id) claimed_ = 0;  // ended: a later ABORT finds it in its final state
  }
  nlohmann::json e{{"event", "state"}, {"job", id}, {"state", to_string(state)}};
  if (!reason.empty()) e["reason"] = reason;
  emit(e);
}

void Runner::run_job(long id) {
  LogFields fields;
  fields.job = id;
  const LogScope log_scope(fields);
  auto rec = store_.job(id);
  if (!rec) return;
  {
    // Under the lock, and not once stopping: a stop() that came just before must not be undone
    // (the job would then wait for an operator while stop() waits for the thread).
    std::lock_guard lock(mutex_);
    if (stopping_ || claimed_cancelled_) return;  // aborted while off the queue: abort() stored it
    claimed_started_ = true;
  }
  Schedules none;
  auto spec = parse_job_spec(nlohmann::json::parse(rec->spec), none, config_);
  if (!spec) return end_job(id, JobState::failed, "stored spec no longer valid: " + spec.error());
  int total = 0, done = 0;
  std::set<std::tuple<std::string, std::string, Phase, int>> stored;  // read once
  for (const auto& p : store_.poses(id)) stored.insert({p.sensor, p.session, p.phase, p.pose});
  clocks_.clear();
  adaptive_outcomes_.clear();
  for (auto& sensor : sensors_) sensor->new_job();
  failed_sensors_.clear();
  failed_fits_.clear();
  for (SessionKind k : spec->sessions) {
    // An adaptive session's length is known when it stops: its bound counts until then.
    total +=
        (spec->stop_when ? spec->stop_when->max_poses : static_cast<int>(spec->attitudes.size())) +
        static_cast<int>(spec->validation.size());
    for (const auto& [sensor, session, phase, pose] : stored)  // poses no sensor needs
      done += sensor == sensors_.front()->id() && session == to_string(k) &&
              sensors_missing(stored, session, phase, pose).empty();
  }
  set_progress(
      [&](Progress& p) {
        p = Progress{};
        p.job = id;
        p.state = JobState::running;
        p.reason = "connecting to the devices";
        p.poses_total = total;
        p.poses_done = done;
        p.started_s = clock_.now_s();
      },
      "state");
  if (auto s = store_.set_state(id, JobState::running, ""); !s)
    return end_job(id, JobState::failed, s.error());
  if (auto why = ensure_devices(); !why.empty())
    return end_job(id, JobState::failed, "devices unavailable: " + why);
  if (auto why = identify_sensors(id, *spec); !why.empty())
    return end_job(id, JobState::failed, why);
  auto f = run_sessions(id, *spec);
  if (!f) f = fit_and_report(id, *spec);
  if (!f) return end_job(id, JobState::done, failed_sensors_reason());
  bool stopping;
  {
    std::lock_guard lock(mutex_);
    stopping = stopping_;
  }
  if (stopping && f->aborted)
    return end_job(id, JobState::interrupted,
                   "magrigd stopped during the job; RESUME continues with the next pose");
  end_job(id, f->aborted ? JobState::aborted : JobState::failed, f->reason);
}

std::optional<Runner::JobFailure> Runner::operator_step(long id, SessionKind kind, bool resuming,
                                                        const JobSpec& spec) {
  const std::string session(to_string(kind)), prompt = prompt_for(kind, resuming);
  if (spec.operator_steps_auto) {  // a fixture or script does it: say so, do not wait
    emit({{"event", "operator"},
          {"job", id},
          {"session", session},
          {"prompt", prompt},
          {"operator_steps", "auto"}});
    return std::nullopt;
  }
  // The rig cannot know whether the block is on the probe: a person says so.
  (void)store_.set_state(id, JobState::awaiting_operator, prompt);
  // The flag is cleared under the same lock that publishes the prompt: a CONFIRM sent the
  // moment the event arrives must not be wiped out afterwards.
  set_progress(
      [&](Progress& p) {
        confirmed_ = false;
        p.state = JobState::awaiting_operator;
        p.session = session;
        p.phase.reset();
        p.num_poses = 0;
        p.reason.clear();
        p.prompt = prompt;
      },
      "operator");
  {
    // A person may take minutes or hours: wake to show the runner is alive meanwhile.
    std::unique_lock lock(mutex_);
    while (!confirmed_ && !abort_) {
      clock_.wait(lock, cv_, 0.1);
      liveness_.beat();
    }
  }
  if (abort_) return aborted();
  (void)store_.set_state(id, JobState::running, "");
  return std::nullopt;
}

std::string Runner::identify_sensors(long job, JobSpec& spec) {
  serials_.clear();
  bool learned = false;
  for (const std::size_t k : active_sensors()) {
    const std::string& sensor = sensors_[k]->id();
    const std::string wanted = spec.readings_of(sensor).serial;
    auto said = sensors_[k]->query_serial(liveness_);
    if (!said) {  // the unit answers readings but not this query: known by the spec alone
      spdlog::warn("sensor {}: no serial number from the instrument: {}", sensor,
                   said.error().message);
      said = std::optional<std::string>{};
    }
    if (*said && !wanted.empty() && **said != wanted)
      return "sensor " + sensor + ": the instrument answers serial " + **said +
             ", the spec names " + wanted + " (spec.sensors." + sensor +
             ".serial, or the unit this job began with): is another unit mounted there?";
    if (*said)
      serials_[sensor] = {**said, "instrument"};
    else if (!wanted.empty())
      serials_[sensor] = {wanted, "spec"};
    if (*said && wanted.empty()) {
      auto it = spec.sensors.try_emplace(sensor, spec.readings_of(sensor)).first;
      it->second.serial = **said;
      learned = true;
    }
  }
  if (learned)
    if (auto s = store_.set_spec(job, spec.to_json().dump()); !s)
      spdlog::warn("job {}: the serials its instruments said are not stored: {}", job, s.error());
  return "";
}

std::vector<std::size_t> Runner::active_sensors() const {
  std::vector<std::size_t> out;
  for (std::size_t k = 0; k < sensors_.size(); ++k)
    if (!failed_sensors_.count(sensors_[k]->id())) out.push_back(k);
  return out;
}

std::size_t Runner::lead_sensor() const {
  const auto active = active_sensors();
  return active.empty() ? 0 : active.front();
}

std::string Runner::failed_sensors_reason() const {
  std::string out;
  for (const auto& [id, why] : failed_sensors_)
    out += (out.empty() ? "" : "; ") + ("sensor " + id + " failed at " + why);
  for (const auto& f : failed_fits_) out += (out.empty() ? "sensor " : "; sensor ") + f;
  return out;
}

std::vector<std::size_t> Runner::sensors_missing(
    const std::set<std::tuple<std::string, std::string, Phase, int>>& stored,
    const std::string& session, Phase phase, int k) const {
  std::vector<std::size_t> out;
  for (std::size_t s : active_sensors())
    if (!stored.count({sensors_[s]->id(), session, phase, k})) out.push_back(s);
  return out;
}

std::optional<Runner::JobFailure> Runner::run_sessions(long id, const JobSpec& spec) {
  std::set<std::tuple<std::string, std::string, Phase, int>>
      stored;  // sensor, session, phase, pose
  for (const auto& p : store_.poses(id)) stored.insert({p.sensor, p.session, p.phase, p.pose});
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    // Poses that every sensor has (measured before an interruption), and whether any has one.
    std::set<std::pair<Phase, int>> have;
    bool begun = false;
    for (const auto& [sensor, s, phase, pose] : stored)
      if (s == session) {
        begun = true;
        if (sensors_missing(stored, session, phase, pose).empty()) have.insert({phase, pose});
      }
    size_t calibrated = 0, validated = 0;
    for (const auto& [phase, pose] : have) (phase == Phase::calibration ? calibrated : validated)++;
    // Measured before an interruption: nothing to ask. An adaptive session is complete when
    // its stop rule holds for the poses stored and its validation is measured.
    bool complete = validated >= spec.validation.size() && calibrated >= spec.attitudes.size();
    if (complete && spec.stop_when) {
      auto step = adaptive_step(id, session, spec);
      complete = !step.next;
      if (complete) note_adaptive_stop(session, step.outcome, spec);
    }
    if (complete) continue;
    if (auto f = operator_step(id, kind, begun, spec)) return f;
    SessionClock& clock = clocks_[session];
    clock.start_s = clock_.now_s();
    clock.start = last_attitude().value_or(Attitude{});
    clock.whole = !begun;
    for (Phase phase : protocol::kPhases) {
      const auto& list = phase == Phase::calibration ? spec.attitudes : spec.validation;
      if (phase == Phase::validation && spec.stop_when)
        if (auto f = run_adaptive(id, session, spec, static_cast<int>(spec.attitudes.size())))
          return f;
      for (size_t k = 0; k < list.size(); ++k) {
        const auto missing = sensors_missing(stored, session, phase, static_cast<int>(k));
        if (missing.empty()) continue;  // measured before an interruption
        set_progress([&](Progress& p) {
          p.state = JobState::running;
          p.session = session;
          p.prompt.clear();
          p.phase = phase;
          p.pose = static_cast<int>(k) + 1;
          p.num_poses = static_cast<int>(list.size());
        });
        if (auto f = measure_pose(id, session, phase, static_cast<int>(k), list[k], spec, missing))
          return f;
        {
          std::lock_guard lock(mutex_);
          ++progress_.poses_done;
          ++progress_.measured_this_run;
        }
        if (abort_) return aborted();
      }
    }
    clock.end_s = clock_.now_s();
  }
  return std::nullopt;
}

}  // namespace magrig::daemon
