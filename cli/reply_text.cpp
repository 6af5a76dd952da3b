#include "cli/reply_text.hpp"

#include "cli/reply_fields.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ostream>

namespace magrig::cli {
namespace {

std::string f(const char* format, double v) {
  char b[64];
  std::snprintf(b, sizeof b, format, v);
  return b;
}

std::string duration(double s) {
  const long t = std::lround(std::clamp(s, 0.0, 1e12));  // the server may send any number
  char b[32];
  if (t >= 3600)
    std::snprintf(b, sizeof b, "%ldh%02ldm", t / 3600, t / 60 % 60);
  else if (t >= 60)
    std::snprintf(b, sizeof b, "%ldm%02lds", t / 60, t % 60);
  else
    std::snprintf(b, sizeof b, "%lds", t);
  return b;
}

}  // namespace

void print_result(const nlohmann::json& result, std::ostream& out) {
  for (const char* session : {"without_iron", "with_iron"}) {
    if (result.contains("fit_errors") && result.at("fit_errors").contains(session))
      out << session << ": fit failed: " << result.at("fit_errors").at(session).value("code", "")
          << ": " << result.at("fit_errors").at(session).value("message", "") << "\n";
    if (!result.contains("sessions") || !result.at("sessions").contains(session)) continue;
    const auto& fit = result.at("sessions").at(session);
    out << session << ": field " << f("%.1f", fit.at("field_nT").get<double>()) << " nT ("
        << fit.at("field_convention").get<std::string>() << "), offset ["
        << f("%.1f", fit.at("offset_nT").at(0).get<double>()) << ", "
        << f("%.1f", fit.at("offset_nT").at(1).get<double>()) << ", "
        << f("%.1f", fit.at("offset_nT").at(2).get<double>()) << "] nT, residual rms "
        << f("%.2f", fit.at("residual_rms_nT").get<double>()) << " nT\n";
    if (fit.contains("summary")) {
      const auto& s = fit.at("summary");
      out << "  fit: " << s.value("termination", "") << ", " << whole_number_or(s, "inliers", 0)
          << " inliers, " << whole_number_or(s, "outliers", 0) << " outliers, "
          << (s.value("usable", false) ? "usable" : "NOT usable") << "\n";
      for (const auto& why : s.value("reasons", nlohmann::json::array()))
        out << "  not usable: " << why.get<std::string>() << "\n";
    }
    // Results stored before warnings had codes hold the message alone.
    for (const auto& w : fit.at("warnings"))
      if (w.is_string())
        out << "  warning: " << w.get<std::string>() << "\n";
      else
        out << "  warning [" << w.value("code", "") << "]: " << w.value("message", "") << "\n";
  }
  if (result.contains("comparison")) {
    const auto& c = result.at("comparison");
    out << "validation (total field, nT):\n   yaw  pitch   roll   without      with    error  "
           "corr.w/o corr.with   error\n";
    for (const auto& r : c.at("rows")) {
      const auto& a = r.at("attitude_deg");  // [yaw, pitch, roll]
      out << f("%6.1f", a.at(0).get<double>()) << f(" %6.1f", a.at(1).get<double>())
          << f(" %6.1f", a.at(2).get<double>())
          << f(" %9.1f", r.at("without_iron_total_nT").get<double>())
          << f(" %9.1f", r.at("with_iron_total_nT").get<double>())
          << f(" %8.1f", r.at("error_before_nT").get<double>())
          << f(" %9.1f", r.at("without_iron_corrected_nT").get<double>())
          << f(" %9.1f", r.at("with_iron_corrected_nT").get<double>())
          << f(" %7.1f", r.at("error_after_nT").get<double>()) << "\n";
    }
    out << "largest error " << f("%.1f", c.at("max_abs_error_before_nT").get<double>())
        << " nT before correction, " << f("%.1f", c.at("max_abs_error_after_nT").get<double>())
        << " nT after\n";
  }
}

void print_job(const nlohmann::json& j, std::ostream& out) {
  out << "job " << j.at("job") << ": " << j.at("state").get<std::string>();
  if (j.contains("reason")) out << " (" << j.at("reason").get<std::string>() << ")";
  out << "\nschedule " << j.at("spec").value("schedule_name", "") << ", "
      << j.at("spec").at("schedule").size() << " poses, " << j.at("spec").at("validation").size()
      << " validation; " << j.at("poses").size() << " poses and " << j.at("samples_stored")
      << " readings stored\n";
  if (j.contains("result")) print_result(j.at("result"), out);
}

std::string human_event(const nlohmann::json& e) {
  const std::string kind = e.value("event", "");
  const std::string job =
      e.contains("job") ? "job " + std::to_string(whole_number_at(e, "job")) : "";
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
                : " (magrigctl confirm " + std::to_string(whole_number_or(e, "job", 0)) + ")");
  } else if (kind == "pose") {
    line = job + ": " + e.value("session", "") + " " + e.value("phase", "") + " pose " +
           std::to_string(whole_number_or(e, "pose", 0)) + ": |B| " +
           f("%.1f", e.value("total_nT", 0.0)) + " nT (" +
           std::to_string(whole_number_or(e, "samples", 0)) + " readings, " +
           std::to_string(whole_number_or(e, "rejected", 0)) + " rejected)";
  } else {
    line = job + ": " + e.value("state", "");
    if (e.contains("session")) line += ", " + e.at("session").get<std::string>();
    if (e.contains("phase")) line += " " + e.at("phase").get<std::string>();
    if (e.contains("pose"))
      line += " pose " + std::to_string(whole_number_at(e, "pose")) + "/" +
              std::to_string(whole_number_at(e, "num_poses"));
    if (e.contains("reason")) line += " — " + e.at("reason").get<std::string>();
    if (e.contains("elapsed_s")) {
      line += "  [" + duration(e.at("elapsed_s").get<double>());
      if (e.contains("poses_total"))
        line += ", " + std::to_string(whole_number_or(e, "poses_done", 0)) + "/" +
                std::to_string(whole_number_at(e, "poses_total")) + " poses";
      if (e.contains("remaining_s")) line += ", about " + duration(e.at("remaining_s")) + " left";
      line += "]";
    }
  }
  return line;
}

}  // namespace magrig::cli
