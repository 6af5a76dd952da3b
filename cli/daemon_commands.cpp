#include "cli/daemon_commands.hpp"

#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>

#include "cli/api_client.hpp"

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

void print_job(const nlohmann::json& j, std::ostream& out) {
  out << "job " << j["job"] << ": " << j["state"].get<std::string>();
  if (j.contains("reason")) out << " (" << j["reason"].get<std::string>() << ")";
  out << "\nschedule " << j["spec"].value("schedule_name", "") << ", "
      << j["spec"]["schedule"].size() << " poses, " << j["spec"]["validation"].size()
      << " validation; " << j["poses"].size() << " poses and " << j["samples_stored"]
      << " readings stored\n";
  if (!j.contains("result")) return;
  for (const char* session : {"without_iron", "with_iron"}) {
    if (!j["result"]["sessions"].contains(session)) continue;
    const auto& fit = j["result"]["sessions"][session];
    out << session << ": field " << f("%.1f", fit["field_nT"].get<double>()) << " nT ("
        << fit["field_convention"].get<std::string>() << "), offset ["
        << f("%.1f", fit["offset_nT"][0].get<double>()) << ", "
        << f("%.1f", fit["offset_nT"][1].get<double>()) << ", "
        << f("%.1f", fit["offset_nT"][2].get<double>()) << "] nT, residual rms "
        << f("%.2f", fit["residual_rms_nT"].get<double>()) << " nT\n";
    for (const auto& w : fit["warnings"]) out << "  warning: " << w.get<std::string>() << "\n";
  }
  if (j["result"].contains("comparison")) {
    const auto& c = j["result"]["comparison"];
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
    auto w = call({{"class", "WATCH"}, {"enable", true}});
    if (w.is_null()) return kExitUnreachable;
    auto state_of = [&]() -> std::optional<nlohmann::json> {
      auto r = call({{"class", "JOB"}, {"job", a.job}});
      if (r.is_null() || r["class"] == "ERROR") {
        if (!r.is_null()) api_error(r, err);
        return std::nullopt;
      }
      return r;
    };
    if (a.job) {
      auto j = state_of();
      if (!j) return kExitError;
      if (ended((*j)["state"])) {
        if (command == "watch")
          out << nlohmann::json{{"class", "EVENT"},
                                {"event", "state"},
                                {"job", a.job},
                                {"state", (*j)["state"]}}
                     .dump()
              << "\n";
        const bool done = (*j)["state"] == "done";
        if (!done)
          err << "magrigctl: job " << a.job << " " << (*j)["state"].get<std::string>() << ": "
              << j->value("reason", "") << "\n";
        return done ? 0 : kExitError;
      }
    }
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
      if (a.job && e->value("job", 0L) != a.job) continue;
      if (command == "watch") out << e->dump() << std::endl;
      if (command == "wait" && e->contains("prompt") && (*e)["prompt"] != last_prompt) {
        last_prompt = (*e)["prompt"];
        err << "job " << a.job << " waits for the operator: " << last_prompt
            << " (magrigctl confirm " << a.job << ")\n";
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
