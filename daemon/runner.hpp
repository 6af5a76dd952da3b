#pragma once
// The job runner: owns the devices' thread. One job at a time, the others queue. Per session:
// the operator step, then for each pose a synchronised move, settling, readings (first ones
// discarded), robust rejection of spikes, and the pose stored with its raw readings; then the
// fits and, with both sessions, the paper's Table 5 for the validation attitudes.
// It sees the devices only through the Turntable and Magnetometer interfaces.
#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>

#include "config/daemon_config.hpp"
#include "daemon/job_spec.hpp"
#include "daemon/store.hpp"
#include "drivers/device.hpp"

namespace magrig::daemon {

// The outcome of a control request: empty when done, else a stable code and a message.
struct RequestError {
  std::string code;  // not_found, invalid_state, store_error
  std::string message;
};
using RequestResult = std::optional<RequestError>;

class Runner {
 public:
  using EventSink = std::function<void(const nlohmann::json&)>;  // called on the runner's threads
  using EstopFn = std::function<drivers::Status()>;              // on its own connection

  Runner(const config::DaemonConfig& config, Store& store, drivers::Turntable& table,
         drivers::Magnetometer& magnetometer, EstopFn estop, EventSink sink);
  ~Runner();
  Runner(const Runner&) = delete;
  Runner& operator=(const Runner&) = delete;

  void start();
  void stop();

  Result<long, std::string> submit(const JobSpec& spec);
  RequestResult confirm(long job);
  RequestResult abort(long job, const std::string& why = "aborted by request");
  RequestResult resume(long job);
  RequestResult estop();
  nlohmann::json status() const;

 private:
  struct Progress {
    long job = 0;
    std::string state = "idle", reason, session, phase, prompt;
    int pose = 0, num_poses = 0;
  };
  struct JobFailure {
    std::string reason;
    bool aborted = false;
  };

  static nlohmann::json progress_json(const Progress& p);
  void thread_main();
  void run_job(long id);
  std::optional<JobFailure> run_sessions(long id, const JobSpec& spec);
  std::optional<JobFailure> measure_pose(long id, const std::string& session,
                                         const std::string& phase, int k, const Attitude& target,
                                         const JobSpec& spec);
  std::optional<JobFailure> fit_and_report(long id, const JobSpec& spec);
  bool ensure_devices();
  void set_progress(const std::function<void(Progress&)>& change, const char* event = "progress");
  bool wait_interruptible(double seconds);  // false when aborted
  void emit(nlohmann::json event);

  const config::DaemonConfig& config_;
  Store& store_;
  drivers::Turntable& table_;
  drivers::Magnetometer& magnetometer_;
  EstopFn estop_fn_;
  EventSink sink_;

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<long> queue_;
  Progress progress_;
  bool confirmed_ = false;
  std::atomic<bool> abort_{false};
  std::string abort_reason_;
  bool stopping_ = false;
  bool table_ready_ = false, magnetometer_ready_ = false;
  std::string table_error_, magnetometer_error_;
  std::optional<Attitude> last_attitude_;
  std::thread thread_;
};

// Robust per-pose statistics: readings further than 5 robust sd (MAD, floored at 1 nT) from the
// median on any axis are spikes; the rest are averaged.
struct PoseStatistics {
  Vec3 mean_nT = Vec3::Zero();
  double spread_nT = 0;  // per-axis sd of the kept readings, averaged over axes
  std::vector<bool> rejected;
  int kept = 0;
};
// Readings further than 5 robust sd (MAD, floored at the instrument's resolution) from the
// per-axis median are spikes.
PoseStatistics robust_pose_statistics(const std::vector<Vec3>& readings, double resolution_nT);

}  // namespace magrig::daemon
