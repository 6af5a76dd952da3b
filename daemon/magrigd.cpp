// magrigd: the calibration rig daemon. A short main: arguments, configuration, logging, the
// parts, the io loop, the exit status.
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <boost/asio.hpp>
#include <filesystem>
#include <iostream>

#include "config/daemon_config.hpp"
#include "daemon/daemon.hpp"
#include "daemon/instance_lock.hpp"
#include "daemon/journal_log.hpp"
#include "daemon/service_manager.hpp"

namespace {
constexpr int kExitConfig = 78;  // EX_CONFIG
constexpr int kExitCantCreate = 73;

// Relative paths in the configuration are relative to the file's own directory.
void resolve_paths(magrig::config::DaemonConfig& c, const std::filesystem::path& file) {
  const auto dir = std::filesystem::absolute(file).parent_path();
  for (std::string* p : {&c.store_path, &c.schedules_dir, &c.api.unix_socket,
                         &c.api.read_only_socket, &c.api.tcp_token_file, &c.report_three_js})
    if (!p->empty() && std::filesystem::path(*p).is_relative()) *p = (dir / *p).string();
}
struct Loaded {
  magrig::config::DaemonConfig config;
  magrig::daemon::Schedules schedules;
};

// The configuration and the schedules, checked; at start and at SIGHUP alike. Never throws: a
// file that cannot be read is an error naming it, whatever it is (a directory, a FIFO, garbage).
magrig::Result<Loaded, std::string> load_all(const std::string& config_file) {
  try {
    auto config = magrig::config::load_daemon_config(config_file);
    if (!config) return config.error();
    resolve_paths(*config, config_file);
    if (auto e = magrig::config::check_paths(*config)) return *e;
    auto schedules = magrig::daemon::load_schedules(config->schedules_dir);
    if (!schedules) return schedules.error();
    return Loaded{std::move(*config), std::move(*schedules)};
  } catch (const std::exception& e) {
    return config_file + ": " + e.what();
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"magrigd — magnetometer calibration rig daemon"};
#ifndef MAGRIG_SYSCONFDIR
#define MAGRIG_SYSCONFDIR "/etc"
#endif
  std::string config_file = MAGRIG_SYSCONFDIR "/magrigd/magrigd.json";
  bool check_only = false;
  app.add_option("--config", config_file, "configuration file")->capture_default_str();
  app.add_flag("--check-config", check_only, "validate the configuration and exit");
  app.set_version_flag("--version", std::string("magrigd ") + magrig::protocol::kRelease);
  CLI11_PARSE(app, argc, argv);

  // journald adds the time; in the journal the priority stands for the level's name.
  auto logger = std::make_shared<spdlog::logger>("magrigd", magrig::daemon::make_log_sink());
  logger->set_pattern(magrig::daemon::stderr_is_journal() ? "%v" : "%l: %v");
  spdlog::set_default_logger(logger);

  auto loaded = load_all(config_file);
  if (!loaded) {
    std::cerr << "magrigd: " << loaded.error() << "\n";
    return kExitConfig;
  }
  auto* config = &loaded->config;
  auto* schedules = &loaded->schedules;
  // Who may control the rig: the group must exist and the token file be readable now, not
  // at the first control request.
  std::string token;
  if (config->api.tcp_enabled && !config->api.tcp_token_file.empty()) {
    auto t = magrig::config::load_token_file(config->api.tcp_token_file);
    if (!t) {
      std::cerr << "magrigd: " << t.error() << "\n";
      return kExitConfig;
    }
    token = t->value;
  }
  auto access = magrig::daemon::make_access_policy(config->api.control_group, token);
  if (!access) {
    std::cerr << "magrigd: " << access.error() << "\n";
    return kExitConfig;
  }
  if (check_only) {
    std::cout << "magrigd: " << config_file << " is valid (" << schedules->size()
              << " schedules)\n";
    return 0;
  }
  spdlog::set_level(spdlog::level::from_str(config->log_level));
  // Before anything is touched: a second magrigd on the same store must not take the socket,
  // mark the first one's job interrupted, or move the rig.
  auto lock = magrig::daemon::InstanceLock::acquire(config->store_path);
  if (!lock) {
    std::cerr << "magrigd: " << lock.error() << "\n";
    return kExitCantCreate;
  }
  auto store = magrig::daemon::Store::open(config->store_path);
  if (!store) {
    spdlog::error("{}", store.error());
    return kExitCantCreate;
  }
  if ((*store)->read_only())
    spdlog::error("store {} is read-only ({}): stored jobs are served, new jobs are refused",
                  config->store_path, (*store)->read_only_reason());
  for (long id : (*store)->mark_interrupted(
           "magrigd stopped during the job; `resume` continues with the next pose"))
    spdlog::warn("job {} was interrupted by a restart; its samples are kept", id);

  boost::asio::io_context io;
  // Before anything listens: a SIGHUP or SIGTERM that comes the moment the socket is there is
  // queued for its handler, never the default action (which would end the process).
  boost::asio::signal_set hup(io, SIGHUP);
  boost::asio::signal_set stop(io, SIGINT, SIGTERM);
  magrig::daemon::Daemon daemon(io, *config, *access, std::move(*store), std::move(*schedules));
  if (auto s = daemon.start(); !s) {
    spdlog::error("{}", s.error());
    return kExitCantCreate;
  }
  // Ready once configured and listening, whatever the hardware does; STATUS= follows the state.
  magrig::daemon::ServiceManager service(io);
  service.set_alive_check([&] { return daemon.alive(); });
  service.ready(daemon.status_line());
  boost::asio::steady_timer status_timer(io);
  std::function<void()> update_status = [&] {
    service.status(daemon.status_line());
    status_timer.expires_after(std::chrono::milliseconds(500));
    status_timer.async_wait([&](const boost::system::error_code& ec) {
      if (!ec) update_status();
    });
  };
  update_status();
  boost::asio::steady_timer flush_timer(io);
  stop.async_wait([&](const boost::system::error_code&, int sig) {
    spdlog::info("signal {}: stopping", sig);
    service.stopping();
    status_timer.cancel();
    hup.cancel();
    daemon.stop();  // the job `interrupted`, the table halted; its last events are queued
    // A moment for those events to reach the watching clients, then out.
    flush_timer.expires_after(std::chrono::milliseconds(200));
    flush_timer.async_wait([&](const boost::system::error_code&) { io.stop(); });
  });
  std::function<void()> wait_hup = [&] {
    hup.async_wait([&](const boost::system::error_code& ec, int) {
      if (ec) return;
      // A refused reload leaves the daemon as it was.
      auto fresh = load_all(config_file);
      if (!fresh)
        spdlog::error("reload refused: {}", fresh.error());
      else
        daemon.reload(fresh->config, std::move(fresh->schedules));
      wait_hup();
    });
  };
  wait_hup();
  io.run();
  return 0;
}
