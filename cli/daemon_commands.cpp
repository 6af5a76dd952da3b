#include "cli/daemon_commands.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <iostream>
#include <sstream>

#include "cli/api_client.hpp"
#include "cli/output_file.hpp"
#include "cli/reply_fields.hpp"
#include "cli/reply_text.hpp"
#include "protocol/job_state.hpp"

namespace magrig::cli {
namespace {

constexpr int kExitError = 1, kExitUsage = 2, kExitUnreachable = 4, kExitTimeout = 5;
const std::chrono::milliseconds kRequestTimeout{10000};

bool ended(const std::string& state) {
  const auto s = protocol::parse_job_state(state);
  return s && protocol::run_ended(*s);
}

// A state that is not a string throws nlohmann's type_error: an unusable daemon (exit 4).
bool is_done(const nlohmann::json& state) {
  return state.get<std::string>() == protocol::to_string(protocol::JobState::done);
}

int api_error(const nlohmann::json& reply, std::ostream& err) {
  err << "magrigctl: " << reply.value("code", "error") << ": " << reply.value("message", "")
      << "\n";
  return kExitError;
}

std::optional<nlohmann::json> build_spec(const SubmitArgs& a, std::ostream& err) {
  nlohmann::json spec = nlohmann::json::object();
  if (!a.spec_file.empty()) {
    std::ifstream in(a.spec_file);
    if (!in) {
      err << "magrigctl submit: " << a.spec_file << ": cannot open\n";
      return std::nullopt;
    }
    spec = nlohmann::json::parse(in, nullptr, false);
    if (spec.is_discarded() || !spec.is_object()) {
      err << "magrigctl submit: " << a.spec_file << ": not a JSON object\n";
      return std::nullopt;
    }
  }
  if (!a.schedule.empty()) spec["schedule"] = a.schedule;
  if (a.count > 0) spec["schedule"] = {{"count", a.count}};
  if (!a.validation.empty()) spec["validation"] = a.validation;
  if (!a.sessions.empty()) {
    spec["sessions"] = nlohmann::json::array();
    std::stringstream ss(a.sessions);
    std::string s;
    while (std::getline(ss, s, ',')) spec["sessions"].push_back(s);
  }
  if (a.samples_per_pose) spec["samples_per_pose"] = *a.samples_per_pose;
  if (a.settle_s) spec["settle_s"] = *a.settle_s;
  if (!a.method.empty()) spec["method"] = a.method;
  if (a.reference_field_nT) spec["reference_field_nT"] = *a.reference_field_nT;
  if (!spec.contains("schedule")) {
    err << "magrigctl submit: give a SPEC.json, --schedule NAME or --count N\n";
    return std::nullopt;
  }
  return spec;
}

// One connection's commands: the client, the arguments, the streams, and the exit status of a
// request that got no usable reply.
struct Session {
  const DaemonArgs& a;
  ApiClient& client;
  std::ostream& out;
  std::ostream& err;
  std::optional<nlohmann::json> spec;  // submit
  std::string io;
  int status = 0;

