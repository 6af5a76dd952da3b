#include "daemon/runner.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <set>

#include "calib/compensation.hpp"
#include "protocol/fit_json.hpp"

namespace magrig::daemon {
namespace {

// Errors of the link to the table rather than of the table: worth issuing the move again.
bool is_link_error(drivers::DeviceErrc c) {
  using drivers::DeviceErrc;
  return c == DeviceErrc::timeout || c == DeviceErrc::connection_lost ||
         c == DeviceErrc::not_connected || c == DeviceErrc::modbus_exception ||
         c == DeviceErrc::framing || c == DeviceErrc::io_error;
}

double now_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

std::string prompt_for(SessionKind s) {
  return s == SessionKind::with_iron
             ? "mount the iron block on the probe, then confirm"
             : "remove the iron block from the probe (sensor alone), then confirm";
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

PoseStatistics robust_pose_statistics(const std::vector<Vec3>& readings, double resolution_nT) {
  PoseStatistics s;
  s.rejected.assign(readings.size(), false);
  if (readings.empty()) return s;
  Vec3 med, scale;
  for (int k = 0; k < 3; ++k) {
    std::vector<double> x, dev;
    for (const auto& r : readings) x.push_back(r[k]);
    med[k] = median(x);
    for (double v : x) dev.push_back(std::abs(v - med[k]));
    // Floor: the instrument's quantum, since a quantised steady field has a MAD of zero and one
    // step must not count as a spike. (Not the smallest step seen: when most readings are equal
    // that step is the spike itself.)
    scale[k] = std::max(1.4826 * median(dev), resolution_nT);
  }
  Vec3 sum = Vec3::Zero(), sq = Vec3::Zero();
  for (size_t i = 0; i < readings.size(); ++i) {
    for (int k = 0; k < 3; ++k)
      if (std::abs(readings[i][k] - med[k]) > 5 * scale[k]) s.rejected[i] = true;
    if (s.rejected[i]) continue;
    sum += readings[i];
    ++s.kept;
  }
  if (s.kept == 0) return s;
  s.mean_nT = sum / s.kept;
  for (size_t i = 0; i < readings.size(); ++i)
    if (!s.rejected[i]) sq += (readings[i] - s.mean_nT).cwiseAbs2();
  s.spread_nT = s.kept > 1 ? std::sqrt((sq / (s.kept - 1)).mean()) : 0.0;
  return s;
}

Runner::Runner(const config::DaemonConfig& config, Store& store, drivers::Turntable& table,
               drivers::Magnetometer& magnetometer, EstopFn estop, EventSink sink)
    : config_(config),
      store_(store),
      table_(table),
      magnetometer_(magnetometer),
      estop_fn_(std::move(estop)),
      sink_(std::move(sink)) {
  table_.set_cancel_flag(&abort_);
  for (const auto& j : store_.jobs())
    if (j.state == "queued") queue_.push_back(j.id);  // queued before a restart: still queued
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
  event["class"] = "EVENT";
  event["time"] = now_s();
  if (sink_) sink_(event);
}

// The fields a progress event and the STATUS snapshot share.
nlohmann::json Runner::progress_json(const Progress& p) {
  nlohmann::json j{{"state", p.state}};
  if (!p.reason.empty()) j["reason"] = p.reason;
  if (!p.session.empty()) j["session"] = p.session;
  if (!p.phase.empty()) j["phase"] = p.phase;
  if (p.num_poses) {
    j["pose"] = p.pose;
    j["num_poses"] = p.num_poses;
  }
  if (!p.prompt.empty()) j["prompt"] = p.prompt;
  return j;
}

void Runner::set_progress(const std::function<void(Progress&)>& change, const char* event) {
  nlohmann::json e;
  {
    std::lock_guard lock(mutex_);
    change(progress_);
    e = progress_json(progress_);
    e["event"] = event;
    e["job"] = progress_.job;
  }
  emit(e);
}

Result<long, std::string> Runner::submit(const JobSpec& spec) {
  auto id = store_.create_job(spec.to_json().dump());
  if (!id) return id.error();
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(*id);
  }
  cv_.notify_all();
  emit({{"event", "state"}, {"job", *id}, {"state", "queued"}});
  return *id;
}

RequestResult Runner::confirm(long job) {
  std::lock_guard lock(mutex_);
  if (progress_.job != job || progress_.state != "awaiting_operator")
    return RequestError{"invalid_state",
                        "job " + std::to_string(job) + " is not waiting for the operator"};
  confirmed_ = true;
  cv_.notify_all();
  return std::nullopt;
}

RequestResult Runner::abort(long job, const std::string& why) {
  auto rec = store_.job(job);
  if (!rec) return RequestError{"not_found", "no job " + std::to_string(job)};
  std::lock_guard lock(mutex_);
  if (progress_.job == job && progress_.state != "idle") {
    abort_reason_ = why;
    abort_ = true;
    cv_.notify_all();
    return std::nullopt;
  }
  const auto it = std::find(queue_.begin(), queue_.end(), job);
  if (it != queue_.end()) {
    queue_.erase(it);
    if (auto s = store_.set_state(job, "aborted", why); !s)
      return RequestError{"store_error", s.error()};
    return std::nullopt;
  }
  return RequestError{"invalid_state", "job " + std::to_string(job) + " is " + rec->state +
                                           "; only queued or running jobs can be aborted"};
}

RequestResult Runner::resume(long job) {
  auto rec = store_.job(job);
  if (!rec) return RequestError{"not_found", "no job " + std::to_string(job)};
  if (rec->state != "interrupted" && rec->state != "failed" && rec->state != "aborted")
    return RequestError{"invalid_state", "job " + std::to_string(job) + " is " + rec->state +
                                             "; only interrupted, failed or aborted jobs resume"};
  if (auto s = store_.set_state(job, "queued", "resumed"); !s)
    return RequestError{"store_error", s.error()};
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(job);
  }
  cv_.notify_all();
  emit({{"event", "state"}, {"job", job}, {"state", "queued"}, {"reason", "resumed"}});
  return std::nullopt;
}

RequestResult Runner::estop() {
  {
    std::lock_guard lock(mutex_);
    if (progress_.state != "idle") {
      abort_reason_ = "emergency stop";
      abort_ = true;
    }
  }
  cv_.notify_all();
  auto s = estop_fn_ ? estop_fn_() : drivers::Status(std::monostate{});
  emit({{"event", "alarm"}, {"alarm", "emergency_stop"}, {"ok", static_cast<bool>(s)}});
  if (!s) return RequestError{"device_error", s.error().message};
  return std::nullopt;
}

nlohmann::json Runner::status() const {
  std::lock_guard lock(mutex_);
  nlohmann::json j;
  j["turntable"] = {{"connected", table_ready_}};
  if (!table_error_.empty()) j["turntable"]["error"] = table_error_;
  if (last_attitude_)
    j["turntable"]["attitude_deg"] = {{"yaw", last_attitude_->yaw_deg},
                                      {"pitch", last_attitude_->pitch_deg},
                                      {"roll", last_attitude_->roll_deg}};
  j["magnetometer"] = {{"connected", magnetometer_ready_}, {"driver", config_.magnetometer.driver}};
  if (!magnetometer_error_.empty()) j["magnetometer"]["error"] = magnetometer_error_;
  nlohmann::json p = progress_json(progress_);
  if (progress_.job) p["job"] = progress_.job;
  j["current"] = p;
  j["queued"] = std::vector<long>(queue_.begin(), queue_.end());
  return j;
}

bool Runner::ensure_devices() {
  bool t, m;
  {
    std::lock_guard lock(mutex_);
    t = table_ready_;
    m = magnetometer_ready_;
  }
  std::string terr, merr;
  if (!t) {
    auto s = table_.configure();
    if (s) s = table_.activate();
    t = static_cast<bool>(s);
    if (!s) terr = s.error().message;
  }
  if (!m) {
    auto s = magnetometer_.open();
    if (s) s = magnetometer_.configure();
    m = static_cast<bool>(s);
    if (!s) merr = s.error().message;
  }
  std::lock_guard lock(mutex_);
  table_ready_ = t;
  magnetometer_ready_ = m;
  table_error_ = terr;
  magnetometer_error_ = merr;
  return t && m;
}

void Runner::thread_main() {
  while (true) {
    long job = 0;
    {
      std::unique_lock lock(mutex_);
      cv_.wait_for(lock, std::chrono::milliseconds(500),
                   [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      if (!queue_.empty()) {
        job = queue_.front();
        queue_.pop_front();
      }
    }
    if (!job) {
      // Idle: keep the link (and the table's heartbeat watchdog) alive, reconnect if needed.
      bool ready;
      {
        std::lock_guard lock(mutex_);
        ready = table_ready_;
      }
      if (ready) {
        auto st = table_.read_state();
        std::lock_guard lock(mutex_);
        if (st)
          last_attitude_ = st->attitude();
        else {
          table_ready_ = false;
          table_error_ = st.error().message;
        }
      }
      if (ready)
        (void)table_.heartbeat();
      else
        ensure_devices();
      continue;
    }
    run_job(job);
  }
}

bool Runner::wait_interruptible(double seconds) {
  std::unique_lock lock(mutex_);
  cv_.wait_for(lock, std::chrono::duration<double>(seconds), [&] { return abort_.load(); });
  return !abort_;
}

void Runner::run_job(long id) {
  auto rec = store_.job(id);
  if (!rec) return;
  {
    // Under the lock, and not once stopping: a stop() that came just before must not be undone
    // (the job would then wait for an operator while stop() waits for the thread).
    std::lock_guard lock(mutex_);
    if (stopping_) return;
    abort_ = false;
  }
  auto fail = [&](const std::string& state, const std::string& reason) {
    (void)table_.halt();
    (void)store_.set_state(id, state, reason);
    {
      std::lock_guard lock(mutex_);
      progress_ = Progress{};
    }
    emit({{"event", "state"}, {"job", id}, {"state", state}, {"reason", reason}});
  };
  Schedules none;
  auto spec = parse_job_spec(nlohmann::json::parse(rec->spec), none, config_);
  if (!spec) return fail("failed", "stored spec no longer valid: " + spec.error());
  set_progress(
      [&](Progress& p) {
        p = Progress{};
        p.job = id;
        p.state = "running";
        p.reason = "connecting to the devices";
      },
      "state");
  if (auto s = store_.set_state(id, "running", ""); !s) return fail("failed", s.error());
  if (!ensure_devices()) {
    std::string why = "devices unavailable:";
    {
      std::lock_guard lock(mutex_);
      if (!table_error_.empty()) why += " " + table_error_;
      if (!magnetometer_error_.empty())
        why += (table_error_.empty() ? " " : "; ") + magnetometer_error_;
    }
    return fail("failed", why);
  }
  if (auto f = run_sessions(id, *spec)) return fail(f->aborted ? "aborted" : "failed", f->reason);
  if (auto f = fit_and_report(id, *spec)) return fail("failed", f->reason);
  (void)store_.set_state(id, "done", "");
  {
    std::lock_guard lock(mutex_);
    progress_ = Progress{};
  }
  emit({{"event", "state"}, {"job", id}, {"state", "done"}});
}

std::optional<Runner::JobFailure> Runner::run_sessions(long id, const JobSpec& spec) {
  std::set<std::tuple<std::string, std::string, int>> done;
  for (const auto& p : store_.poses(id)) done.insert({p.session, p.phase, p.pose});
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    // The operator step: the rig cannot know whether the block is on the probe.
    (void)store_.set_state(id, "awaiting_operator", prompt_for(kind));
    // The flag is cleared under the same lock that publishes the prompt: a CONFIRM sent the
    // moment the event arrives must not be wiped out afterwards.
    set_progress(
        [&](Progress& p) {
          confirmed_ = false;
          p.state = "awaiting_operator";
          p.session = session;
          p.phase.clear();
          p.num_poses = 0;
          p.reason.clear();
          p.prompt = prompt_for(kind);
        },
        "operator");
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [&] { return confirmed_ || abort_.load(); });
      if (abort_) return JobFailure{abort_reason_, true};
    }
    (void)store_.set_state(id, "running", "");
    for (const char* phase : {"calibration", "validation"}) {
      const auto& list = std::string(phase) == "calibration" ? spec.attitudes : spec.validation;
      for (size_t k = 0; k < list.size(); ++k) {
        if (done.count({session, phase, static_cast<int>(k)}))
          continue;  // measured before an interruption
        set_progress([&](Progress& p) {
          p.state = "running";
          p.prompt.clear();
          p.phase = phase;
          p.pose = static_cast<int>(k) + 1;
          p.num_poses = static_cast<int>(list.size());
        });
        if (auto f = measure_pose(id, session, phase, static_cast<int>(k), list[k], spec)) return f;
        if (abort_) return JobFailure{abort_reason_, true};
      }
    }
  }
  return std::nullopt;
}

