#pragma once
// Delivers every job that reached a final state to the fleet's PostgreSQL (docs/fleet.md), on a
// thread of its own: the rig never waits for the server. The work list is the store's outbox
// (written with the final state itself); an entry leaves it only after the server committed
// the job, so a crash or SIGKILL at any point redelivers, and the server's key stores it once.
// A server that is down, unreachable, refusing the password or of a newer schema is retried
// with back-off, the reason in STATUS; nothing else in magrigd notices.
#include <condition_variable>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>

#include "daemon/store.hpp"
#include "fleet/pg.hpp"

namespace magrig::daemon {

struct ReplicatorOptions {
  fleet::PgSettings pg;
  std::string rig_id;
  long max_backlog_jobs = 100000;
  double retry_initial_s = 1, retry_max_s = 300;
  double idle_poll_s = 1;  // how often an empty outbox is looked at again (a job ending wakes it)
};

class Replicator {
 public:
  Replicator(Store& store, ReplicatorOptions options);
  ~Replicator();  // stop()
  Replicator(const Replicator&) = delete;
  Replicator& operator=(const Replicator&) = delete;
  void start();
  // Returns promptly even while a statement waits on a server that vanished: its socket is shut.
  void stop();
  void wake();  // a job ended: look at the outbox now
  // STATUS's `replication`: backlog, the oldest waiting, last success, the last error and when
  // the next attempt is; never the password.
  nlohmann::json status() const;

 private:
  void run();
  bool connect();  // and migrate; false: the reason is in last_error_
  enum class Outcome { delivered, job_refused, connection_lost };
  Outcome deliver(const OutboxEntry& e);
  // Backs off (and drops the connection, unless the server only refused jobs).
  void failed(const std::string& why, bool drop_connection = true);
  bool wait_s(double seconds);  // false when stopping

  Store& store_;
  ReplicatorOptions opt_;
  std::string store_id_;  // the store's identity, by which the fleet knows this rig
  std::thread thread_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  bool stop_ = false, woken_ = false;
  std::unique_ptr<fleet::PgConnection> db_;    // only the thread replaces it, under mutex_
  fleet::PgConnection* setting_up_ = nullptr;  // connected, its schema being checked
  std::mt19937_64 rng_{std::random_device{}()};
  // What STATUS shows.
  std::string last_error_, server_;
  double last_error_at_ = 0, last_success_at_ = 0, next_attempt_at_ = 0;
  long delivered_ = 0, redelivered_ = 0;
  int schema_version_ = 0, failures_in_row_ = 0;
};

}  // namespace magrig::daemon
