#include "daemon/metrics.hpp"

#include <prometheus/collectable.h>
#include <prometheus/counter.h>
#include <prometheus/histogram.h>
#include <prometheus/registry.h>
#include <prometheus/text_serializer.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

namespace magrig::daemon {
namespace {

using prometheus::ClientMetric;
using prometheus::MetricFamily;
using prometheus::MetricType;

MetricFamily family(const char* name, const char* help, MetricType type = MetricType::Gauge) {
  MetricFamily f;
  f.name = name;
  f.help = help;
  f.type = type;
  return f;
}

void add(MetricFamily& f, double value, std::vector<ClientMetric::Label> labels = {}) {
  ClientMetric m;
  m.label = std::move(labels);
  if (f.type == MetricType::Counter)
    m.counter.value = value;
  else
    m.gauge.value = value;
  f.metric.push_back(std::move(m));
}

}  // namespace

// What is read at each scrape: the store's jobs, the runner's rig and job, the last fit, the
// replication, the API's clients.
struct Metrics::Scraped : prometheus::Collectable {
  MetricsSources src;
  std::vector<MetricFamily> Collect() const override {
    std::vector<MetricFamily> out;
    if (src.store) {
      auto jobs = family("magrig_jobs", "jobs in the store, by state");
      for (const auto& [state, n] : src.store->count_jobs_by_state())
        add(jobs, static_cast<double>(n), {{"state", state}});
      out.push_back(std::move(jobs));
      auto residual = family("magrig_fit_residual_rms_nanotesla",
                             "the latest done job's fit: residual RMS, by sensor and session");
      auto noise = family("magrig_fit_noise_nanotesla",
                          "the latest done job's fit: reading noise, by sensor and session");
      long latest = 0;
      for (const auto& j : src.store->jobs())
        if (j.state == JobState::done) latest = std::max(latest, j.id);
      if (latest)
        if (auto rec = src.store->job(latest)) {
          const auto result = nlohmann::json::parse(rec->result, nullptr, false);
          for (const auto& one : protocol::sensor_results(result, "m0")) {
            const auto sessions = one.result->find("sessions");
            if (sessions == one.result->end() || !sessions->is_object()) continue;
            for (auto it = sessions->begin(); it != sessions->end(); ++it) {
              std::vector<ClientMetric::Label> l{
                  {"job", std::to_string(latest)}, {"sensor", one.sensor}, {"session", it.key()}};
              if (it->contains("residual_rms_nT") && (*it)["residual_rms_nT"].is_number())
                add(residual, (*it)["residual_rms_nT"].get<double>(), l);
              if (it->contains("noise_nT") && (*it)["noise_nT"].is_number())
                add(noise, (*it)["noise_nT"].get<double>(), l);
            }
          }
        }
      out.push_back(std::move(residual));
      out.push_back(std::move(noise));
    }
    if (src.rig) {
      const protocol::RigEntry r = src.rig();
      auto job = family("magrig_current_job", "the job being run (0: none)");
      add(job, static_cast<double>(r.job));
      auto done = family("magrig_current_job_poses_done", "poses measured of the current job");
      add(done, r.current.poses_done);
      auto total = family("magrig_current_job_poses_total", "poses the current job measures");
      add(total, r.current.poses_total);
      auto queued = family("magrig_jobs_queued", "jobs waiting for the rig");
      add(queued, static_cast<double>(r.queued.size()));
      auto connected = family("magrig_device_connected", "1 while the device's link is up");
      auto connects = family("magrig_device_connects_total",
                             "successful connects since magrigd started (reconnects: less one)",
                             MetricType::Counter);
      add(connected, r.turntable.connected, {{"device", "turntable"}});
      add(connects, static_cast<double>(r.turntable.connects), {{"device", "turntable"}});
      for (const auto& m : r.magnetometers) {
        add(connected, m.connected, {{"device", "magnetometer"}, {"sensor", m.id}});
        add(connects, static_cast<double>(m.connects),
            {{"device", "magnetometer"}, {"sensor", m.id}});
      }
      auto faults = family("magrig_turntable_fault", "1 for each fault the table has latched");
      for (const auto& f : r.turntable.faults) add(faults, 1, {{"fault", f}});
      auto estop = family("magrig_turntable_estop", "1 while the emergency stop holds");
      add(estop, r.turntable.estop);
      for (auto* f : {&job, &done, &total, &queued, &connected, &connects, &faults, &estop})
        out.push_back(std::move(*f));
    }
    if (src.replication) {
      const nlohmann::json r = src.replication();
      auto enabled = family("magrig_replication_enabled", "1 when replication is configured");
      add(enabled, r.value("enabled", false));
      out.push_back(std::move(enabled));
      if (r.value("enabled", false)) {
        auto up = family("magrig_replication_connected", "1 while connected to PostgreSQL");
        add(up, r.value("server", "").rfind("connected", 0) == 0);
        auto backlog = family("magrig_replication_backlog_jobs", "jobs waiting for delivery");
        add(backlog, r.value("backlog", 0.0));
        auto aside = family("magrig_replication_set_aside_jobs",
                            "jobs set aside beyond replication.max_backlog_jobs");
        add(aside, r.value("set_aside", 0.0));
        auto delivered = family("magrig_replication_delivered_total",
                                "jobs delivered since magrigd started", MetricType::Counter);
        add(delivered, r.value("delivered", 0.0));
        auto last = family("magrig_replication_last_success_timestamp_seconds",
                           "Unix time of the last delivery (0: none since start)");
        add(last, r.value("last_success", 0.0));
        auto oldest = family("magrig_replication_oldest_age_seconds",
                             "how long the oldest waiting job has waited");
        add(oldest, r.contains("oldest") ? r["oldest"].value("age_s", 0.0) : 0.0);
        for (auto* f : {&up, &backlog, &aside, &delivered, &last, &oldest})
          out.push_back(std::move(*f));
      }
    }
    if (src.clients) {
      auto clients = family("magrig_api_clients", "clients connected to the API");
      add(clients, static_cast<double>(src.clients()));
      out.push_back(std::move(clients));
    }
    return out;
  }
};

Result<std::unique_ptr<Metrics>, std::string> Metrics::start(const std::string& textfile,
                                                             double interval_s,
                                                             MetricsSources sources) {
  std::unique_ptr<Metrics> m(new Metrics());
  m->path_ = textfile;
  m->interval_s_ = interval_s;
  m->registry_ = std::make_shared<prometheus::Registry>();
  auto& poses = prometheus::BuildCounter()
                    .Name("magrig_poses_stored_total")
                    .Help("poses stored since magrigd started, every sensor's")
                    .Register(*m->registry_);
  m->poses_ = &poses.Add({});
  m->readings_ = &prometheus::BuildCounter()
                      .Name("magrig_readings_stored_total")
                      .Help("readings stored since magrigd started")
                      .Register(*m->registry_)
                      .Add({});
  m->sensor_failures_ = &prometheus::BuildCounter()
                             .Name("magrig_sensor_failures_total")
                             .Help("sensors that failed in a job since magrigd started")
                             .Register(*m->registry_)
                             .Add({});
  m->pose_seconds_ = &prometheus::BuildHistogram()
                          .Name("magrig_pose_duration_seconds")
                          .Help("a pose's sampling, first reading to last")
                          .Register(*m->registry_)
                          .Add({}, prometheus::Histogram::BucketBoundaries{0.05, 0.1, 0.25, 0.5, 1,
                                                                           2.5, 5, 10, 30, 60});
  m->request_seconds_ = &prometheus::BuildHistogram()
                             .Name("magrig_api_request_duration_seconds")
                             .Help("from a request read to its reply queued, by class")
                             .Register(*m->registry_);
  m->scraped_ = std::make_shared<Scraped>();
  m->scraped_->src = std::move(sources);
  if (auto why = m->write()) return *why;
  m->thread_ = std::thread([p = m.get()] {
    std::unique_lock lock(p->mutex_);
    std::string said;
    while (!p->cv_.wait_for(lock, std::chrono::duration<double>(p->interval_s_),
                            [&] { return p->stop_; })) {
      lock.unlock();
      const auto why = p->write();
      if (why && *why != said) spdlog::warn("metrics: {}", *why);  // once per new reason
      said = why.value_or("");
      lock.lock();
    }
  });
  return m;
}

std::string Metrics::text() const {
  auto families = registry_->Collect();
  for (auto& f : scraped_->Collect()) families.push_back(std::move(f));
  return prometheus::TextSerializer().Serialize(families);
}

std::optional<std::string> Metrics::write() const {
  const std::string text = this->text();
  const std::string tmp = path_ + ".tmp";  // node-exporter reads *.prom only
  FILE* f = std::fopen(tmp.c_str(), "w");
  if (!f)
    return "metrics.textfile " + path_ + ": cannot write " + tmp + ": " + std::strerror(errno);
  const bool ok = std::fwrite(text.data(), 1, text.size(), f) == text.size();
  const int err = errno;
  if (std::fclose(f) != 0 || !ok) {
    ::unlink(tmp.c_str());
    return "metrics.textfile " + path_ + ": cannot write " + tmp + ": " +
           std::strerror(ok ? errno : err);
  }
  if (std::rename(tmp.c_str(), path_.c_str()) != 0) {
    const int e = errno;
    ::unlink(tmp.c_str());
    return "metrics.textfile " + path_ + ": cannot rename " + tmp + " over it: " + std::strerror(e);
  }
  return std::nullopt;
}

Metrics::~Metrics() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  (void)write();  // the last figures, counters included
}

void Metrics::pose_stored(const PoseRecord& pose, std::size_t readings) {
  poses_->Increment();
  readings_->Increment(static_cast<double>(readings));
  if (pose.t_end >= pose.t_start) pose_seconds_->Observe(pose.t_end - pose.t_start);
}

void Metrics::request_answered(const std::string& cls, double seconds) {
  request_seconds_
      ->Add({{"class", cls}}, prometheus::Histogram::BucketBoundaries{0.0005, 0.001, 0.005, 0.01,
                                                                      0.05, 0.1, 0.5, 1, 5})
      .Observe(seconds);
}

void Metrics::sensor_failed() {
  sensor_failures_->Increment();
}

}  // namespace magrig::daemon
