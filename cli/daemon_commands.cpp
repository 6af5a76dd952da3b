#include "cli/daemon_commands.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iostream>
#include <sstream>

#include "cli/api_client.hpp"
#include "cli/output_file.hpp"

namespace magrig::cli {
namespace {

constexpr int kExitError = 1, kExitUsage = 2, kExitUnreachable = 4, kExitTimeout = 5;
const std::chrono::milliseconds kRequestTimeout{10000};

bool ended(const std::string& state) {
  return state == "done" || state == "failed" || state == "aborted" || state == "interrupted";
}

int api_error(const nlohmann::json& reply, std::ostream& err) {
  err << "magrigctl: " << reply.value("code", "error") << ": " << reply.value("message", "")
      << "\n";
  return kExitError;
}

std::string f(const char* format, double v) {
  char b[64];
  std::snprintf(b, sizeof b, format, v);
  return b;
}

// The fits, each session's fit error, and Table 5 of a job's result.
void print_result(const nlohmann::json& result, std::ostream& out) {
  for (const char* session : {"without_iron", "with_iron"}) {
    if (result.contains("fit_errors") && result["fit_errors"].contains(session))
      out << session << ": fit failed: " << result["fit_errors"][session].value("code", "") << ": "
          << result["fit_errors"][session].value("message", "") << "\n";
    if (!result.contains("sessions") || !result["sessions"].contains(session)) continue;
    const auto& fit = result["sessions"][session];
    out << session << ": field " << f("%.1f", fit["field_nT"].get<double>()) << " nT ("
        << fit["field_convention"].get<std::string>() << "), offset ["
        << f("%.1f", fit["offset_nT"][0].get<double>()) << ", "
        << f("%.1f", fit["offset_nT"][1].get<double>()) << ", "
        << f("%.1f", fit["offset_nT"][2].get<double>()) << "] nT, residual rms "
        << f("%.2f", fit["residual_rms_nT"].get<double>()) << " nT\n";
    if (fit.contains("summary")) {
      const auto& s = fit["summary"];
      out << "  fit: " << s.value("termination", "") << ", " << s.value("inliers", 0)
          << " inliers, " << s.value("outliers", 0) << " outliers, "
          << (s.value("usable", false) ? "usable" : "NOT usable") << "\n";
      for (const auto& why : s.value("reasons", nlohmann::json::array()))
        out << "  not usable: " << why.get<std::string>() << "\n";
    }
    // Results stored before warnings had codes hold the message alone.
    for (const auto& w : fit["warnings"])
      if (w.is_string())
        out << "  warning: " << w.get<std::string>() << "\n";
      else
        out << "  warning [" << w.value("code", "") << "]: " << w.value("message", "") << "\n";
  }
  if (result.contains("comparison")) {
    const auto& c = result["comparison"];
    out << "validation (total field, nT):\n   yaw  pitch   roll   without      with    error  "
           "corr.w/o corr.with   error\n";
    for (const auto& r : c["rows"]) {
      out << f("%6.1f", r["attitude_deg"]["yaw"].get<double>())
          << f(" %6.1f", r["attitude_deg"]["pitch"].get<double>())
          << f(" %6.1f", r["attitude_deg"]["roll"].get<double>())
          << f(" %9.1f", r["without_iron_total_nT"].get<double>())
          << f(" %9.1f", r["with_iron_total_nT"].get<double>())
          << f(" %8.1f", r["error_before_nT"].get<double>())
          << f(" %9.1f", r["without_iron_corrected_nT"].get<double>())
          << f(" %9.1f", r["with_iron_corrected_nT"].get<double>())
          << f(" %7.1f", r["error_after_nT"].get<double>()) << "\n";
    }
    out << "largest error " << f("%.1f", c["max_abs_error_before_nT"].get<double>())
        << " nT before correction, " << f("%.1f", c["max_abs_error_after_nT"].get<double>())
        << " nT after\n";
  }
}

void print_job(const nlohmann::json& j, std::ostream& out) {
  out << "job " << j["job"] << ": " << j["state"].get<std::string>();
  if (j.contains("reason")) out << " (" << j["reason"].get<std::string>() << ")";
  out << "\nschedule " << j["spec"].value("schedule_name", "") << ", "
      << j["spec"]["schedule"].size() << " poses, " << j["spec"]["validation"].size()
      << " validation; " << j["poses"].size() << " poses and " << j["samples_stored"]
      << " readings stored\n";
  if (j.contains("result")) print_result(j["result"], out);
}

std::string duration(double s) {
  const long t = std::lround(std::max(0.0, s));
  char b[32];
  if (t >= 3600)
    std::snprintf(b, sizeof b, "%ldh%02ldm", t / 3600, t / 60 % 60);
  else if (t >= 60)
    std::snprintf(b, sizeof b, "%ldm%02lds", t / 60, t % 60);
  else
    std::snprintf(b, sizeof b, "%lds", t);
  return b;
}

// One event as a line for people (magrigctl watch without --json).
std::string human_event(const nlohmann::json& e) {
  const std::string kind = e.value("event", "");
  const std::string job = e.contains("job") ? "job " + std::to_string(e["job"].get<long>()) : "";
  std::string line;
  if (kind == "alarm") {
    line = "ALARM " + e.value("alarm", "") +
           (e.value("ok", false) ? ": written" : ": FAILED: " + e.value("error", ""));
  } else if (kind == "reset") {
    line = e.value("ok", false) ? "reset: the latched faults are cleared"
                                : "reset failed: " + e.value("error", "");
  } else if (kind == "operator" || e.contains("prompt")) {
    line = job + " waits for the operator: " + e.value("prompt", "") +
           (e.value("operator_steps", "") == "auto"
                ? " (operator_steps auto: not waited for)"
                : " (magrigctl confirm " + std::to_string(e.value("job", 0L)) + ")");
  } else if (kind == "pose") {
    line = job + ": " + e.value("session", "") + " " + e.value("phase", "") + " pose " +
           std::to_string(e.value("pose", 0)) + ": |B| " + f("%.1f", e.value("total_nT", 0.0)) +
           " nT (" + std::to_string(e.value("samples", 0)) + " readings, " +
           std::to_string(e.value("rejected", 0)) + " rejected)";
  } else {
    line = job + ": " + e.value("state", "");
    if (e.contains("session")) line += ", " + e["session"].get<std::string>();
    if (e.contains("phase")) line += " " + e["phase"].get<std::string>();
    if (e.contains("pose"))
      line += " pose " + std::to_string(e["pose"].get<int>()) + "/" +
              std::to_string(e["num_poses"].get<int>());
    if (e.contains("reason")) line += " — " + e["reason"].get<std::string>();
    if (e.contains("elapsed_s")) {
      line += "  [" + duration(e["elapsed_s"].get<double>());
      if (e.contains("poses_total"))
        line += ", " + std::to_string(e.value("poses_done", 0)) + "/" +
                std::to_string(e["poses_total"].get<int>()) + " poses";
      if (e.contains("remaining_s")) line += ", about " + duration(e["remaining_s"]) + " left";
      line += "]";
    }
  }
  return line;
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

bool selected(const DaemonArgs& a, const std::string& session, const std::string& phase) {
  return (a.session.empty() || a.session == session) && (a.phase.empty() || a.phase == phase);
}

// `export --raw`: the pages of EXPORT raw, one after the other, as one CSV or one JSON object;
// written as they come, so memory stays one page whatever the job's size.
int export_readings(const DaemonArgs& a, const std::function<nlohmann::json(nlohmann::json)>& call,
                    std::ostream& out, std::ostream& err) {
  long after = 0;
  bool first = true;
  if (a.json) out << "{\"job\":" << a.job << ",\"readings\":[";
  while (true) {
    nlohmann::json request{{"class", "EXPORT"}, {"job", a.job}, {"raw", true}, {"after", after}};
    if (a.json) request["format"] = "json";
    const nlohmann::json r = call(request);
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json) {
      const auto readings = r.value("readings", nlohmann::json::array());
      for (const auto& x : readings) {
        if (!selected(a, x.value("session", ""), x.value("phase", ""))) continue;
        out << (first ? "" : ",") << x.dump();
        first = false;
      }
    } else {
      std::stringstream in(r.value("csv", ""));
      std::string line;
      while (std::getline(in, line)) {
        const auto c1 = line.find(','), c2 = line.find(',', c1 + 1);
        const bool header = line.rfind("session,", 0) == 0;
        if (header || selected(a, line.substr(0, c1), line.substr(c1 + 1, c2 - c1 - 1)))
          out << line << "\n";
      }
    }
    if (!r.value("more", false)) break;
    const long next = r.value("next", after);
    if (next <= after) {  // a page that moves nothing on would repeat for ever
      err << "magrigctl: EXPORT raw: the page after " << after << " did not move on\n";
      return kExitError;
    }
    after = next;
  }
  if (a.json) out << "]}\n";
  out.flush();
  return 0;
}

}  // namespace

int run_daemon_command(const std::string& command, const DaemonArgs& a, std::ostream& out,
                       std::ostream& err) {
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
  std::string io;
  auto call = [&](nlohmann::json m) {
    auto r = client.request(std::move(m), kRequestTimeout, &io);
    if (r.is_null()) err << "magrigctl: " << io << "\n";
    return r;
  };
  if (command == "status" || command == "jobs" || command == "estop") {
    const std::string cls = command == "status" ? "STATUS" : command == "jobs" ? "JOBS" : "ESTOP";
    auto r = call({{"class", cls}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (command == "jobs" && !a.json) {
      for (const auto& j : r["jobs"])
        out << j["job"] << "  " << j["state"].get<std::string>() << "  "
            << j.value("schedule_name", "")
            << (j.contains("reason") ? "  (" + j["reason"].get<std::string>() + ")" : "") << "\n";
      return 0;
    }
    if (command == "estop" && !a.json) {  // the EVENT alarm reports the outcome
      out << "emergency stop requested\n";
      return 0;
    }
    out << r.dump(a.json ? -1 : 2) << "\n";
    return 0;
  }
  if (command == "plan") {
    auto r = call(plan_message(a.plan));
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json) {
      r.erase("class");
      r.erase("id");
      out << r.dump() << "\n";
    } else {
      print_plan(r, out);
    }
    return 0;
  }
  if (command == "submit") {
    auto r = call({{"class", "SUBMIT"}, {"spec", *spec}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json)
      out << r.dump() << "\n";
    else
      out << r["job"] << "\n";
    return 0;
  }
  if (command == "reset") {
    // RESET is done on the runner's thread; its outcome comes as a `reset` event.
    auto w = call({{"class", "WATCH"}, {"enable", true}});
    if (w.is_null()) return kExitUnreachable;
    auto r = call({{"class", "RESET"}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (std::chrono::steady_clock::now() < deadline) {
      auto e = client.next_event(std::chrono::milliseconds(500), &io);
      if (!e) {
        if (!io.empty()) {
          err << "magrigctl: " << io << "\n";
          return kExitUnreachable;
        }
        continue;
      }
      if (e->value("event", "") != "reset") continue;
      if (a.json)
        out << e->dump() << "\n";
      else if (e->value("ok", false))
        out << "the turntable's latched faults are cleared\n";
      if (!e->value("ok", false)) {
        err << "magrigctl: reset: " << e->value("error", "") << "\n";
        return kExitError;
      }
      return 0;
    }
    err << "magrigctl: no outcome of the reset within 60 s\n";
    return kExitTimeout;
  }
  if (command == "result") {
    auto r = call({{"class", "JOB"}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (!r.contains("result")) {
      err << "magrigctl: job " << a.job << " has no result (it is " << r["state"].get<std::string>()
          << ")\n";
      return kExitError;
    }
    if (a.json)
      out << r["result"].dump() << "\n";
    else
      print_result(r["result"], out);
    return r["state"] == "done" ? 0 : kExitError;
  }
  if (command == "report") {
    auto r = call({{"class", "REPORT"}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    Output o(a.output, out);
    if (auto e = o.open_error()) {
      err << "magrigctl report: " << *e << "\n";
      return kExitUsage;
    }
    o.stream() << r.value("html", "");
    if (auto e = o.commit()) {
      err << "magrigctl report: " << *e << "\n";
      return kExitError;
    }
    return 0;
  }
  if (command == "calibration") {
    auto r = call({{"class", "JOB"}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (!r.contains("result")) {
      err << "magrigctl calibration: job " << a.job << " has no result (it is "
          << r["state"].get<std::string>() << ")\n";
      return kExitError;
    }
    return write_job_calibration(a.job, r["result"], a.calibration, out, err);
  }
  if (command == "confirm" || command == "abort" || command == "resume") {
    std::string cls = command;
    for (auto& c : cls) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    auto r = call({{"class", cls}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json) out << r.dump() << "\n";
    return 0;
  }
  if (command == "job") {
    auto r = call({{"class", "JOB"}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json)
      out << r.dump() << "\n";
    else
      print_job(r, out);
    return 0;
  }
  if (command == "export" && a.raw) return export_readings(a, call, out, err);
  if (command == "export") {
    auto r = call({{"class", "EXPORT"}, {"job", a.job}});
    if (r.is_null()) return kExitUnreachable;
    if (r["class"] == "ERROR") return api_error(r, err);
    if (a.json) {
      out << r.dump() << "\n";
      return 0;
    }
    std::stringstream in(r["csv"].get<std::string>());
    std::string line;
    bool header = true;
    while (std::getline(in, line)) {
      const bool keep =
          header || ((a.session.empty() || line.rfind(a.session + ",", 0) == 0) &&
                     (a.phase.empty() || line.find("," + a.phase + ",") != std::string::npos));
      if (keep) out << line << "\n";
      header = false;
    }
    return 0;
  }
  if (command == "watch" || command == "wait") {
    // WATCH with the job sends its present state first: a prompt already pending, or a job
    // already ended (also a queued one that was aborted), is seen at once.
    nlohmann::json watch{{"class", "WATCH"}, {"enable", true}};
    if (a.job) watch["job"] = a.job;
    auto w = call(watch);
    if (w.is_null()) return kExitUnreachable;
    if (w["class"] == "ERROR") return api_error(w, err);
    const auto deadline = a.timeout_s > 0
                              ? std::chrono::steady_clock::now() +
                                    std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                        std::chrono::duration<double>(a.timeout_s))
                              : std::chrono::steady_clock::time_point::max();
    std::string last_prompt;
    while (true) {
      if (std::chrono::steady_clock::now() >= deadline) {
        err << "magrigctl: job " << a.job << " still running after " << a.timeout_s << " s\n";
        return kExitTimeout;
      }
      auto e = client.next_event(std::chrono::milliseconds(500), &io);
      if (!e) {
        if (!io.empty()) {
          err << "magrigctl: " << io << "\n";
          return kExitUnreachable;
        }
        continue;
      }
      if (a.job && e->value("job", 0L) != a.job && e->value("event", "") != "alarm") continue;
      if (command == "watch") out << (a.json ? e->dump() : human_event(*e)) << std::endl;
      if (command == "wait" && e->contains("prompt") && (*e)["prompt"] != last_prompt) {
        last_prompt = (*e)["prompt"];
        err << human_event(*e) << "\n";
      }
      if (a.job && e->value("event", "") == "state" && ended(e->value("state", ""))) {
        const bool done = (*e)["state"] == "done";
        if (!done)
          err << "magrigctl: job " << a.job << " " << (*e)["state"].get<std::string>() << ": "
              << e->value("reason", "") << "\n";
        return done ? 0 : kExitError;
      }
    }
  }
  err << "magrigctl: unknown command " << command << "\n";
  return kExitUsage;
}

}  // namespace magrig::cli
