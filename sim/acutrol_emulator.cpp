#include "sim/acutrol_emulator.hpp"

#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <vector>

namespace magrig::sim {
namespace {

constexpr std::size_t kErrorQueueLength = 16;

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '\r'))
    s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

std::vector<std::string_view> split(std::string_view s, char sep) {
  std::vector<std::string_view> out;
  while (true) {
    const auto at = s.find(sep);
    out.push_back(trim(s.substr(0, at)));
    if (at == std::string_view::npos) return out;
    s.remove_prefix(at + 1);
  }
}

// A header level abbreviates its keyword: any non-empty prefix, in any case.
bool abbreviates(std::string_view level, std::string_view keyword) {
  if (level.empty() || level.size() > keyword.size()) return false;
  for (std::size_t i = 0; i < level.size(); ++i)
    if (std::toupper(static_cast<unsigned char>(level[i])) != keyword[i]) return false;
  return true;
}

bool number(std::string_view text, double& out) {
  const std::string s(text);
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return !s.empty() && end == s.c_str() + s.size() && std::isfinite(out);
}

std::string fixed(double v) {
  char b[48];
  std::snprintf(b, sizeof b, "%.6f", v);
  return b;
}

}  // namespace

void AcutrolEmulator::power_on() {
  for (int n = 0; n < 3; ++n) release(n);
  fault_reported_ = {false, false, false};
  errors_.clear();
}

void AcutrolEmulator::error(int code, std::string text) {
  if (errors_.size() >= kErrorQueueLength) {
    errors_.back() = {-350, "Queue overflow"};
    return;
  }
  errors_.emplace_back(code, std::move(text));
}

void AcutrolEmulator::release(int n) {
  closed_[static_cast<size_t>(n)] = false;
  position_mode_[static_cast<size_t>(n)] = false;
  table_.axis(n).enabled = false;  // the drive is released: a moving axis decelerates to rest
}

void AcutrolEmulator::report_faults() {
  for (int n = 0; n < 3; ++n) {
    const SimAxis& a = table_.axis(n);
    const bool faulted = a.fault || a.following_error || a.limit_switch != 0;
    auto& reported = fault_reported_[static_cast<size_t>(n)];
    if (faulted && !reported) {
      if (a.limit_switch != 0)
        error(302, "Axis " + std::to_string(n + 1) + " limit switch " +
                       (a.limit_switch > 0 ? "+" : "-"));
      else
        error(301, "Axis " + std::to_string(n + 1) + " drive fault, code " +
                       std::to_string(a.error_code));
      release(n);
    }
    reported = faulted;
  }
}

std::string AcutrolEmulator::line(std::string_view text) {
  report_faults();
  std::string replies;
  for (const auto cmd : split(text, ';')) {
    if (cmd.empty()) continue;
    if (!command(cmd, replies)) break;  // a command in error ends its line
  }
  return replies.empty() ? "" : replies + "\n";
}