  // The reply; nullopt when there is none (status 4, the reason printed) or it is an ERROR
  // (status 1, code and message printed).
  std::optional<nlohmann::json> ask(nlohmann::json m) {
    auto r = client.request(std::move(m), kRequestTimeout, &io);
    if (r.is_null()) {
      err << "magrigctl: " << io << "\n";
      status = kExitUnreachable;
      return std::nullopt;
    }
    if (r["class"] == "ERROR") {
      status = api_error(r, err);
      return std::nullopt;
    }
    return r;
  }
  nlohmann::json job_request() const { return {{"class", "JOB"}, {"job", a.job}}; }
  // The next event within half a second; nullopt also when none came (status stays 0) or the
  // connection is unusable (status 4, the reason printed).
  std::optional<nlohmann::json> next_event() {
    auto e = client.next_event(std::chrono::milliseconds(500), &io);
    if (!e && !io.empty()) {
      err << "magrigctl: " << io << "\n";
      status = kExitUnreachable;
    }
    return e;
  }
};

int query(Session& s, const std::string& command) {
  const std::string cls = command == "status" ? "STATUS" : command == "jobs" ? "JOBS" : "ESTOP";
  auto r = s.ask({{"class", cls}});
  if (!r) return s.status;
  if (command == "jobs" && !s.a.json) {
    for (const auto& j : r->at("jobs"))
      s.out << j.at("job") << "  " << j.at("state").get<std::string>() << "  "
            << j.value("schedule_name", "")
            << (j.contains("reason") ? "  (" + j.at("reason").get<std::string>() + ")" : "")
            << "\n";
    return 0;
  }
  if (command == "estop" && !s.a.json) {  // the EVENT alarm reports the outcome
    s.out << "emergency stop requested\n";
    return 0;
  }
  s.out << r->dump(s.a.json ? -1 : 2) << "\n";
  return 0;
}

int plan(Session& s, const std::string&) {
  auto r = s.ask(plan_message(s.a.plan));
  if (!r) return s.status;
  if (s.a.json) {
    r->erase("class");
    r->erase("id");
    s.out << r->dump() << "\n";
  } else {
    print_plan(*r, s.out);
  }
  return 0;
}

int submit(Session& s, const std::string&) {
  auto r = s.ask({{"class", "SUBMIT"}, {"spec", *s.spec}});
  if (!r) return s.status;
  if (s.a.json)
    s.out << r->dump() << "\n";
  else
    s.out << r->at("job") << "\n";
  return 0;
}

// RESET is done on the runner's thread; its outcome comes as a `reset` event.
int reset(Session& s, const std::string&) {
  if (!s.ask({{"class", "WATCH"}, {"enable", true}})) return s.status;
  if (!s.ask({{"class", "RESET"}})) return s.status;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (std::chrono::steady_clock::now() < deadline) {
    auto e = s.next_event();
    if (!e) {
      if (s.status) return s.status;
      continue;
    }
    if (e->value("event", "") != "reset") continue;
    const bool ok = e->value("ok", false);
    if (s.a.json)
      s.out << e->dump() << "\n";
    else if (ok)
      s.out << "the turntable's latched faults are cleared\n";
    if (!ok) {
      s.err << "magrigctl: reset: " << e->value("error", "") << "\n";
      return kExitError;
    }
    return 0;
  }
  s.err << "magrigctl: no outcome of the reset within 60 s\n";
  return kExitTimeout;
}

// JOB's reply when it carries a result; else the job's state is named (status 1).
std::optional<nlohmann::json> job_with_result(Session& s, const std::string& command) {
  auto r = s.ask(s.job_request());
  if (!r) return std::nullopt;
  if (!r->contains("result")) {
    s.err << "magrigctl " << command << ": job " << s.a.job << " has no result (it is "
          << r->at("state").get<std::string>() << ")\n";
    s.status = kExitError;
    return std::nullopt;
  }
  return r;
}

// The result of the sensor --sensor names (a job of several keeps each one's in result.sensors;
// a job of one, its own at the top level), or the whole result without --sensor; nullopt when
// the job has no such sensor, after saying so.
std::optional<nlohmann::json> sensor_result(Session& s, const nlohmann::json& job,
                                            const std::string& command) {
  const nlohmann::json& result = job.at("result");
  if (s.a.sensor.empty()) return result;
  std::vector<std::string> ids;
  const nlohmann::json& listed = result.contains("sensors") ? result["sensors"]
                                 : job.contains("spec") && job["spec"].contains("sensors")
                                     ? job["spec"]["sensors"]
                                     : nlohmann::json::object();
  for (const auto& [id, _] : listed.items()) ids.push_back(id);
  if (std::find(ids.begin(), ids.end(), s.a.sensor) == ids.end()) {
    std::string known;
    for (const auto& id : ids) known += (known.empty() ? "" : ", ") + id;
    s.err << "magrigctl " << command << ": job " << s.a.job << " has no sensor " << s.a.sensor
          << " (its sensors: " << (known.empty() ? "not recorded" : known) << ")\n";
    s.status = kExitError;
    return std::nullopt;
  }
  if (!result.contains("sensors")) return result;  // the job's one sensor
  nlohmann::json one = result["sensors"][s.a.sensor];
  for (const char* shared : {"session_time_s", "adaptive"})
    if (result.contains(shared)) one[shared] = result[shared];
  return one;
}

int result(Session& s, const std::string& command) {
  auto r = job_with_result(s, command);
  if (!r) return s.status;
  const auto chosen = sensor_result(s, *r, command);
  if (!chosen) return s.status;
  if (s.a.json)
    s.out << chosen->dump() << "\n";
  else
    print_result(*chosen, s.out);
  if (is_done(r->at("state"))) return 0;
  // A result of a job that did not end done (one session's fit kept, then a fault): printed,
  // and the status says it is not the job's outcome.
  s.err << "magrigctl " << command << ": job " << s.a.job << " is "
        << r->at("state").get<std::string>() << ", not done: its result is partial\n";
  return kExitError;
}

int calibration(Session& s, const std::string& command) {
  auto r = job_with_result(s, command);
  if (!r) return s.status;
  const auto chosen = sensor_result(s, *r, command);
  if (!chosen) return s.status;
  return write_job_calibration(s.a.job, s.a.sensor, *chosen, s.a.calibration, s.out, s.err);
}

int report(Session& s, const std::string&) {
  auto r = s.ask({{"class", "REPORT"}, {"job", s.a.job}});
  if (!r) return s.status;
  Output o(s.a.output, s.out);
  if (auto e = o.open_error()) {
    s.err << "magrigctl report: " << *e << "\n";
    return kExitUsage;
  }
  o.stream() << r->value("html", "");
  if (auto e = o.commit()) {
    s.err << "magrigctl report: " << *e << "\n";
    return kExitError;
  }
  return 0;
}

int job_action(Session& s, const std::string& command) {
  std::string cls = command;
  for (auto& c : cls) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  auto r = s.ask({{"class", cls}, {"job", s.a.job}});
  if (!r) return s.status;
  if (s.a.json) s.out << r->dump() << "\n";
  return 0;
}

int job(Session& s, const std::string&) {
  auto r = s.ask(s.job_request());
  if (!r) return s.status;
  if (s.a.json)
    s.out << r->dump() << "\n";
  else
    print_job(*r, s.out);
  return 0;
}

bool selected(const DaemonArgs& a, const std::string& session, const std::string& phase,
              const std::string& sensor) {
  return (a.session.empty() || a.session == session) && (a.phase.empty() || a.phase == phase) &&
         (a.sensor.empty() || a.sensor == sensor);
}

// A row of EXPORT's CSV (poses or readings) against --session, --phase and --sensor: session and
// phase are its first two columns, the sensor its last.
bool selected_csv_row(const DaemonArgs& a, const std::string& line) {
  const auto c1 = line.find(','), c2 = line.find(',', c1 + 1), last = line.rfind(',');
  if (c1 == std::string::npos || c2 == std::string::npos) return false;
  return selected(a, line.substr(0, c1), line.substr(c1 + 1, c2 - c1 - 1), line.substr(last + 1));
}

// `export --raw`: the pages of EXPORT raw, one after the other, as one CSV or one JSON object;
// written as they come, so memory stays one page whatever the job's size.
int export_readings(Session& s) {
  const DaemonArgs& a = s.a;
  long after = 0;
  bool first = true;
  if (a.json) s.out << "{\"job\":" << a.job << ",\"readings\":[";
  while (true) {
    nlohmann::json request{{"class", "EXPORT"}, {"job", a.job}, {"raw", true}, {"after", after}};
    if (a.json) request["format"] = "json";
    const auto r = s.ask(request);
    if (!r) return s.status;
    if (a.json) {
      for (const auto& x : r->value("readings", nlohmann::json::array())) {
        if (!selected(a, x.value("session", ""), x.value("phase", ""), x.value("sensor", "")))
          continue;
        s.out << (first ? "" : ",") << x.dump();
        first = false;
      }
    } else {
      std::stringstream in(r->value("csv", ""));
      std::string line;
      while (std::getline(in, line)) {
        if (line.rfind("session,", 0) == 0 || selected_csv_row(a, line)) s.out << line << "\n";
      }
    }
    if (!r->value("more", false)) break;
    const long next = whole_number_or(*r, "next", after);
    if (next <= after) {  // a page that moves nothing on would repeat for ever
      s.err << "magrigctl: EXPORT raw: the page after " << after << " did not move on\n";
      return kExitError;
    }
    after = next;
  }
  if (a.json) s.out << "]}\n";
  s.out.flush();
  return 0;
}

int export_poses(Session& s, const std::string&) {
  if (s.a.raw) return export_readings(s);
  auto r = s.ask({{"class", "EXPORT"}, {"job", s.a.job}});
  if (!r) return s.status;
  if (s.a.json) {
    s.out << r->dump() << "\n";
    return 0;
  }
  std::stringstream in(r->at("csv").get<std::string>());
  std::string line;
  bool header = true;
  while (std::getline(in, line)) {
    if (header || selected_csv_row(s.a, line)) s.out << line << "\n";
    header = false;
  }
  return 0;
}

// watch and wait. WATCH with the job sends its present state first: a prompt already pending,
// or a job already ended (also a queued one that was aborted), is seen at once.
int watch(Session& s, const std::string& command) {
  const DaemonArgs& a = s.a;
  nlohmann::json request{{"class", "WATCH"}, {"enable", true}};
  if (a.job) request["job"] = a.job;
  if (!s.ask(request)) return s.status;
  const auto deadline = a.timeout_s > 0
                            ? std::chrono::steady_clock::now() +
                                  std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                      std::chrono::duration<double>(a.timeout_s))
                            : std::chrono::steady_clock::time_point::max();
  std::string last_prompt;
  while (true) {
    if (std::chrono::steady_clock::now() >= deadline) {
      s.err << "magrigctl: job " << a.job << " still running after " << a.timeout_s << " s\n";
      return kExitTimeout;
    }
    auto e = s.next_event();
    if (!e) {
      if (s.status) return s.status;
      continue;
    }
    if (a.job && whole_number_or(*e, "job", 0) != a.job && e->value("event", "") != "alarm")
      continue;
    if (command == "watch") s.out << (a.json ? e->dump() : human_event(*e)) << std::endl;
    if (command == "wait" && e->contains("prompt") && e->at("prompt") != last_prompt) {
      last_prompt = e->at("prompt").get<std::string>();
      s.err << human_event(*e) << "\n";
    }
    if (a.job && e->value("event", "") == "state" && ended(e->value("state", ""))) {
      const bool done = is_done(e->at("state"));
      if (!done)
        s.err << "magrigctl: job " << a.job << " " << e->at("state").get<std::string>() << ": "
              << e->value("reason", "") << "\n";
      return done ? 0 : kExitError;
    }
  }
}

struct Command {
  const char* name;
  int (*run)(Session&, const std::string& command);
};
// history SERIAL: every calibration of that unit, a line each (or HISTORY's reply, --json).
int history(Session& s, const std::string&) {
  auto r = s.ask({{"class", "HISTORY"}, {"serial", s.a.serial}});
  if (!r) return s.status;
  if (s.a.json) {
    s.out << r->dump() << "\n";
    return 0;
  }
  const auto list = r->value("calibrations", nlohmann::json::array());
  if (list.empty()) {
    s.out << "no calibrations of serial " << s.a.serial << " in the store\n";
    return 0;
  }
  for (const auto& c : list) {
    const std::time_t t = static_cast<std::time_t>(c.value("updated", 0.0));
    char when[32];
    std::strftime(when, sizeof when, "%Y-%m-%d %H:%M:%S", std::gmtime(&t));
    s.out << "job " << c.value("job", 0L) << "  sensor " << c.value("sensor", "") << "  "
          << c.value("state", "") << "  " << when << " UTC";
    const nlohmann::json sessions = c.value("sessions", nlohmann::json::object());
    for (const auto& [session, fit] : sessions.items()) {
      char line[160];
      const auto ofs = fit.value("offset_nT", nlohmann::json::array());
      if (ofs.size() == 3 && fit.value("residual_rms_nT", nlohmann::json()).is_number())
        std::snprintf(line, sizeof line, "  %s: offset %.1f %.1f %.1f nT, residual %.2f nT",
                      session.c_str(), ofs[0].get<double>(), ofs[1].get<double>(),
                      ofs[2].get<double>(), fit["residual_rms_nT"].get<double>());
      else
        std::snprintf(line, sizeof line, "  %s", session.c_str());
      s.out << line;
    }
    if (c.contains("failed")) s.out << "  (failed: " << c["failed"].get<std::string>() << ")";
    s.out << "\n";
  }
  return 0;
}

constexpr Command kCommands[] = {
    {"status", query},
    {"jobs", query},
    {"estop", query},
    {"plan", plan},
    {"submit", submit},
    {"reset", reset},
    {"result", result},
    {"report", report},
    {"calibration", calibration},
    {"confirm", job_action},
    {"abort", job_action},
    {"resume", job_action},
    {"job", job},
    {"export", export_poses},
    {"history", history},
    {"watch", watch},
    {"wait", watch},
};

}  // namespace

