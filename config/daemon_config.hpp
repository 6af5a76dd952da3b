#pragma once
// magrigd's configuration: one JSON file (/etc/magrigd/magrigd.json or --config FILE).
// Parse → validate → construct; every error names the key and the rule. docs/configuration.md.
#include <cassert>
#include <chrono>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "calib/result.hpp"
#include "drivers/registry.hpp"

namespace magrig::config {

struct ApiConfig {
  std::string unix_socket = "/run/magrigd/magrigd.sock";  // api.unix_socket: control, 0660
  std::string read_only_socket;             // api.read_only_socket: optional, 0666, no control
  std::string control_group;                // api.control_group (empty: the daemon's group)
  bool tcp_enabled = false;                 // api.tcp.enabled (off by default)
  std::string tcp_address = "127.0.0.1";    // api.tcp.address (loopback)
  int tcp_port = 4470;                      // api.tcp.port
  std::string tcp_token_file;               // api.tcp.token_file: control over TCP needs it
  std::size_t max_request_bytes = 65536;    // requests beyond are an ERROR, then close
  std::size_t max_queued_messages = 1024;   // a client whose output queue fills is dropped
  std::size_t max_queued_bytes = 8u << 20;  // api.max_queued_bytes: the same, in bytes
  // api.client_stall_ms: a client whose replies pile up is not read from until they drain, and
  // is dropped when it reads nothing for this long.
  std::chrono::milliseconds client_stall{30000};
  // api.max_clients: connections at once (the unit's LimitNOFILE is well above it); beyond,
  // ERROR too_many_clients. api.idle_timeout_ms: a connection that sends nothing for this long
  // is closed, unless it watches (0: never).
  std::size_t max_clients = 256;
  std::chrono::milliseconds idle_timeout{300000};
};

// turntable.driver and its keys (drivers/registry.hpp): the protocol-neutral rig, and the
// driver that makes tables.
// Both are set by parse_daemon_config; a default-constructed DaemonConfig has no devices.
struct TurntableConfig {
  std::string driver;
  std::shared_ptr<const drivers::TurntableDriver> device;
  const drivers::RigDescription& rig() const {
    assert(device && "a DaemonConfig from parse_daemon_config");
    return device->rig();
  }
};

// One sensor: `magnetometers[i]` (its `id` given), or the single `magnetometer` object, which is
// the one sensor "m0".
struct MagnetometerConfig {
  std::string id = "m0";                                      // magnetometers[i].id
  std::string driver;                                         // magnetometer.driver
  std::shared_ptr<const drivers::MagnetometerDriver> device;  // its keys, its devices
  int samples_per_pose = 20;  // magnetometer.samples_per_pose (a job may override)
  int discard_per_pose = 3;   // magnetometer.discard_per_pose: readings dropped after settling
  std::chrono::milliseconds read_timeout{10000};  // magnetometer.read_timeout_ms per pose
  int pose_attempts = 3;  // magnetometer.pose_attempts: a spoilt burst is re-sampled, in all
  // magnetometer.retry_backoff_ms / retry_backoff_max_ms: the pause before a re-sample, doubling
  // from the first up to the second (a device that takes seconds to come back is waited for).
  std::chrono::milliseconds retry_backoff{500};
  std::chrono::milliseconds retry_backoff_max{5000};
};

struct LimitsConfig {
  int max_attitudes_per_job = 10000;  // limits.max_attitudes_per_job: schedule + validation
  int max_queued_jobs = 100;          // limits.max_queued_jobs: beyond, SUBMIT is queue_full
};

// replication: every job that reaches a final state copied to the lab's PostgreSQL (docs/fleet.md).
struct ReplicationConfig {
  bool enabled = false;       // replication.postgresql is given
  std::string conninfo;       // replication.postgresql.conninfo: libpq's, never a password
  std::string password_file;  // replication.postgresql.password_file: chmod 600, first line
  // replication.max_backlog_jobs: jobs waiting beyond it set the oldest aside (kept in the
  // store, named in STATUS and the log, taken up again oldest first once fewer wait).
  int max_backlog_jobs = 100000;
  double retry_initial_s = 1;    // replication.retry_initial_s: the first wait after a failure
  double retry_max_s = 300;      // replication.retry_max_s: doubling up to this
  int connect_timeout_s = 10;    // replication.connect_timeout_s
  int statement_timeout_s = 60;  // replication.statement_timeout_s
};

struct DaemonConfig {
  ApiConfig api;
  LimitsConfig limits;
  TurntableConfig turntable;
  // At least one after parse_daemon_config, ids unique; the first is the one a job of one
  // sensor reads (m0 from a `magnetometer` object).
  std::vector<MagnetometerConfig> magnetometers;
  std::optional<double> site_field_nT;  // site.field_nT: the site's known total field
  // site.inclination_deg / site.declination_deg (east of the turntable's yaw zero): the field's
  // direction, for which generated schedules are planned. The seed's laboratory by default.
  double site_inclination_deg = 57.4;
  double site_declination_deg = 0;
  bool site_direction_given = false;
  std::string store_path = "/var/lib/magrigd/magrigd.db";  // store.path
  std::string schedules_dir = "/etc/magrigd/schedules";    // schedules_dir
  std::string log_level = "info";                          // logging.level
  // report.three_js: three.js (Debian's libjs-three), inlined in REPORT's HTML for its 3-D view.
  std::string report_three_js = "/usr/share/javascript/three/three.min.js";
  // rig.id: this rig's name in the fleet (1–64 of A–Z a–z 0–9 . _ -); needed with replication.
  std::string rig_id;
  ReplicationConfig replication;
  // metrics.textfile: where the Prometheus metrics are written for node-exporter's textfile
  // collector (a name ending .prom in its --collector.textfile.directory); empty: none.
  std::string metrics_textfile;
  double metrics_interval_s = 5;  // metrics.interval_s
};

Result<DaemonConfig, std::string> parse_daemon_config(const nlohmann::json& j);
Result<DaemonConfig, std::string> load_daemon_config(const std::string& path);
// Once relative paths are resolved: socket paths that fit a Unix socket address and clash with
// nothing (each other, the store, its lock).
std::optional<std::string> check_paths(const DaemonConfig& c);

// The TCP control token: the file's first line, at least 16 characters; the file must not be
// readable by others (a token everyone can read protects nothing).
struct ControlToken {
  std::string value;
};
Result<ControlToken, std::string> load_token_file(const std::string& path);

}  // namespace magrig::config
