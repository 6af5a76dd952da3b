#pragma once
// The rig's metrics in Prometheus' text format (prometheus-cpp's registry and serializer),
// written for node-exporter's textfile collector (metrics.textfile), off by default: every
// metrics.interval_s the whole file is written beside itself and renamed over it, so a scrape
// never reads half of one. No listener at all — read-only by construction, nothing for a
// client to reach (docs/fleet.md says why not prometheus-cpp's HTTP exposer). Counters count
// since magrigd started (Prometheus' rate() takes restarts); what the store, the runner and
// the replication know is read at each writing.
#include <condition_variable>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>

#include "calib/result.hpp"
#include "daemon/store.hpp"
#include "protocol/messages.hpp"

namespace prometheus {
class Registry;
template <typename T>
class Family;
class Counter;
class Histogram;
}  // namespace prometheus

namespace magrig::daemon {

// Where the values read at a scrape come from; each is called on the listener's thread.
struct MetricsSources {
  std::function<protocol::RigEntry()> rig;
  std::function<nlohmann::json()> replication;  // STATUS's replication
  std::function<std::size_t()> clients;
  Store* store = nullptr;
};

class Metrics {
 public:
  // Writes `textfile` now (the reason when it cannot) and then every interval_s.
  static Result<std::unique_ptr<Metrics>, std::string> start(const std::string& textfile,
                                                             double interval_s,
                                                             MetricsSources sources);
  ~Metrics();  // stops, having written the file a last time
  Metrics(const Metrics&) = delete;
  Metrics& operator=(const Metrics&) = delete;
  // The file as it would be written now.
  std::string text() const;
  void pose_stored(const PoseRecord& pose, std::size_t readings);
  void request_answered(const std::string& cls, double seconds);
  void sensor_failed();

 private:
  Metrics() = default;
  struct Scraped;  // the values read at each scrape
  std::shared_ptr<prometheus::Registry> registry_;
  std::shared_ptr<Scraped> scraped_;
  std::optional<std::string> write() const;  // the reason when the file cannot be written
  std::string path_;
  double interval_s_ = 5;
  std::thread thread_;
  std::mutex mutex_;
  std::condition_variable cv_;
  bool stop_ = false;
  prometheus::Counter* poses_ = nullptr;
  prometheus::Counter* readings_ = nullptr;
  prometheus::Counter* sensor_failures_ = nullptr;
  prometheus::Histogram* pose_seconds_ = nullptr;
  prometheus::Family<prometheus::Histogram>* request_seconds_ = nullptr;
};

}  // namespace magrig::daemon
