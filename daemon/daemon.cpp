#include "daemon/daemon.hpp"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <limits>
#include <set>
#include <thread>

#include "daemon/journal_log.hpp"
#include "daemon/plan_request.hpp"
#include "daemon/service_manager.hpp"
#include "daemon/session_time.hpp"
#include "protocol/fit_json.hpp"
#include "protocol/json_reader.hpp"
#include "report/job_report.hpp"

namespace magrig::daemon {

namespace asio = boost::asio;

namespace {

std::vector<drivers::Magnetometer*> device_pointers(
    const std::vector<std::unique_ptr<drivers::Magnetometer>>& devices) {
  std::vector<drivers::Magnetometer*> out;
  for (const auto& d : devices) out.push_back(d.get());
  return out;
}

// An event in the log: at the priority its news has (a job that ended failed or aborted, an
// alarm, a reset that failed: warning), with its job, session, phase and pose as the journal's
// fields.
void log_event(const nlohmann::json& e) {
  const std::string kind = e.value("event", "");
  const auto state = protocol::parse_job_state(e.value("state", ""));
  const bool bad =
      (kind == "state" && state && protocol::run_ended(*state) && *state != JobState::done) ||
      kind == "alarm" || (kind == "reset" && !e.value("ok", false));
  const LogScope scope({.job = e.value("job", 0L),
                        .session = e.value("session", ""),
                        .phase = e.value("phase", ""),
                        .pose = e.value("pose", 0)});
  spdlog::log(bad ? spdlog::level::warn : spdlog::level::info, "{}", e.dump());
}

}  // namespace

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// The emergency stop has its own thread and its own table (a connection of its own, made by the
// driver), so it is not queued behind a move that the runner's thread is blocked in. It only
// stops: it connects (if it must) and sends the driver's e-stop, never the table's
// configuration; one `alarm` event per request, sent after the stop with its real outcome.
class EstopWorker {
 public:
  EstopWorker(std::unique_ptr<drivers::Turntable> table, std::function<void(nlohmann::json)> sink)
      : table_(std::move(table)), sink_(std::move(sink)) {
    thread_ = std::thread([this] { loop(); });
  }
  ~EstopWorker() {
    {
      std::lock_guard lock(m_);
      stop_ = true;
    }
    cv_.notify_all();
    thread_.join();
  }
  void request() {
    {
      std::lock_guard lock(m_);
      ++pending_;
    }
    cv_.notify_all();
  }