std::optional<Runner::JobFailure> Runner::measure_pose(long id, const std::string& session,
                                                       const std::string& phase, int k,
                                                       const Attitude& target,
                                                       const JobSpec& spec) {
  const std::string where = session + " " + phase + " pose " + std::to_string(k + 1);
  set_progress([&](Progress& p) { p.reason = "moving"; });
  // A move that failed on the link is issued again (the driver has already reconnected with
  // backoff); a fault of the table itself (axis fault, stuck, limit, e-stop, heartbeat) is not.
  const int attempts = config_.turntable.pose_attempts;
  auto st = table_.move_to(target);
  for (int attempt = 1; !st && attempt < attempts && is_link_error(st.error().code) && !abort_;
       ++attempt) {
    const std::string why =
        std::string(drivers::to_string(st.error().code)) + ": " + st.error().message;
    spdlog::warn("{}: re-issuing the pose ({} of {}) after {}", where, attempt + 1, attempts, why);
    set_progress([&](Progress& p) { p.reason = "re-issuing the move after " + why; });
    st = table_.move_to(target);
  }
  if (!st) {
    if (st.error().code == drivers::DeviceErrc::cancelled) return JobFailure{abort_reason_, true};
    std::lock_guard lock(mutex_);
    table_ready_ = st.error().code != drivers::DeviceErrc::connection_lost &&
                   st.error().code != drivers::DeviceErrc::not_connected;
    const bool retried = is_link_error(st.error().code) && attempts > 1;
    return JobFailure{
        where + ": " + std::string(drivers::to_string(st.error().code)) + ": " +
        st.error().message +
        (retried ? " (the move was issued " + std::to_string(attempts) + " times)" : "")};
  }
  {
    std::lock_guard lock(mutex_);
    last_attitude_ = st->attitude();
  }
  set_progress([&](Progress& p) { p.reason = "settling"; });
  if (!wait_interruptible(spec.settle_s)) return JobFailure{abort_reason_, true};
  set_progress([&](Progress& p) { p.reason = "sampling"; });
  const double t_start = now_s();
  // A reading burst spoilt by silence, garbage, spikes or a dropped link is measured again
  // (the driver resynchronises or reconnects first), up to magnetometer.pose_attempts in all.
  std::string last_error;
  const int mag_attempts = config_.magnetometer.pose_attempts;
  bool link_broken = false;
  for (int attempt = 0; attempt < mag_attempts && !abort_; ++attempt) {
    if (attempt > 0) {
      spdlog::warn("{}: re-sampling ({} of {}) after {}", where, attempt + 1, mag_attempts,
                   last_error);
      set_progress([&](Progress& p) { p.reason = "re-sampling after " + last_error; });
    }
    if (link_broken) {  // reconnect before sampling again
      magnetometer_.close();
      auto s = magnetometer_.open();
      if (s) s = magnetometer_.configure();
      if (!s) {
        last_error = "reconnecting: " + std::string(drivers::to_string(s.error().code)) + ": " +
                     s.error().message;
        if (!wait_interruptible(0.2 * (attempt + 1))) break;
        continue;
      }
      link_broken = false;
      spdlog::info("{}: magnetometer reconnected", where);
    }
    auto r = magnetometer_.read(spec.samples_per_pose, spec.discard_per_pose,
                                config_.magnetometer.read_timeout);
    if (!r) {
      last_error = std::string(drivers::to_string(r.error().code)) + ": " + r.error().message;
      using drivers::DeviceErrc;
      link_broken = r.error().code == DeviceErrc::connection_lost ||
                    r.error().code == DeviceErrc::not_connected ||
                    r.error().code == DeviceErrc::io_error;
      continue;
    }
    std::vector<Vec3> fields;
    for (const auto& s : *r) fields.push_back(s.field_nT);
    const auto stats = robust_pose_statistics(fields, magnetometer_.resolution_nT());
    if (stats.kept * 2 < static_cast<int>(fields.size())) {
      last_error = std::to_string(fields.size() - static_cast<size_t>(stats.kept)) + " of " +
                   std::to_string(fields.size()) + " readings were spikes";
      continue;
    }
    PoseRecord rec;
    rec.job = id;
    rec.session = session;
    rec.phase = phase;
    rec.pose = k;
    rec.target = target;
    rec.actual = st->attitude();
    rec.mean_nT = stats.mean_nT;
    rec.spread_nT = stats.spread_nT;
    rec.num_samples = stats.kept;
    rec.num_rejected = static_cast<int>(fields.size()) - stats.kept;
    rec.t_start = t_start;
    rec.t_end = now_s();
    std::vector<SampleRecord> samples;
    for (size_t i = 0; i < r->size(); ++i)
      samples.push_back({std::chrono::duration<double>((*r)[i].time.time_since_epoch()).count(),
                         fields[i], stats.rejected[i]});
    if (auto s = store_.add_pose(rec, samples); !s) return JobFailure{where + ": " + s.error()};
    emit({{"event", "pose"},
          {"job", id},
          {"session", session},
          {"phase", phase},
          {"pose", k + 1},
          {"field_nT", {rec.mean_nT.x(), rec.mean_nT.y(), rec.mean_nT.z()}},
          {"total_nT", rec.mean_nT.norm()},
          {"samples", rec.num_samples},
          {"rejected", rec.num_rejected}});
    return std::nullopt;
  }
  if (link_broken) {  // the next job reconnects first
    std::lock_guard lock(mutex_);
    magnetometer_ready_ = false;
    magnetometer_error_ = last_error;
  }
  if (abort_) return JobFailure{abort_reason_, true};
  return JobFailure{where + ": magnetometer: " + last_error + " (sampled " +
                    std::to_string(mag_attempts) + " times)"};
}

