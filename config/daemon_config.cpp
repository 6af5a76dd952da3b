#include "config/daemon_config.hpp"

#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <deque>
#include <fstream>
#include <sstream>

#include "fleet/pg.hpp"
#include "protocol/json_reader.hpp"

namespace magrig::config {

namespace {
bool valid_rig_id(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  return std::all_of(id.begin(), id.end(), [](unsigned char ch) {
    return std::isalnum(ch) || ch == '.' || ch == '_' || ch == '-';
  });
}
}  // namespace

using protocol::read_json_file;
using protocol::read_regular_file;
using protocol::Reader;

namespace {

// One sensor's keys, `section` being `magnetometer` or `magnetometers[i]`: the sampling keys,
// then the driver's (which reports the keys nobody read). An error names the key.
std::optional<std::string> parse_magnetometer(Reader& mag, MagnetometerConfig& m) {
  mag.integer("samples_per_pose", m.samples_per_pose, 1, 100000);
  mag.integer("discard_per_pose", m.discard_per_pose, 0, 100000);
  mag.millis("read_timeout_ms", m.read_timeout, 10, 3600000);
  mag.integer("pose_attempts", m.pose_attempts, 1, 100);
  mag.millis("retry_backoff_ms", m.retry_backoff, 0, 600000);
  mag.millis("retry_backoff_max_ms", m.retry_backoff_max, 0, 600000);
  auto device = drivers::configure_magnetometer(mag, m.driver);
  if (!device) return device.error();
  m.device = *device;
  if (auto e = mag.finish()) return e;
  if (m.retry_backoff_max < m.retry_backoff)
    return mag.path() + ".retry_backoff_max_ms: must be ≥ retry_backoff_ms";
  return std::nullopt;
}

// A sensor's id names it in the store, the API and file names: short, plain, unique.
std::optional<std::string> check_sensor_id(const std::string& where, const std::string& id) {
  const bool plain =
      !id.empty() && id.size() <= 32 && std::all_of(id.begin(), id.end(), [](char ch) {
        return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
      });
  if (!plain)
    return where + ": \"" + id +
           "\" is not an id: 1 to 32 letters, digits, '_' or '-' (it names the sensor in the "
           "store, the API and exported files)";
  return std::nullopt;
}

std::optional<std::string> parse_magnetometers(const nlohmann::json& list,
                                               std::vector<MagnetometerConfig>& out) {
  constexpr std::size_t kMaxSensors = 16;
  if (!list.is_array() || list.empty() || list.size() > kMaxSensors)
    return "magnetometers: must be a list of 1 to " + std::to_string(kMaxSensors) +
           " sensors, each an object with its id and a magnetometer's keys";
  for (std::size_t i = 0; i < list.size(); ++i) {
    const std::string where = "magnetometers[" + std::to_string(i) + "]";
    if (!list[i].is_object()) return where + ": must be an object (a sensor: its id and keys)";
    Reader mag(list[i], where);
    MagnetometerConfig m;
    m.id.clear();
    if (!list[i].contains("id"))
      return where + ".id: missing: each of several sensors names itself (\"id\": \"m0\")";
    mag.text("id", m.id);
    if (auto e = parse_magnetometer(mag, m)) return e;  // also an id that is not text
    if (auto e = check_sensor_id(where + ".id", m.id)) return e;
    for (std::size_t k = 0; k < out.size(); ++k)
      if (out[k].id == m.id)
        return where + ".id: \"" + m.id + "\" is magnetometers[" + std::to_string(k) +
               "]'s id too; each sensor's must be its own";
    out.push_back(std::move(m));
  }
  return std::nullopt;
}

}  // namespace

Result<DaemonConfig, std::string> parse_daemon_config(const nlohmann::json& j) {
  DaemonConfig c;
  Reader root(j, "");
  std::deque<Reader> children;  // stable addresses while readers are added
  auto keep = [&](std::optional<Reader> r) -> Reader* {
    if (!r) return nullptr;
    children.push_back(*r);
    return &children.back();
  };
  if (Reader* api = keep(root.object("api"))) {
    api->text("unix_socket", c.api.unix_socket);
    api->text("read_only_socket", c.api.read_only_socket);
    api->text("control_group", c.api.control_group);
    int max_request = static_cast<int>(c.api.max_request_bytes);
    api->integer("max_request_bytes", max_request, 1024, 16 * 1024 * 1024);
    c.api.max_request_bytes = static_cast<std::size_t>(max_request);
    int max_queued_bytes = static_cast<int>(c.api.max_queued_bytes);
    api->integer("max_queued_bytes", max_queued_bytes, 1 << 20, 1 << 30);
    c.api.max_queued_bytes = static_cast<std::size_t>(max_queued_bytes);
    api->millis("client_stall_ms", c.api.client_stall, 100, 3600000);
    int max_clients = static_cast<int>(c.api.max_clients);
    api->integer("max_clients", max_clients, 1, 100000);
    c.api.max_clients = static_cast<std::size_t>(max_clients);
    api->millis("idle_timeout_ms", c.api.idle_timeout, 0, 86400000);
    if (Reader* tcp = keep(api->object("tcp"))) {
      tcp->boolean("enabled", c.api.tcp_enabled);
      tcp->text("address", c.api.tcp_address);
      tcp->integer("port", c.api.tcp_port, 0, 65535);
      tcp->text("token_file", c.api.tcp_token_file);
    }
  }
  std::optional<std::string> device_error;  // reported after the sections' own errors
  {
    // Absent, the default driver with its defaults.
    static const nlohmann::json kNoKeys = nlohmann::json::object();
    const bool given = j.is_object() && j.contains("turntable");
    root.known("turntable");
    Reader table(given ? j["turntable"] : kNoKeys, "turntable");
    auto t = drivers::configure_turntable(table, c.turntable.driver);
    if (t)
      c.turntable.device = *t;
    else
      device_error = t.error();
  }
  {
    const bool one = j.is_object() && j.contains("magnetometer");
    const bool several = j.is_object() && j.contains("magnetometers");
    root.known("magnetometer");
    root.known("magnetometers");
    if (one && several) {
      if (!device_error)
        device_error =
            "magnetometer, magnetometers: give one sensor as `magnetometer` or several as "
            "`magnetometers`, not both";
    } else if (several) {
      if (auto e = parse_magnetometers(j["magnetometers"], c.magnetometers); e && !device_error)
        device_error = *e;
    } else {
      // Absent, the default driver with its defaults.
      static const nlohmann::json kNoKeys = nlohmann::json::object();
      Reader mag(one ? j["magnetometer"] : kNoKeys, "magnetometer");
      c.magnetometers.emplace_back();
      if (auto e = parse_magnetometer(mag, c.magnetometers.back()); e && !device_error)
        device_error = *e;
    }
  }
  if (Reader* site = keep(root.object("site"))) {
    double f = 0;
    site->number("field_nT", f, 1000, 100000);
    if (site->has("field_nT")) c.site_field_nT = f;
    site->number("inclination_deg", c.site_inclination_deg, -90, 90);
    site->number("declination_deg", c.site_declination_deg, -180, 180);
    c.site_direction_given = site->has("inclination_deg") || site->has("declination_deg");
  }
  if (Reader* store = keep(root.object("store"))) store->text("path", c.store_path);
  if (Reader* limits = keep(root.object("limits"))) {
    limits->integer("max_attitudes_per_job", c.limits.max_attitudes_per_job, 1, 1000000);
    limits->integer("max_queued_jobs", c.limits.max_queued_jobs, 1, 100000);
  }
  root.text("schedules_dir", c.schedules_dir);
  if (Reader* log = keep(root.object("logging")))
    log->choice("level", c.log_level, {"trace", "debug", "info", "warn", "error"});
  if (Reader* report = keep(root.object("report"))) report->text("three_js", c.report_three_js);
  if (Reader* rig = keep(root.object("rig"))) rig->text("id", c.rig_id);
  if (Reader* metrics = keep(root.object("metrics"))) {
    metrics->text("textfile", c.metrics_textfile);
    metrics->number("interval_s", c.metrics_interval_s, 0.05, 3600);
    const std::string& f = c.metrics_textfile;
    if (f.size() < 6 || f.compare(f.size() - 5, 5, ".prom") != 0)
      metrics->fail("textfile", "must name a file ending .prom (node-exporter reads only those)");
  }
  std::optional<std::string> replication_error;
  if (Reader* rep = keep(root.object("replication"))) {
    ReplicationConfig& r = c.replication;
    if (Reader* pg = keep(rep->object("postgresql"))) {
      r.enabled = true;
      pg->text("conninfo", r.conninfo);
      pg->text("password_file", r.password_file);
      if (auto e = fleet::check_conninfo(r.conninfo))
        replication_error = "replication.postgresql.conninfo: " + *e;
    }
    rep->integer("max_backlog_jobs", r.max_backlog_jobs, 1, 100000000);
    rep->number("retry_initial_s", r.retry_initial_s, 0.01, 3600);
    rep->number("retry_max_s", r.retry_max_s, 0.01, 86400);
    rep->integer("connect_timeout_s", r.connect_timeout_s, 1, 3600);
    rep->integer("statement_timeout_s", r.statement_timeout_s, 1, 86400);
    if (r.retry_max_s < r.retry_initial_s && !replication_error)
      replication_error = "replication.retry_max_s: below retry_initial_s";
  }
  if (!c.rig_id.empty() && !valid_rig_id(c.rig_id))
    replication_error =
        "rig.id: \"" + c.rig_id.substr(0, 80) + "\" must be 1–64 characters of A–Z a–z 0–9 . _ -";
  if (c.replication.enabled && c.rig_id.empty() && !replication_error)
    replication_error =
        "rig.id: needed with replication: the name this rig's jobs have in the fleet";

  if (auto e = root.finish()) return *e;
  for (const auto& r : children)
    if (auto e = r.finish()) return *e;
  if (device_error) return *device_error;
  if (replication_error) return *replication_error;
  if (c.api.unix_socket.empty() && !c.api.tcp_enabled)
    return std::string("api: neither a unix_socket nor tcp is configured");
  return c;
}

Result<DaemonConfig, std::string> load_daemon_config(const std::string& path) {
  auto j = read_json_file(path);
  if (!j) return j.error();
  auto c = parse_daemon_config(*j);
  if (!c) return path + ": " + c.error();
  return c;
}

std::optional<std::string> check_paths(const DaemonConfig& c) {
  constexpr std::size_t kMaxSocketPath = 107;  // sizeof(sockaddr_un::sun_path) − 1 on Linux
  for (const auto& [key, path] : {std::pair{"api.unix_socket", &c.api.unix_socket},
                                  std::pair{"api.read_only_socket", &c.api.read_only_socket}}) {
    if (path->empty()) continue;
    if (path->size() > kMaxSocketPath)
      return std::string(key) + ": " + *path + " is " + std::to_string(path->size()) +
             " bytes; a Unix socket path may have at most " + std::to_string(kMaxSocketPath);
    if (*path == c.store_path || *path == c.store_path + ".lock" ||
        *path == c.store_path + "-wal" || *path == c.store_path + "-shm")
      return std::string(key) + ": " + *path + " is the store's own file (store.path)";
  }
  if (!c.api.read_only_socket.empty() && c.api.read_only_socket == c.api.unix_socket)
    return "api.read_only_socket: the same path as api.unix_socket (" + c.api.unix_socket + ")";
  return std::nullopt;
}

Result<ControlToken, std::string> load_token_file(const std::string& path) {
  const std::string where = "api.tcp.token_file " + path + ": ";
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return where + "cannot open";
  if (st.st_mode & S_IROTH) return where + "readable by others (chmod o-r)";
  // Whoever may change it may take control: only its owner.
  if (st.st_mode & (S_IWGRP | S_IWOTH)) return where + "writable by group or others (chmod go-w)";
  auto text = read_regular_file(path, 4096);
  if (!text) return "api.tcp.token_file " + text.error();
  std::string token = text->text.substr(0, text->text.find('\n'));
  while (!token.empty() && (token.back() == '\r' || token.back() == ' ' || token.back() == '\t'))
    token.pop_back();
  const auto first = token.find_first_not_of(" \t");
  token = first == std::string::npos ? "" : token.substr(first);
  if (token.empty()) return where + "the first line is blank";
  if (token.size() < 16)
    return where + "the token must be at least 16 characters, got " + std::to_string(token.size());
  return ControlToken{token};
}

}  // namespace magrig::config