 private:
  void loop() {
    std::unique_lock lock(m_);
    while (true) {
      cv_.wait(lock, [&] { return stop_ || pending_ > 0; });
      if (stop_) return;
      --pending_;
      lock.unlock();
      auto s = table_->emergency_stop();  // connects by itself when there is no link yet
      auto e = protocol::event("alarm", unix_now(), {{"alarm", "emergency_stop"}, {"ok", bool(s)}});
      if (!s) e["error"] = s.error().message;
      sink_(e);
      lock.lock();
    }
  }
  std::unique_ptr<drivers::Turntable> table_;
  std::function<void(nlohmann::json)> sink_;
  std::mutex m_;
  std::condition_variable cv_;
  int pending_ = 0;
  bool stop_ = false;
  std::thread thread_;
};

Daemon::Daemon(asio::io_context& io, config::DaemonConfig config, AccessPolicy access,
               std::unique_ptr<Store> store, Schedules schedules)
    : io_(io),
      config_(std::move(config)),
      access_(std::move(access)),
      store_(std::move(store)),
      schedules_(std::make_shared<const Schedules>(std::move(schedules))) {
  table_ = config_.turntable.device->make();
  for (const auto& m : config_.magnetometers) magnetometers_.push_back(m.device->make());
  // Events come from the runner's and the e-stop worker's threads; the API lives on the io thread.
  if (config_.replication.enabled && !store_->read_only()) {
    const auto& r = config_.replication;
    ReplicatorOptions o;
    o.pg = {r.conninfo, r.password_file,     "magrigd " + config_.rig_id,
            false,      r.connect_timeout_s, r.statement_timeout_s,
            {}};
    o.rig_id = config_.rig_id;
    o.max_backlog_jobs = r.max_backlog_jobs;
    o.retry_initial_s = r.retry_initial_s;
    o.retry_max_s = r.retry_max_s;
    replicator_ = std::make_unique<Replicator>(*store_, std::move(o));
  }
  auto sink = [this](nlohmann::json e) {
    if (e.value("event", "") != "progress") log_event(e);
    // A job that ended is delivered now, not at the next look at the outbox.
    if (replicator_ && e.value("event", "") == "state") replicator_->wake();
    if (metrics_ && e.value("event", "") == "sensor_failed") metrics_->sensor_failed();
    asio::post(io_, [this, e] {
      if (server_) server_->broadcast(e);
    });
  };
  estop_ = std::make_unique<EstopWorker>(config_.turntable.device->make(), sink);
  runner_ = std::make_unique<Runner>(
      config_, *store_, *table_, device_pointers(magnetometers_), [this] { estop_->request(); },
      sink);
  fit_worker_ = std::make_unique<Worker>(kFitQueue);
  plan_worker_ = std::make_unique<Worker>(kPlanQueue);
  request_worker_ = std::make_unique<Worker>(kRequestQueue);
  server_ = std::make_unique<ApiServer>(
      io_, config_.api.max_request_bytes, config_.api.max_queued_messages,
      config_.api.max_queued_bytes, config_.api.client_stall, config_.api.max_clients,
      config_.api.idle_timeout,
      [this](protocol::Request& r, ClientInfo& c) { return handle(r, c); });
  server_->set_control_check([this](const ClientInfo& c) {
    return !control_refusal(access_, c.listener, c.peer, "SUBMIT", /*control=*/true, nullptr);
  });
}

Daemon::~Daemon() {
  stop();
  // Before the server and the store: a task that ends posts its reply to the io loop.
  fit_worker_.reset();
  plan_worker_.reset();
  request_worker_.reset();
  if (server_) server_->close();
}

Result<std::monostate, std::string> Daemon::start() {
  started_ = unix_now();
  // A socket systemd passed under `name`, else our own at `path` (none when empty). Sets `where`
  // to where it listens ("" for none); returns the error, if any.
  auto open_unix = [&](const char* name, const std::string& path, const char* key, Listener kind,
                       unsigned mode, std::string& where) -> std::optional<std::string> {
    if (const int fd = ServiceManager::activated_socket(name); fd >= 0) {
      if (auto s = server_->adopt_unix(fd, kind); !s) return s.error();
      where = std::string("the socket passed by systemd (") + name + ")";
    } else if (!path.empty()) {
      if (auto s = server_->listen_unix(path, kind, mode,
                                        kind == Listener::control_unix ? access_.control_gid : -1);
          !s)
        return std::string(key) + " " + s.error();
      where = path;
    }
    return std::nullopt;
  };
  if (auto e = open_unix("api", config_.api.unix_socket, "api.unix_socket", Listener::control_unix,
                         0660, listening_on_))
    return *e;
  spdlog::info("control commands: uid 0, the daemon's user and group {}", access_.group_name);
  std::string read_only;
  if (auto e = open_unix("api-ro", config_.api.read_only_socket, "api.read_only_socket",
                         Listener::read_only_unix, 0666, read_only))
    return *e;
  if (!read_only.empty()) spdlog::info("listening read-only on {}", read_only);
  if (config_.api.tcp_enabled) {
    auto port = server_->listen_tcp(config_.api.tcp_address, config_.api.tcp_port);
    if (!port) return port.error();
    spdlog::info("listening on tcp {}:{} ({})", config_.api.tcp_address, *port,
                 access_.tcp_token.empty() ? "read-only" : "control with the token");
  }
  if (!config_.metrics_textfile.empty()) {
    MetricsSources src;
    src.rig = [this] { return runner_->status(); };
    src.replication = [this] {
      return replicator_ ? replicator_->status() : nlohmann::json{{"enabled", false}};
    };
    src.clients = [this] { return clients_seen_.load(); };
    src.store = store_.get();
    auto m = Metrics::start(config_.metrics_textfile, config_.metrics_interval_s, std::move(src));
    if (!m) return m.error();
    metrics_ = std::move(m.value());
    store_->set_pose_observer(
        [m = metrics_.get()](const PoseRecord& p, std::size_t n) { m->pose_stored(p, n); });
    spdlog::info("metrics written to {} every {} s", config_.metrics_textfile,
                 config_.metrics_interval_s);
  }
  runner_->start();
  if (replicator_) replicator_->start();
  beat_io();
  // The table's watchdog is fed while the io loop and the runner both show signs of life.
  keepalive_ = std::make_unique<Keepalive>(
      *table_, keepalive_period(config_.turntable.rig().heartbeat_timeout),
      [this] { return stalled(); });
  spdlog::info("listening on {}", listening_on_);
  return std::monostate{};
}

// The io loop's sign of life: a timer on the loop itself.
void Daemon::beat_io() {
  io_liveness_.beat();
  if (server_) clients_seen_ = server_->clients();  // for the metrics' thread
  io_timer_.expires_after(std::chrono::milliseconds(100));
  io_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec) beat_io();
  });
}