std::optional<Runner::JobFailure> Runner::fit_and_report(long id, const JobSpec& spec) {
  (void)store_.set_state(id, "fitting", "");
  set_progress(
      [&](Progress& p) {
        p.state = "fitting";
        p.reason.clear();
        p.num_poses = 0;
      },
      "state");
  std::map<std::string, std::vector<Observation>> calibration, validation;
  for (const auto& p : store_.poses(id)) {
    Observation o;
    o.field_nT = p.mean_nT;
    o.attitude = p.actual;
    o.num_samples = p.num_samples;
    o.spread_nT = p.spread_nT;
    o.pose = p.pose;
    (p.phase == "calibration" ? calibration : validation)[p.session].push_back(o);
  }
  nlohmann::json result;
  std::map<std::string, Calibration> fits;
  std::optional<double> reference =
      spec.reference_field_nT ? spec.reference_field_nT : config_.site_field_nT;
  for (SessionKind kind : spec.sessions) {
    const std::string session(to_string(kind));
    FitOptions opt;
    opt.method = spec.method;
    opt.reference_field_nT = reference;
    if (kind == SessionKind::with_iron && fits.count("without_iron"))
      opt.reference_field_nT =
          fits.at("without_iron").field_nT;  // the sensor alone is the reference
    auto cal = fit(calibration[session], opt);
    if (!cal)
      return JobFailure{"fit of " + session + ": " + std::string(to_string(cal.error().code)) +
                        ": " + cal.error().message};
    fits[session] = *cal;
    result["sessions"][session] = protocol::to_json(*cal);
  }
  if (fits.count("without_iron") && fits.count("with_iron") &&
      !validation["without_iron"].empty()) {
    auto table = compare_sessions(fits.at("without_iron"), fits.at("with_iron"),
                                  validation["without_iron"], validation["with_iron"]);
    if (table) result["comparison"] = protocol::to_json(*table);
  }
  if (auto s = store_.set_result(id, result.dump()); !s) return JobFailure{s.error()};
  return std::nullopt;
}

}  // namespace magrig::daemon
