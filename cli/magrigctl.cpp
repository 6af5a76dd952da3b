// magrigctl: the command-line client of magrigd, and the offline `fit`.
#include <CLI/CLI.hpp>
#include <cstdlib>
#include <iostream>

#include "cli/daemon_commands.hpp"
#include "cli/fit_command.hpp"
#include "cli/fleet_command.hpp"
#include "cli/plan_command.hpp"
#include "protocol/api.hpp"

int main(int argc, char** argv) {
  CLI::App app{"magrigctl — magnetometer calibration rig client"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("magrigctl ") + magrig::protocol::kRelease);
  magrig::cli::FitArgs fit;
  auto* fit_cmd = app.add_subcommand("fit", "fit a CSV of samples offline (no daemon needed)");
  fit_cmd
      ->add_option("--method", fit.method, "paper | sphere | diagonal | ellipsoid | vector | auto")
      ->capture_default_str();
  fit_cmd->add_option("--reference-field-nT", fit.reference_field_nT,
                      "known total field; fixes the magnitude convention to `reference`");
  fit_cmd->add_option("--resolution-nT", fit.resolution_nT,
                      "the instrument's resolution (one count): names quantisation noise");
  fit_cmd->add_option("--site-field-nT", fit.site_field_nT,
                      "the site's total field: a fitted magnitude further than 20 % from it is "
                      "not usable (exit 4)");
  fit_cmd->add_option("--reach-deg", fit.reach_deg,
                      "the rig reaches pitch and roll within ±DEG: judge \"poorly determined\" "
                      "against poses spread over that, not the whole sphere");
  fit_cmd->add_option("--inclination-deg", fit.inclination_deg, "the site's, with --reach-deg")
      ->capture_default_str();
  fit_cmd->add_flag("--json", fit.json, "print one JSON object instead of a table");
  fit_cmd->add_option("--session", fit.session, "fit only this session: without_iron | with_iron");
  fit_cmd->add_option("--select", fit.selections,
                      "keep rows whose COLUMN equals VALUE (repeatable)");
  fit_cmd->add_option("--sensor", fit.sensor,
                      "the rows of one sensor (EXPORT's `sensor` column; a job of several)");
  fit_cmd->add_option("FILE.csv", fit.file, "samples")->required();
  magrig::cli::PlanArgs plan;
  auto* plan_cmd = app.add_subcommand(
      "plan", "optimal attitudes for a rig, ordered, with predicted sd and session time (offline)");
  plan_cmd->add_option("--count", plan.count, "poses")->capture_default_str();
  plan_cmd->add_option("--criterion", plan.criterion, "d | a | offset")->capture_default_str();
  plan_cmd->add_option("--model", plan.model, "ellipsoid | vector")->capture_default_str();
  plan_cmd->add_option("--yaw", plan.yaw, "the yaw axis' reach MIN:MAX, degrees")
      ->capture_default_str();
  plan_cmd->add_option("--pitch", plan.pitch, "the pitch axis' reach")->capture_default_str();
  plan_cmd->add_option("--roll", plan.roll, "the roll axis' reach (0:0 on a two-axis table)")
      ->capture_default_str();
  plan_cmd->add_option("--inclination-deg", plan.inclination_deg, "the site's field")
      ->capture_default_str();
  plan_cmd
      ->add_option("--declination-deg", plan.declination_deg, "the site's, east of the yaw zero")
      ->capture_default_str();
  plan_cmd->add_option("--rate-deg-s", plan.rate_deg_per_s, "every axis' rate limit")
      ->capture_default_str();
  plan_cmd->add_option("--accel-deg-s2", plan.acceleration_deg_per_s2, "every axis' acceleration")
      ->capture_default_str();
  plan_cmd->add_option("--settle-s", plan.settle_s,
                       "after each move (default 0.5; with --daemon the job's default)");
  plan_cmd->add_option("--samples", plan.samples,
                       "readings kept per pose (default 10; with --daemon the configuration's)");
  plan_cmd->add_option("--discard", plan.discard,
                       "readings discarded per pose (default 0; with --daemon the "
                       "configuration's)");
  plan_cmd->add_option("--sample-rate-hz", plan.sample_rate_hz, "the instrument's")
      ->capture_default_str();
  plan_cmd
      ->add_option("--in-position-s", plan.in_position_s,
                   "the controller's time from arriving to reporting in position, per move")
      ->capture_default_str();
  plan_cmd->add_option("--restarts", plan.restarts, "random starts of the exchange")
      ->capture_default_str();
  plan_cmd->add_flag("--json", plan.json, "one JSON object");
  plan_cmd->add_flag("--daemon", plan.daemon,
                     "ask magrigd (PLAN): the rig, site and instrument of its configuration");
  magrig::cli::DaemonArgs d;
  auto& cal = d.calibration;
  auto* cal_cmd = app.add_subcommand(
      "calibration",
      "a job's calibration in the form firmware or tools read (docs/calibration-export.md)");
  cal_cmd->add_option("JOB", d.job, "job number (or --fit)");
  cal_cmd->add_option("--fit", cal.fit_file,
                      "FILE.json: the output of `magrigctl fit --json` instead");
  cal_cmd->add_option("--session", cal.session, "without_iron | with_iron (a job with both)");
  cal_cmd->add_option("--sensor", d.sensor, "ID: that sensor's calibration (a job of several)");
  cal_cmd->add_option("--format", cal.format, "json | yaml | ardupilot | px4 | c-header | matlab")
      ->capture_default_str();
  cal_cmd->add_option("--units", cal.units,
                      "nT | uT | mG | G for json, yaml, c-header, matlab (default nT)");
  cal_cmd->add_option("--instance", cal.instance, "ArduPilot compass 1-3, PX4 CAL_MAG0-3");
  cal_cmd->add_option("--name", cal.name, "the C header's identifier prefix")
      ->capture_default_str();
  cal_cmd->add_option("-o,--output", cal.output, "FILE (written whole or not at all)");
  magrig::cli::ApplyArgs apply;
  auto* apply_cmd = app.add_subcommand(
      "apply", "apply a calibration (magrigctl calibration --format json) to readings");
  apply_cmd->add_option("CAL.json", apply.calibration, "calibration")->required();
  apply_cmd->add_option("RAW.csv", apply.file, "readings with bx_nT,by_nT,bz_nT")->required();
  apply_cmd->add_option("-o,--output", apply.output, "FILE (written whole or not at all)");
  magrig::cli::FleetArgs fleet;
  auto* fleet_cmd = app.add_subcommand(
      "fleet", "the lab's PostgreSQL, read-only: jobs of every rig, a unit's calibrations");
  fleet_cmd->require_subcommand(1);
  const char* env_conninfo = std::getenv("MAGRIG_FLEET_CONNINFO");
  fleet.conninfo = env_conninfo ? env_conninfo : "";
  fleet_cmd->add_option("--conninfo", fleet.conninfo,
                        "libpq's connection string, never a password (or MAGRIG_FLEET_CONNINFO; "
                        "PGHOST, PGDATABASE, PGUSER… fill what it leaves out)");
  const char* env_pw = std::getenv("MAGRIG_FLEET_PASSWORD_FILE");
  fleet.password_file = env_pw ? env_pw : "";
  fleet_cmd->add_option("--password-file", fleet.password_file,
                        "the reader's password, first line, chmod 600 (or "
                        "MAGRIG_FLEET_PASSWORD_FILE; else ~/.pgpass)");
  fleet_cmd->add_flag("--json", fleet.json, "one JSON array");
  auto* fleet_jobs = fleet_cmd->add_subcommand("jobs", "every rig's replicated jobs, oldest first");
  fleet_jobs->add_option("--rig", fleet.rig, "ID: one rig's (its rig.id)");
  fleet_jobs->add_option("--since", fleet.since, "DATE: updated at or after (e.g. 2026-12-01)");
  auto* fleet_sensor = fleet_cmd->add_subcommand(
      "sensor", "every calibration of one unit on any rig: offsets with sd, Table 5");
  fleet_sensor->add_option("SERIAL", fleet.serial, "the unit's serial")->required();
  for (auto* sub : {fleet_jobs, fleet_sensor}) {
    sub->fallthrough();
    sub->add_flag("--json", fleet.json, "one JSON array");
  }
  const char* env_socket = std::getenv("MAGRIG_SOCKET");
  d.socket = env_socket ? env_socket : "/run/magrigd/magrigd.sock";
  app.add_option("--socket", d.socket, "magrigd's API socket (or MAGRIG_SOCKET)")
      ->capture_default_str();
  app.add_option("--tcp", d.tcp, "HOST:PORT: magrigd's TCP listener instead of the socket");
  app.add_option("--token-file", d.token_file,
                 "control over TCP: the file holding magrigd's token (api.tcp.token_file)");
  std::vector<std::pair<std::string, CLI::App*>> daemon_cmds;
  auto add = [&](const char* name, const char* help) {
    auto* c = app.add_subcommand(name, help);
    daemon_cmds.emplace_back(name, c);
    return c;
  };
  add("status", "daemon, devices and the current job")->add_flag("--json", d.json, "one JSON line");
  add("jobs", "list the jobs")->add_flag("--json", d.json, "one JSON line");
  add("estop", "emergency stop: all motion stops at once")
      ->add_flag("--json", d.json, "print the OK reply");
  add("reset",
      "clear the table's latched faults (e-stop, axis fault, limit) after checking the rig")
      ->add_flag("--json", d.json, "print the reset event");
  auto* submit = add("submit", "submit a calibration job; prints its number");
  submit->add_option("SPEC.json", d.submit.spec_file, "job spec (options below override it)");
  submit->add_option("--schedule", d.submit.schedule, "a named schedule, e.g. paper-18");
  submit->add_option("--count", d.submit.count, "or: this many well-spread attitudes");
  submit->add_option("--validation", d.submit.validation,
                     "named validation attitudes, e.g. paper-validation");
  submit->add_option("--sessions", d.submit.sessions, "without_iron,with_iron (default both)");
  submit->add_option("--samples", d.submit.samples_per_pose, "readings per pose");
  submit->add_option("--settle-s", d.submit.settle_s, "settle time after each move");
  submit->add_option("--method", d.submit.method,
                     "paper | sphere | diagonal | ellipsoid | vector | auto");
  submit->add_option("--reference-field-nT", d.submit.reference_field_nT, "known total field");
  submit->add_flag("--json", d.json, "print the SUBMITTED reply");
  for (const char* name :
       {"job", "result", "confirm", "abort", "resume", "watch", "wait", "export"}) {
    auto* c = add(name, name == std::string("job")       ? "one job with its results"
                        : name == std::string("result")  ? "a job's fits and Table 5"
                        : name == std::string("confirm") ? "confirm the operator step of a job"
                        : name == std::string("abort")   ? "abort a job (the table halts)"
                        : name == std::string("resume")
                            ? "resume an interrupted, failed or aborted job at its next pose"
                        : name == std::string("watch")
                            ? "follow a job (or, without JOB, the rig) as it goes, until it ends"
                        : name == std::string("wait")
                            ? "wait until a job ends: exit 0 done, 1 not done, 5 timeout"
                            : "the job's poses as the CSV `magrigctl fit` reads");
    c->add_option("JOB", d.job, "job number")->required(name != std::string("watch"));
    c->add_flag("--json", d.json,
                name == std::string("watch") ? "the events as JSON lines" : "JSON for scripts");
    if (name == std::string("wait"))
      c->add_option("--timeout", d.timeout_s, "seconds (default: no limit)");
    if (name == std::string("result"))
      c->add_option("--sensor", d.sensor, "one sensor's fits and Table 5 (a job of several)");
    if (name == std::string("export")) {
      c->add_option("--session", d.session, "without_iron | with_iron");
      c->add_option("--phase", d.phase, "calibration | validation");
      c->add_option("--sensor", d.sensor, "one sensor's rows (a job of several)");
      c->add_flag("--raw", d.raw,
                  "every reading with its time, attitude and rejection flag (CSV, or --json)");
    }
  }
  auto* history = add("history", "every calibration of one unit in the store, by its serial");
  history
      ->add_option("SERIAL", d.serial, "the instrument's serial, or the spec's sensors.ID.serial")
      ->required();
  history->add_flag("--json", d.json, "HISTORY's reply");
  auto* report =
      add("report", "the job's calibration report: one HTML file that opens offline and prints");
  report->add_option("JOB", d.job, "job number")->required();
  report->add_option("-o,--output", d.output, "FILE.html (written whole or not at all)");
  // Global options (--socket, --tcp, --token-file) after the subcommand too.
  for (auto* sub : app.get_subcommands({})) sub->fallthrough();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "magrigctl: " << e.what() << " (see magrigctl --help)\n";
    return 2;
  }
  if (*fit_cmd) return magrig::cli::run_fit(fit, std::cout, std::cerr);
  if (*fleet_cmd) {
    fleet.what = *fleet_jobs ? "jobs" : "sensor";
    return magrig::cli::run_fleet(fleet, std::cout, std::cerr);
  }
  if (*plan_cmd) {
    if (!plan.daemon) return magrig::cli::run_plan(plan, std::cout, std::cerr);
    for (const char* rig :
         {"--yaw", "--pitch", "--roll", "--inclination-deg", "--declination-deg", "--rate-deg-s",
          "--accel-deg-s2", "--sample-rate-hz", "--in-position-s"})
      if (plan_cmd->count(rig) > 0) {
        std::cerr << "magrigctl plan: " << rig
                  << " describes the rig; with --daemon, magrigd's configuration does\n";
        return 2;
      }
    d.plan = plan;
    d.json = plan.json;
    return magrig::cli::run_daemon_command("plan", d, std::cout, std::cerr);
  }
  if (*apply_cmd) return magrig::cli::run_apply(apply, std::cout, std::cerr);
  if (*cal_cmd) {
    if (!cal.fit_file.empty() && d.job) {
      std::cerr << "magrigctl calibration: give a JOB or --fit FILE.json, not both\n";
      return 2;
    }
    if (!cal.fit_file.empty()) return magrig::cli::run_calibration_file(cal, std::cout, std::cerr);
    if (!d.job) {
      std::cerr << "magrigctl calibration: give a JOB or --fit FILE.json\n";
      return 2;
    }
    return magrig::cli::run_daemon_command("calibration", d, std::cout, std::cerr);
  }
  for (const auto& [name, cmd] : daemon_cmds)
    if (*cmd) return magrig::cli::run_daemon_command(name, d, std::cout, std::cerr);
  return 2;
}