std::string Daemon::stalled() const {
  constexpr auto kStale = std::chrono::seconds(1);
  if (!io_liveness_.alive(kStale))
    return "the io loop has not run for " + std::to_string(io_liveness_.silent_s()) + " s";
  if (!runner_->liveness().alive(kStale))
    return "the runner has not reported for " + std::to_string(runner_->liveness().silent_s()) +
           " s";
  return "";
}

// The API stays up until the io loop ends (the destructor closes it), so the job's last events
// still reach the clients that watch.
void Daemon::stop() {
  keepalive_.reset();
  if (runner_) runner_->stop();          // a running job becomes `interrupted`, the table halted
  if (replicator_) replicator_->stop();  // what is not delivered waits in the outbox
  io_timer_.cancel();
}

void Daemon::reload(const config::DaemonConfig& fresh, Schedules schedules) {
  schedules_ = std::make_shared<const Schedules>(std::move(schedules));
  spdlog::set_level(spdlog::level::from_str(fresh.log_level));
  spdlog::info("reloaded schedules ({}) and logging level; other changes need a restart",
               schedules_->size());
}

std::string Daemon::status_line() const {
  const auto s = runner_->status();
  const auto& cur = s.current;
  std::string line;
  if (s.job) {
    line = "job " + std::to_string(s.job) + " " +
           std::string(cur.state ? to_string(*cur.state) : "idle");
    if (!cur.session.empty()) line += ": " + cur.session;
    if (cur.phase) line += " " + std::string(to_string(*cur.phase));
    if (cur.num_poses)
      line += " pose " + std::to_string(cur.pose) + "/" + std::to_string(cur.num_poses);
    if (!cur.prompt.empty()) line += " — " + cur.prompt;
  } else {
    line = "idle";
  }
  if (!s.turntable.faults.empty()) {
    std::string faults;
    for (const auto& f : s.turntable.faults) faults += (faults.empty() ? "" : ", ") + f;
    line += "; turntable latched: " + faults + " (magrigctl reset after checking the rig)";
  }
  if (!s.turntable.connected)
    line +=
        "; turntable not connected" + (s.turntable.error.empty() ? "" : ": " + s.turntable.error);
  for (const auto& m : s.magnetometers)
    if (!m.connected)
      line += "; magnetometer" + (s.magnetometers.size() == 1 ? "" : " " + m.id) +
              " not connected" + (m.error.empty() ? "" : ": " + m.error);
  return line;
}

protocol::PoseEntry Daemon::pose_entry(const PoseRecord& p) {
  return {p.session,   p.phase,       p.pose + 1,     p.actual, p.mean_nT,
          p.spread_nT, p.num_samples, p.num_rejected, p.flags,  p.sensor};
}

nlohmann::json Daemon::job_json(long id, bool with_poses) {
  auto rec = store_->job(id);
  if (!rec) return nullptr;
  protocol::JobEntry e;
  e.job = rec->id;
  e.state = rec->state;
  e.reason = rec->reason;
  e.created = rec->created;
  e.updated = rec->updated;
  e.spec = nlohmann::json::parse(rec->spec);
  e.result = rec->result;
  if (auto unsaved = runner_->unsaved_state(id)) {  // what the store could not take yet
    e.state = unsaved->first;
    e.reason = unsaved->second + " (not yet in the store, which cannot be written: retried)";
  }
  const auto stored = store_->poses(id);
  e.num_poses = stored.size();
  if (with_poses) {
    e.poses.emplace();
    for (const auto& p : stored) e.poses->push_back(pose_entry(p));
  }
  e.samples_stored = store_->count_samples(id);
  return protocol::job_json(e);
}