bool AcutrolEmulator::command(std::string_view cmd, std::string& replies) {
  const auto space = cmd.find_first_of(" \t");
  std::string_view header = cmd.substr(0, space);
  const std::string_view rest = space == std::string_view::npos ? "" : trim(cmd.substr(space));
  std::vector<std::string_view> params;
  if (!rest.empty()) params = split(rest, ',');
  const bool query = !header.empty() && header.back() == '?';
  if (query) header.remove_suffix(1);
  auto reply = [&](const std::string& r) {
    replies += (replies.empty() ? "" : ";") + r;
    return true;
  };
  auto want = [&](std::size_t count) {
    if (params.size() < count) return error(-109, "Missing parameter"), false;
    if (params.size() > count) return error(-108, "Parameter not allowed"), false;
    return true;
  };
  // The axis parameter: 1–3; its index 0–2, or −1 with the error queued.
  auto axis = [&](std::string_view p) {
    double v = 0;
    if (!number(p, v) || v != std::floor(v)) return error(-104, "Data type error"), -1;
    if (v < 1 || v > 3) return error(-222, "Data out of range; axis 1-3"), -1;
    return static_cast<int>(v) - 1;
  };

  if (header.size() > 0 && header[0] == '*') {
    std::string common(header.substr(1));
    for (auto& c : common) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    if (common == "IDN" && query)
      return want(0) && reply("Acutronic,ACUTROL3000 (magrig-sim),0,1.0");
    if (common == "CLS" && !query) {
      if (!want(0)) return false;
      errors_.clear();
      return true;
    }
    return error(-113, "Undefined header"), false;
  }
  if (!header.empty() && header[0] == ':') header.remove_prefix(1);
  const auto levels = split(header, ':');
  auto is = [&](std::string_view first, std::string_view second) {
    return levels.size() == 2 && abbreviates(levels[0], first) && abbreviates(levels[1], second);
  };

  if (!query && levels.size() == 2 && abbreviates(levels[0], "INTERLOCK") &&
      abbreviates(levels[1], "RESET")) {
    if (!want(0)) return false;
    table_.reset_faults();
    fault_reported_ = {false, false, false};
    report_faults();  // a fault whose cause remains is latched again at once
    return true;
  }
  if (!query && (is("INTERLOCK", "CLOSE") || is("INTERLOCK", "OPEN") || is("MODE", "POSITION") ||
                 is("MODE", "OFF"))) {
    if (!want(1)) return false;
    const int n = axis(params[0]);
    if (n < 0) return false;
    SimAxis& a = table_.axis(n);
    auto& closed = closed_[static_cast<size_t>(n)];
    auto& mode = position_mode_[static_cast<size_t>(n)];
    if (is("INTERLOCK", "OPEN")) return release(n), true;
    if (is("INTERLOCK", "CLOSE")) {
      if (fault_reported_[static_cast<size_t>(n)] || table_.estop())
        return error(-221, "Settings conflict; axis " + std::to_string(n + 1) + " faulted"), false;
      if (!closed) {
        closed = true;
        a.target_deg = a.position_deg;  // the drive holds the axis where it stands
        a.goal_deg = a.position_deg;
        a.enabled = true;
      }
      return true;
    }
    if (!closed)
      return error(-221, "Settings conflict; axis " + std::to_string(n + 1) + " interlock open"),
             false;
    if (is("MODE", "OFF")) {
      mode = false;
      table_.halt(n);
      return true;
    }
    if (!mode) {
      mode = true;
      if (!a.moving) a.target_deg = a.goal_deg = a.position_deg;
    }
    return true;
  }
  if (!query && is("DEMAND", "POSITION")) {
    if (!want(2)) return false;
    const int n = axis(params[0]);
    if (n < 0) return false;
    double deg = 0;
    if (!number(params[1], deg)) return error(-104, "Data type error"), false;
    if (!closed_[static_cast<size_t>(n)] || !position_mode_[static_cast<size_t>(n)])
      return error(-221, "Settings conflict; axis " + std::to_string(n + 1) +
                             (closed_[static_cast<size_t>(n)] ? " not in position mode"
                                                              : " interlock open")),
             false;
    SimAxis& a = table_.axis(n);
    if (deg < a.soft_min_deg || deg > a.soft_max_deg)
      return error(-222, "Data out of range; axis " + std::to_string(n + 1) + " position"), false;
    a.target_deg = deg;
    table_.start_axis(n);
    return true;
  }
  if (!query && (is("LIMIT", "RATE") || is("LIMIT", "ACCELERATION"))) {
    if (!want(3)) return false;
    if (!abbreviates(params[0], "POSITION")) return error(-224, "Illegal parameter value"), false;
    const int n = axis(params[1]);
    if (n < 0) return false;
    double v = 0;
    if (!number(params[2], v)) return error(-104, "Data type error"), false;
    const bool rate = is("LIMIT", "RATE");
    if (!(v > 0) || v > (rate ? 1000.0 : 10000.0))
      return error(-222, "Data out of range; limit"), false;
    (rate ? table_.axis(n).rate_deg_per_s : table_.axis(n).acceleration_deg_per_s2) = v;
    return true;
  }
  if (query && (is("READ", "POSITION") || is("READ", "RATE"))) {
    if (!want(1)) return false;
    const int n = axis(params[0]);
    if (n < 0) return false;
    const SimAxis& a = table_.axis(n);
    return reply(fixed(is("READ", "POSITION") ? a.position_deg : a.velocity_deg_per_s));
  }
  if (query && is("QUERY", "ERROR")) {
    if (!want(0)) return false;
    if (errors_.empty()) return reply("0,\"No error\"");
    const auto [code, text] = errors_.front();
    errors_.pop_front();
    return reply(std::to_string(code) + ",\"" + text + "\"");
  }
  return error(-113, "Undefined header"), false;
}

}  // namespace magrig::sim