int run_daemon_command(const std::string& command, const DaemonArgs& a, std::ostream& out,
                       std::ostream& err) {
  const Command* found = nullptr;
  for (const auto& c : kCommands)
    if (command == c.name) found = &c;
  if (!found) {
    err << "magrigctl: unknown command " << command << "\n";
    return kExitUsage;
  }
  std::optional<nlohmann::json> spec;
  if (command == "submit" && !(spec = build_spec(a.submit, err))) return kExitUsage;
  ApiClient client;
  if (!a.token_file.empty()) {
    std::ifstream in(a.token_file);
    std::string token;
    if (!in || !std::getline(in, token) || token.empty()) {
      err << "magrigctl: --token-file " << a.token_file << ": cannot read a token\n";
      return kExitUsage;
    }
    while (!token.empty() && (token.back() == '\r' || token.back() == ' ')) token.pop_back();
    client.set_token(token);
  }
  if (auto e = a.tcp.empty() ? client.connect(a.socket, std::chrono::seconds(5))
                             : client.connect_tcp(a.tcp, std::chrono::seconds(5))) {
    err << "magrigctl: " << *e << "\n";
    return kExitUnreachable;
  }
  Session s{a, client, out, err, std::move(spec), {}, 0};
  try {
    return found->run(s, command);
  } catch (const nlohmann::json::exception& e) {
    // A reply that is an object with a class but not docs/api.md's shape: the daemon is not one
    // this magrigctl can use, like one that sends no JSON at all.
    err << "magrigctl: magrigd's reply cannot be read (" << e.what() << ")\n";
    return kExitUnreachable;
  }
}

}  // namespace magrig::cli