nlohmann::json Daemon::job_request(const protocol::Request& r, long id) {
  using namespace protocol;
  auto j = job_json(id, r.cls == "REPORT" || (r.cls == "JOB" && r.body.value("poses", true)));
  if (j.is_null()) return error(r.id, errc::not_found, "no job " + std::to_string(id));
  if (r.cls == "JOB") return reply(r, "JOB", j);
  if (r.cls == "REPORT") return reply(r, "REPORT", {{"job", id}, {"html", report_html(j, id)}});
  if (r.cls == "POSES") {
    // A page of the poses, so that no reply needs to be huge.
    const auto& b = r.body;
    long offset = 0, limit = 1000;
    for (auto [key, out, max] :
         {std::tuple{"offset", &offset, 1L << 40}, std::tuple{"limit", &limit, 1000L}}) {
      if (!b.contains(key)) continue;
      if (!b[key].is_number_integer() || b[key].get<std::int64_t>() < 0 ||
          b[key].get<std::int64_t>() > max)
        return error(r.id, errc::bad_request,
                     std::string(key) + ": a whole number 0–" + std::to_string(max));
      *out = static_cast<long>(b[key].get<std::int64_t>());
    }
    const auto stored = store_->poses(id);
    std::vector<protocol::PoseEntry> page;
    for (size_t k = static_cast<size_t>(offset);
         k < stored.size() && page.size() < static_cast<size_t>(limit); ++k)
      page.push_back(pose_entry(stored[k]));
    return reply(r, "POSES", protocol::poses_page_json(id, offset, stored.size(), page));
  }
  const auto& b = r.body;
  if (b.contains("raw") && !b["raw"].is_boolean())
    return error(r.id, errc::bad_request, "raw: true or false");
  if (b.value("raw", false)) return export_readings(r, id);
  // EXPORT: the poses as the CSV `magrigctl fit` reads; poses numbered from 1, as in events.
  std::vector<protocol::PoseEntry> poses;
  for (const auto& p : store_->poses(id)) poses.push_back(pose_entry(p));
  return reply(r, "EXPORT", protocol::poses_export_json(id, poses));
}

// The job's calibration report (report/job_report.hpp): its readings subsampled to what the
// 3-D view shows, three.js read now (an install without libjs-three still gets the rest).
std::string Daemon::report_html(const nlohmann::json& job, long id) {
  report::ReportInput in;
  in.job = job;
  const long total = store_->count_samples(id);
  const long stride = std::max(1L, (total + static_cast<long>(report::kMaxReportPoints) - 1) /
                                       static_cast<long>(report::kMaxReportPoints));
  long after = 0, seen = 0;
  while (true) {
    const auto page = store_->readings(id, after, protocol::kMaxReadingsPerPage);
    for (const auto& x : page)
      if (seen++ % stride == 0)
        in.readings.push_back(
            {x.session, std::string(to_string(x.phase)), x.sensor, x.field_nT, x.rejected});
    if (static_cast<long>(page.size()) < protocol::kMaxReadingsPerPage) break;
    after = page.back().rowid;
  }
  in.site = {{"inclination_deg", config_.site_inclination_deg},
             {"declination_deg", config_.site_declination_deg}};
  if (config_.site_field_nT) in.site["field_nT"] = *config_.site_field_nT;
  if (auto three = protocol::read_regular_file(config_.report_three_js, 16u << 20))
    in.three_js = std::move(three->text);
  else
    in.three_js_missing = three.error() + " (report.three_js; Debian's libjs-three provides it)";
  in.generator = std::string("magrigd ") + protocol::kRelease;
  in.generated_unix_s = unix_now();
  return report::render_report(in);
}

// EXPORT with `raw`: every stored reading, a page at a time (a page stays far below a client's
// output limit, api.max_queued_bytes), the next page after the cursor `next`.
nlohmann::json Daemon::export_readings(const protocol::Request& r, long id) {
  using namespace protocol;
  const auto& b = r.body;
  long after = 0, limit = kMaxReadingsPerPage;
  for (auto [key, out, min, max] : {std::tuple{"after", &after, 0L, 1L << 62},
                                    std::tuple{"limit", &limit, 1L, kMaxReadingsPerPage}}) {
    if (!b.contains(key)) continue;
    if (!b[key].is_number_integer() || b[key].get<std::int64_t>() < min ||
        b[key].get<std::int64_t>() > max)
      return error(
          r.id, errc::bad_request,
          std::string(key) + ": a whole number " + std::to_string(min) + "–" + std::to_string(max));
    *out = static_cast<long>(b[key].get<std::int64_t>());
  }
  std::string format = "csv";
  if (b.contains("format")) format = b["format"].is_string() ? b["format"].get<std::string>() : "?";
  if (format != "csv" && format != "json")
    return error(r.id, errc::bad_request, "format: csv or json");
  // One more than the page: whether another page follows, without a second query.
  auto rows = store_->readings(id, after, limit + 1);
  const bool more = static_cast<long>(rows.size()) > limit;
  if (more) rows.pop_back();
  ReadingsPage page;
  page.job = id;
  page.total = store_->count_samples(id);
  page.next = rows.empty() ? after : rows.back().rowid;
  page.more = more;
  page.json = format == "json";
  page.csv_header = after == 0;
  for (const auto& x : rows)
    page.readings.push_back(
        {x.session, x.phase, x.pose + 1, x.t, x.actual, x.field_nT, x.rejected, x.sensor});
  return reply(r, "EXPORT", readings_page_json(page));
}

