#include "config/daemon_config.hpp"

#include <sys/stat.h>

#include <deque>
#include <fstream>
#include <sstream>

#include "protocol/json_reader.hpp"

namespace magrig::config {

using protocol::read_json_file;
using protocol::read_regular_file;
using protocol::Reader;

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
    static const nlohmann::json kNoKeys = nlohmann::json::object();
    const bool given = j.is_object() && j.contains("magnetometer");
    root.known("magnetometer");
    Reader mag(given ? j["magnetometer"] : kNoKeys, "magnetometer");
    mag.integer("samples_per_pose", c.magnetometer.samples_per_pose, 1, 100000);
    mag.integer("discard_per_pose", c.magnetometer.discard_per_pose, 0, 100000);
    mag.millis("read_timeout_ms", c.magnetometer.read_timeout, 10, 3600000);
    mag.integer("pose_attempts", c.magnetometer.pose_attempts, 1, 100);
    mag.millis("retry_backoff_ms", c.magnetometer.retry_backoff, 0, 600000);
    mag.millis("retry_backoff_max_ms", c.magnetometer.retry_backoff_max, 0, 600000);
    // The driver's keys last: it reports the keys nobody read.
    auto m = drivers::configure_magnetometer(mag, c.magnetometer.driver);
    if (m)
      c.magnetometer.device = *m;
    else if (!device_error)
      device_error = m.error();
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

  if (auto e = root.finish()) return *e;
  for (const auto& r : children)
    if (auto e = r.finish()) return *e;
  if (device_error) return *device_error;
  if (c.api.unix_socket.empty() && !c.api.tcp_enabled)
    return std::string("api: neither a unix_socket nor tcp is configured");
  const auto& mag = c.magnetometer;
  if (mag.retry_backoff_max < mag.retry_backoff)
    return std::string("magnetometer.retry_backoff_max_ms: must be ≥ retry_backoff_ms");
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
