#include "daemon/replicator.hpp"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>

#include "fleet/replicate.hpp"
#include "fleet/schema.hpp"

namespace magrig::daemon {
namespace {

double now_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A stored job as the fleet's copy of it: the store's records, its readings paged from the store.
fleet::FleetJob fleet_job(Store& store, const JobRecord& rec, const std::string& rig_id) {
  fleet::FleetJob j;
  j.rig_id = rig_id;
  j.job = rec.id;
  j.state = std::string(protocol::to_string(rec.state));
  j.reason = rec.reason;
  j.created_s = rec.created;
  j.updated_s = rec.updated;
  j.spec_json = rec.spec;
  j.result_json = rec.result;
  const auto spec = nlohmann::json::parse(rec.spec, nullptr, false);
  if (spec.is_object() && spec.contains("schedule_name") && spec["schedule_name"].is_string())
    j.schedule_name = spec["schedule_name"];
  std::set<std::string> sensors;
  for (const auto& p : store.poses(rec.id)) {
    fleet::FleetPose f;
    f.sensor = p.sensor;
    f.session = p.session;
    f.phase = std::string(protocol::to_string(p.phase));
    f.pose = p.pose + 1;  // as JOB and EXPORT number them
    const Attitude* a[2] = {&p.target, &p.actual};
    double* out[2] = {f.target_deg, f.actual_deg};
    for (int k = 0; k < 2; ++k) {
      out[k][0] = a[k]->yaw_deg;
      out[k][1] = a[k]->pitch_deg;
      out[k][2] = a[k]->roll_deg;
    }
    for (int k = 0; k < 3; ++k) f.mean_nT[k] = p.mean_nT[k];
    f.spread_nT = p.spread_nT;
    f.samples = p.num_samples;
    f.rejected = p.num_rejected;
    f.t_start_s = p.t_start;
    f.t_end_s = p.t_end;
    f.flags = p.flags;
    sensors.insert(p.sensor);
    j.poses.push_back(std::move(f));
  }
  if (sensors.size() == 1) j.lone_sensor = *sensors.begin();
  j.num_readings = store.count_samples(rec.id);
  const long id = rec.id;
  j.readings = [&store, id](long after, long limit) {
    std::vector<fleet::FleetReading> out;
    for (const auto& r : store.readings(id, after, limit)) {
      fleet::FleetReading f;
      f.seq = r.rowid;
      f.sensor = r.sensor;
      f.session = r.session;
      f.phase = std::string(protocol::to_string(r.phase));
      f.pose = r.pose + 1;
      f.t_s = r.t;
      for (int k = 0; k < 3; ++k) f.field_nT[k] = r.field_nT[k];
      f.rejected = r.rejected;
      out.push_back(std::move(f));
    }
    return out;
  };
  return j;
}

std::string host_name() {
  char h[256] = {0};
  return ::gethostname(h, sizeof h - 1) == 0 ? h : "";
}

}  // namespace

Replicator::Replicator(Store& store, ReplicatorOptions options)
    : store_(store), opt_(std::move(options)), store_id_(store.identity()) {}

Replicator::~Replicator() {
  stop();
}

void Replicator::start() {
  if (!thread_.joinable()) thread_ = std::thread([this] { run(); });
}

void Replicator::stop() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
    if (db_) db_->interrupt();
    if (setting_up_) setting_up_->interrupt();
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Replicator::wake() {
  {
    std::lock_guard lock(mutex_);
    woken_ = true;
  }
  cv_.notify_all();
}

bool Replicator::wait_s(double seconds) {
  std::unique_lock lock(mutex_);
  cv_.wait_for(lock, std::chrono::duration<double>(seconds), [&] { return stop_ || woken_; });
  woken_ = false;
  return !stop_;
}

void Replicator::failed(const std::string& why, bool drop_connection) {
  std::unique_lock lock(mutex_);
  ++failures_in_row_;
  // Doubling from retry_initial_s up to retry_max_s, less up to a quarter at random: the rigs of
  // a lab that lost the server together do not all come back in the same second.
  const double base = std::min(
      opt_.retry_max_s, opt_.retry_initial_s * std::pow(2.0, std::min(failures_in_row_ - 1, 40)));
  const double wait = base * (1 - 0.25 * std::uniform_real_distribution<>(0, 1)(rng_));
  if (why != last_error_) spdlog::warn("replication: {}; next attempt in {:.1f} s", why, wait);
  last_error_ = why;
  last_error_at_ = now_s();
  next_attempt_at_ = last_error_at_ + wait;
  if (db_ && drop_connection) {
    db_.reset();
    server_ = "disconnected";
  }
}

bool Replicator::connect() {
  fleet::PgSettings settings = opt_.pg;
  settings.cancelled = [this] {
    std::lock_guard lock(mutex_);
    return stop_;
  };
  auto c = fleet::PgConnection::open(settings);
  if (!c) {
    failed(c.error());
    return false;
  }
  {  // stop() shuts it too while the schema is checked
    std::lock_guard lock(mutex_);
    setting_up_ = c.value().get();
    if (stop_) setting_up_->interrupt();
  }
  struct Done {
    Replicator* r;
    ~Done() {
      std::lock_guard lock(r->mutex_);
      r->setting_up_ = nullptr;
    }
  } done{this};
  auto v = fleet::migrate(*c.value());
  if (!v) {
    failed(v.error());
    return false;
  }
  if (auto claim = fleet::claim_rig(*c.value(), opt_.rig_id, store_id_, host_name()); !claim) {
    failed(claim.error());
    return false;
  }
  if (auto ended = fleet::end_orphaned_sessions(*c.value(), opt_.pg.application_name);
      ended && ended.value() > 0)
    spdlog::warn(
        "replication: ended {} earlier session(s) of this rig the server still kept (a "
        "connection given up on may hold a delivery's locks)",
        ended.value());
  std::lock_guard lock(mutex_);
  if (stop_) return false;
  schema_version_ = v.value();
  server_ = "connected (PostgreSQL " + c.value()->server_version() + ")";
  db_ = std::move(c.value());
  spdlog::info("replication: {} as rig {}; fleet schema {}", server_, opt_.rig_id, schema_version_);
  return true;
}

Replicator::Outcome Replicator::deliver(const OutboxEntry& e) {
  auto rec = store_.job(e.job);
  if (!rec) {  // gone from the store (it never should be): nothing to deliver
    (void)store_.outbox_delivered(e.job, e.queued);
    return Outcome::delivered;
  }
  const auto copy = fleet_job(store_, *rec, opt_.rig_id);
  auto d = fleet::replicate(*db_, copy);
  if (!d) {
    (void)store_.outbox_failed(e.job, d.error());
    if (db_->ok()) {
      // The server is there but refused this job (its data, a constraint): the others go on,
      // this one is tried again after them (the outbox serves the fewest attempts first).
      std::lock_guard lock(mutex_);
      if (d.error() != last_error_) spdlog::error("replication: {}", d.error());
      last_error_ = d.error();
      last_error_at_ = now_s();
      return Outcome::job_refused;
    }
    failed(d.error());
    return Outcome::connection_lost;
  }
  if (auto s = store_.outbox_delivered(e.job, e.queued); !s)
    spdlog::error("replication: job {} delivered but {}: it will be delivered again", e.job,
                  s.error());
  std::lock_guard lock(mutex_);
  ++delivered_;
  if (d.value().deliveries > 1) ++redelivered_;
  last_success_at_ = now_s();
  failures_in_row_ = 0;
  spdlog::debug("replication: job {} ({}) delivered: {} poses, {} readings{}", e.job, e.state,
                d.value().poses, d.value().readings,
                d.value().deliveries > 1
                    ? ", again (delivery " + std::to_string(d.value().deliveries) + ")"
                    : "");
  return Outcome::delivered;
}

void Replicator::run() {
  while (true) {
    {
      std::lock_guard lock(mutex_);
      if (stop_) return;
    }
    // The bound holds while the server is away too: that is when the backlog grows.
    const OutboxBound bound = store_.outbox_bound(opt_.max_backlog_jobs);
    for (long id : bound.set_aside)
      spdlog::error(
          "replication: job {} set aside, not delivered for now: more than {} jobs wait "
          "(replication.max_backlog_jobs); it stays in the store and is taken up again, oldest "
          "first, once fewer wait",
          id, opt_.max_backlog_jobs);
    for (long id : bound.readmitted)
      spdlog::info("replication: job {}, set aside earlier, is taken up again", id);
    if (const double left = next_attempt_at_ - now_s(); left > 0) {
      if (!wait_s(left)) return;
      continue;
    }
    if (!db_ && !connect()) continue;
    const auto batch = store_.outbox(64);
    if (batch.empty()) {
      if (!wait_s(opt_.idle_poll_s)) return;
      continue;
    }
    int refused = 0;
    for (const auto& e : batch) {
      {
        std::lock_guard lock(mutex_);
        if (stop_) return;
      }
      const Outcome o = deliver(e);
      if (o == Outcome::connection_lost) break;
      if (o == Outcome::job_refused) ++refused;
    }
    // Every job of the pass refused: wait as after a failure before the next.
    if (refused == static_cast<int>(batch.size())) {
      std::string why;
      {
        std::lock_guard lock(mutex_);
        why = last_error_;
      }
      failed(why, false);
    }
  }
}

nlohmann::json Replicator::status() const {
  const OutboxStats st = store_.outbox_stats();
  std::lock_guard lock(mutex_);
  const double now = now_s();
  nlohmann::json j{{"enabled", true},
                   {"rig_id", opt_.rig_id},
                   {"conninfo", opt_.pg.conninfo},
                   {"server", server_.empty() ? "not yet connected" : server_},
                   {"backlog", st.pending},
                   {"delivered", delivered_},
                   {"redelivered", redelivered_}};
  if (schema_version_) j["schema_version"] = schema_version_;
  if (st.oldest) {
    j["oldest"] = {{"job", st.oldest->job},
                   {"state", st.oldest->state},
                   {"age_s", std::max(0.0, now - st.oldest->queued)},
                   {"attempts", st.oldest->attempts}};
  }
  if (st.set_aside) {
    j["set_aside"] = st.set_aside;
    j["set_aside_jobs"] = st.set_aside_jobs;
  }
  if (last_success_at_ > 0) j["last_success"] = last_success_at_;
  if (!last_error_.empty()) {
    j["last_error"] = last_error_;
    j["last_error_at"] = last_error_at_;
  }
  if (next_attempt_at_ > now) j["next_attempt_in_s"] = next_attempt_at_ - now;
  return j;
}

}  // namespace magrig::daemon