std::string Daemon::busy_message(const std::string& cls) {
  return cls + ": " + std::to_string(kRequestQueue) +
         " requests of other clients are already waiting or running; try again shortly";
}

// The request, moved to where deferred work holds it: its body is freed with the work, on the
// worker, not copied or freed on the io thread.
std::shared_ptr<const protocol::Request> Daemon::own(protocol::Request& r) {
  return std::make_shared<const protocol::Request>(std::move(r));
}

nlohmann::json Daemon::defer(Worker& worker, const protocol::Request& r, ClientInfo& client,
                             std::function<nlohmann::json()> work, const std::string& busy) {
  auto line = std::make_shared<std::string>();
  std::function<void()> timed;
  if (metrics_)
    timed = [m = metrics_.get(), cls = r.cls, t0 = std::chrono::steady_clock::now()] {
      m->request_answered(
          cls, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    };
  const bool queued = worker.try_post(
      [id = r.id, work = std::move(work), line, gone = client.gone] {
        if (gone && *gone) return;  // the client left while this waited
        nlohmann::json out;
        try {
          out = work();
        } catch (const std::exception& e) {  // a bug must not take the worker down
          out = protocol::error(id, protocol::errc::bad_request,
                                std::string("internal error: ") + e.what());
        }
        *line = ApiServer::line(out);
      },
      [line, send = client.deferred_send, timed] {
        if (timed) timed();
        send(std::move(*line));
      });
  if (!queued) return protocol::error(r.id, protocol::errc::busy, busy);
  client.deferred = true;
  return nullptr;
}

nlohmann::json Daemon::fit_request(const protocol::Request& r) {
  using namespace protocol;
  if (!r.body.contains("samples") || !r.body["samples"].is_array())
    return error(r.id, errc::bad_request, "FIT needs \"samples\": a list");
  std::vector<Observation> obs;
  for (size_t i = 0; i < r.body["samples"].size(); ++i) {
    const auto& s = r.body["samples"][i];
    auto num = [&](const char* k) { return s.is_object() && s.contains(k) && s[k].is_number(); };
    if (!num("bx_nT") || !num("by_nT") || !num("bz_nT"))
      return error(r.id, errc::bad_request,
                   "samples[" + std::to_string(i) + "]: needs numbers bx_nT, by_nT, bz_nT");
    Observation o;
    o.field_nT = Vec3(s["bx_nT"].get<double>(), s["by_nT"].get<double>(), s["bz_nT"].get<double>());
    if (num("yaw_deg") && num("pitch_deg") && num("roll_deg"))
      o.attitude = Attitude{s["yaw_deg"].get<double>(), s["pitch_deg"].get<double>(),
                            s["roll_deg"].get<double>()};
    obs.push_back(o);
  }
  FitOptions opt;
  if (r.body.contains("method") && !r.body["method"].is_string())
    return error(r.id, errc::bad_request,
                 "method: must be a string: paper, sphere, diagonal, ellipsoid, vector or auto");
  const auto m = parse_method(r.body.value("method", std::string("ellipsoid")));
  if (!m)
    return error(r.id, errc::bad_request,
                 "method: use paper, sphere, diagonal, ellipsoid, vector or auto");
  opt.method = *m;
  if (r.body.contains("reference_field_nT")) {
    const auto& ref = r.body["reference_field_nT"];
    if (!ref.is_number() || !std::isfinite(ref.get<double>()) || ref.get<double>() <= 0)
      return error(r.id, errc::bad_request, "reference_field_nT: must be a positive number");
    opt.reference_field_nT = ref.get<double>();
  }
  try {
    auto cal = fit(obs, opt);
    if (!cal)
      return error(r.id, errc::fit_error,
                   std::string(to_string(cal.error().code)) + ": " + cal.error().message);
    return reply(r, "FIT", fit_reply_json(*cal));
  } catch (const std::exception& e) {
    return error(r.id, errc::fit_error, std::string("internal error: ") + e.what());
  }
}

}  // namespace magrig::daemon
