#pragma once
// magrigd's parts wired together: configuration, store, devices, runner, API. The API handlers
// run on the io thread; the devices are touched only by the runner's thread and the e-stop
// worker's (each with a table and a connection of its own).
#include <atomic>
#include <boost/asio.hpp>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "config/daemon_config.hpp"
#include "daemon/api_server.hpp"
#include "daemon/job_spec.hpp"
#include "daemon/metrics.hpp"
#include "daemon/replicator.hpp"
#include "daemon/runner.hpp"
#include "daemon/store.hpp"
#include "daemon/worker.hpp"
#include "drivers/device.hpp"

namespace magrig::daemon {

class EstopWorker;

class Daemon {
 public:
  Daemon(boost::asio::io_context& io, config::DaemonConfig config, AccessPolicy access,
         std::unique_ptr<Store> store, Schedules schedules);
  ~Daemon();
  Result<std::monostate, std::string> start();  // listen, start the runner
  void stop();
  void reload(const config::DaemonConfig& fresh, Schedules schedules);  // SIGHUP: what is safe
  // One line for systemd's STATUS=: the current job and any device that is not connected.
  std::string status_line() const;
  // The daemon's parts are alive (for systemd's watchdog).
  bool alive() const { return stalled().empty(); }
  const std::string& listening_on() const { return listening_on_; }

  // The API's commands (daemon/commands.cpp): dispatch, the access check and the unknown-command
  // message read this one table. A handler answers, or returns null having deferred its reply.
  using Handler = nlohmann::json (Daemon::*)(protocol::Request&, ClientInfo&);
  struct Command {
    std::string_view cls;
    bool control = false;  // moves the rig or changes a job: docs/api.md's access control
    Handler handle = nullptr;
  };
  static std::span<const Command> commands();

 private:
  // May move r away into deferred work (a 16 MiB request is then freed off the io thread).
  nlohmann::json handle(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_version(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_status(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_submit(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_job_read(protocol::Request& r, ClientInfo& client);  // JOB POSES EXPORT REPORT
  nlohmann::json on_confirm(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_abort(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_resume(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_jobs(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_history(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_watch(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_estop(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_reset(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_plan(protocol::Request& r, ClientInfo& client);
  nlohmann::json on_fit(protocol::Request& r, ClientInfo& client);
  void beat_io();
  std::string stalled() const;  // "" while the io loop and the runner are alive
  nlohmann::json job_json(long id, bool with_poses = true);
  nlohmann::json job_request(const protocol::Request& r, long id);      // JOB, POSES, EXPORT
  nlohmann::json export_readings(const protocol::Request& r, long id);  // EXPORT raw
  std::string report_html(const nlohmann::json& job, long id);          // REPORT
  // Runs `work` on `worker` and sends what it returns as the reply; ERROR busy (with `busy`)
  // when the worker's queue is full.
  nlohmann::json defer(Worker& worker, const protocol::Request& r, ClientInfo& client,
                       std::function<nlohmann::json()> work, const std::string& busy);
  static std::string busy_message(const std::string& cls);
  nlohmann::json fit_request(const protocol::Request& r);  // FIT, on its worker
  static std::shared_ptr<const protocol::Request> own(protocol::Request& r);
  static protocol::PoseEntry pose_entry(const PoseRecord& p);

  boost::asio::io_context& io_;
  config::DaemonConfig config_;
  AccessPolicy access_;
  std::unique_ptr<Store> store_;
  std::shared_ptr<const Schedules> schedules_;  // replaced whole at SIGHUP; SUBMIT holds one
  std::unique_ptr<drivers::Turntable> table_;
  std::vector<std::unique_ptr<drivers::Magnetometer>> magnetometers_;  // by configured sensor
  std::unique_ptr<EstopWorker> estop_;
  std::unique_ptr<Runner> runner_;
  std::unique_ptr<Replicator> replicator_;    // with replication.postgresql only
  std::unique_ptr<Metrics> metrics_;          // with metrics.listen only
  std::atomic<std::size_t> clients_seen_{0};  // the API's clients, as the io thread last saw
  std::unique_ptr<Worker> fit_worker_;        // FIT off the io thread, at most kFitQueue at a time
  static constexpr std::size_t kFitQueue = 2;
  // The other slow requests, seconds each: PLAN and SUBMITs whose schedules are planned
  // (spec_is_slow). Apart from the quick ones below, so no JOB waits behind them.
  std::unique_ptr<Worker> plan_worker_;
  static constexpr std::size_t kPlanQueue = 6;
  // SUBMIT's expansion and the replies built from the store (JOB, POSES, EXPORT): quick one by
  // one, but never on the io thread; each client has at most one at a time.
  std::unique_ptr<Worker> request_worker_;
  static constexpr std::size_t kRequestQueue = 32;
  std::unique_ptr<ApiServer> server_;
  Liveness io_liveness_;
  boost::asio::steady_timer io_timer_{io_};
  std::unique_ptr<Keepalive> keepalive_;
  double started_ = 0;
  std::string listening_on_;
};

}  // namespace magrig::daemon
