#include "drivers/acutrol_turntable.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <thread>

namespace magrig::drivers {
namespace {

// A reply line's fields: split at ';' outside double quotes (an error entry's text may hold
// one, as SCPI's "Settings conflict; …" does).
std::vector<std::string> split_fields(const std::string& s) {
  std::vector<std::string> out(1);
  bool quoted = false;
  for (const char c : s) {
    if (c == '"') quoted = !quoted;
    if (c == ';' && !quoted)
      out.emplace_back();
    else
      out.back() += c;
  }
  for (auto& f : out) {
    while (!f.empty() && (f.back() == '\r' || f.back() == ' ')) f.pop_back();
    while (!f.empty() && f.front() == ' ') f.erase(0, 1);
  }
  return out;
}

bool parse_number(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return !s.empty() && end == s.c_str() + s.size() && std::isfinite(out);
}

// `code,"text"` → code and text; false when it is not an error-queue entry.
bool parse_error_entry(const std::string& s, int& code, std::string& text) {
  const auto comma = s.find(',');
  if (comma == std::string::npos) return false;
  char* end = nullptr;
  const long c = std::strtol(s.c_str(), &end, 10);
  if (end != s.c_str() + comma || c < -100000 || c > 100000) return false;
  code = static_cast<int>(c);
  text = s.substr(comma + 1);
  if (text.size() >= 2 && text.front() == '"' && text.back() == '"')
    text = text.substr(1, text.size() - 2);
  return true;
}

// "Axis 2 …" in an entry's text: that axis' index, else −1.
int axis_named(const std::string& text) {
  const auto at = text.find("Axis ");
  if (at == std::string::npos || at + 5 >= text.size()) return -1;
  const char d = text[at + 5];
  return d >= '1' && d <= '3' ? d - '1' : -1;
}

std::string fmt(double v, int precision = 6) {
  char b[48];
  std::snprintf(b, sizeof b, "%.*f", precision, v);
  return b;
}

}  // namespace

std::optional<std::string> AcutrolTurntableConfig::validate() const {
  std::ostringstream os;
  if (link.transport == LinkConfig::Transport::serial && link.device.empty())
    return "turntable.device: a serial transport needs a device";
  if (link.transport == LinkConfig::Transport::tcp && (link.port < 1 || link.port > 65535))
    return "turntable.port: must be 1–65535, got " + std::to_string(link.port);
  if (backoff_max < backoff_initial)
    return std::string("turntable.backoff_max_ms: must be ≥ backoff_initial_ms");
  for (size_t n = 0; n < 3; ++n) {
    const auto& a = axes[n];
    if (!(a.min_deg < a.max_deg)) {
      os << "turntable.axes[" << n << "]: min_deg " << a.min_deg << " must be below max_deg "
         << a.max_deg;
      return os.str();
    }
  }
  for (const auto* t :
       {&commands.interlock_close, &commands.interlock_open, &commands.mode_position,
        &commands.mode_off, &commands.read_position, &commands.read_rate})
    if (t->find("{axis}") == std::string::npos)
      return "turntable.commands: \"" + *t + "\" has no {axis}";
  for (const auto* t :
       {&commands.demand_position, &commands.limit_rate, &commands.limit_acceleration})
    if (t->find("{axis}") == std::string::npos || t->find("{value}") == std::string::npos)
      return "turntable.commands: \"" + *t + "\" needs {axis} and {value}";
  return std::nullopt;
}

namespace {
MotionSettings motion_settings(const AcutrolTurntableConfig& c) {
  return {c.axes, c.in_position_tolerance_deg, c.move_time_margin, c.settle_allowance,
          c.poll_period};
}
}  // namespace

AcutrolTurntable::AcutrolTurntable(AcutrolTurntableConfig config)
    : config_(std::move(config)), link_(config_.link), motion_(motion_settings(config_), *this) {}

AcutrolTurntable::~AcutrolTurntable() {
  std::lock_guard lock(mutex_);
  link_.close();
}

std::string AcutrolTurntable::command(const std::string& tmpl, int axis, double value) const {
  std::string out = tmpl;
  for (auto at = out.find("{axis}"); at != std::string::npos; at = out.find("{axis}"))
    out.replace(at, 6, std::to_string(axis + 1));
  for (auto at = out.find("{value}"); at != std::string::npos; at = out.find("{value}"))
    out.replace(at, 7, fmt(value));
  return out;
}

DeviceResult<std::vector<std::string>> AcutrolTurntable::exchange(const std::string& line,
                                                                  std::size_t replies) {
  auto backoff = config_.backoff_initial;
  DeviceError last{DeviceErrc::not_connected, ""};
  const std::string where = "turntable (" + config_.link.describe() + ")";
  for (int attempt = 0; attempt < config_.max_attempts; ++attempt) {
    if (attempt > 0) {
      std::this_thread::sleep_for(backoff);
      backoff = std::min(backoff * 2, config_.backoff_max);
    }
    if (!link_.is_open()) {
      pending_.clear();
      if (auto s = link_.open(config_.reply_timeout); !s) {
        last = s.error();
        connected_ = false;
        continue;
      }
      ++generation_;
      connected_ = true;
    }
    if (auto s = link_.write(line + "\n", config_.reply_timeout); !s) {
      last = s.error();
      link_.close();
      connected_ = false;
      continue;
    }
    if (replies == 0) return std::vector<std::string>{};
    const auto deadline = std::chrono::steady_clock::now() + config_.reply_timeout;
    std::optional<std::string> reply;
    while (!reply) {
      if (const auto nl = pending_.find('\n'); nl != std::string::npos) {
        reply = pending_.substr(0, nl);
        pending_.erase(0, nl + 1);
        break;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) break;
      auto got = link_.read_some(left);
      if (!got) {
        last = got.error();
        break;
      }
      pending_ += *got;
    }
    if (!reply) {
      if (last.message.empty() || last.code == DeviceErrc::not_connected)
        last = device_error(DeviceErrc::timeout, where + ": no reply to `" + line + "` in " +
                                                     std::to_string(config_.reply_timeout.count()) +
                                                     " ms");
      // A reply that comes late must not be taken for the next one's: start afresh.
      link_.close();
      connected_ = false;
      continue;
    }
    auto fields = split_fields(*reply);
    if (fields.size() != replies)
      return device_error(DeviceErrc::framing, where + ": `" + line + "` answered `" + *reply +
                                                   "`: " + std::to_string(fields.size()) +
                                                   " fields, not " + std::to_string(replies));
    return fields;
  }
  if (last.message.empty()) last.message = where + ": cannot connect";
  return last;
}

void AcutrolTurntable::latch(int code, const std::string& text) {
  const int n = axis_named(text);
  if (code == 302 && n >= 0) {
    (text.find('-') != std::string::npos ? latched_[static_cast<size_t>(n)].minus_limit
                                         : latched_[static_cast<size_t>(n)].plus_limit) = true;
  } else if (code > 0 && n >= 0) {
    latched_[static_cast<size_t>(n)].fault = true;
    latched_[static_cast<size_t>(n)].error_code = code;
  }
}

std::optional<DeviceError> AcutrolTurntable::drain_errors(const std::string& after) {
  std::optional<DeviceError> first;
  for (int i = 0; i < 20; ++i) {  // the queue holds at most a few: bounded whatever it says
    auto r = exchange(config_.commands.query_error, 1);
    if (!r) return first ? first : std::optional<DeviceError>(r.error());
    int code = 0;
    std::string text;
    if (!parse_error_entry((*r)[0], code, text))
      return first ? first
                   : std::optional<DeviceError>(
                         device_error(DeviceErrc::framing, "turntable: the error queue answered `" +
                                                               (*r)[0] + "`, not code,\"text\""));
    if (code == 0) return first;
    latch(code, text);
    if (!first) {
      const DeviceErrc kind = code == -222  ? DeviceErrc::out_of_range
                              : code == 302 ? DeviceErrc::limit_switch
                              : code > 0    ? DeviceErrc::axis_fault
                                            : DeviceErrc::command_refused;
      first =
          device_error(kind, "turntable: the controller reports " + std::to_string(code) + ", \"" +
                                 text + "\"" + (after.empty() ? "" : " after `" + after + "`"));
    }
  }
  return first;
}

Status AcutrolTurntable::set(const std::string& line) {
  if (auto r = exchange(line, 0); !r) return r.error();
  if (auto e = drain_errors(line)) return *e;
  return ok();
}

Status AcutrolTurntable::apply_settings() {
  if (auto r = exchange(config_.commands.identify, 1); !r) return r.error();
  const long generation = generation_;  // the connection these settings are for
  if (auto s = set(config_.commands.clear_status); !s) return s;
  for (int n = 0; n < 3; ++n) {
    const auto& a = config_.axes[static_cast<size_t>(n)];
    if (auto s = set(command(config_.commands.limit_rate, n, a.rate_deg_per_s)); !s) return s;
    if (auto s = set(command(config_.commands.limit_acceleration, n, a.acceleration_deg_per_s2));
        !s)
      return s;
  }
  // A setting written just before the link dropped may never have arrived (a write succeeds
  // into the kernel's buffer): the controller behind the new connection has not got them all.
  if (generation != generation_)
    return device_error(DeviceErrc::controller_reset,
                        "turntable: the link to " + config_.link.describe() +
                            " was re-established while its settings were written");
  applied_generation_ = generation;
  return ok();
}

Status AcutrolTurntable::engage() {
  auto st = read_state_locked();
  if (!st) return st.error();
  for (int n = 0; n < 3; ++n) {
    demand_deg_[static_cast<size_t>(n)] = st->axes[static_cast<size_t>(n)].position_deg;
    if (auto s = set(command(config_.commands.interlock_close, n)); !s) return s;
    if (auto s = set(command(config_.commands.mode_position, n)); !s) return s;
  }
  return ok();
}

Status AcutrolTurntable::configure() {
  std::lock_guard lock(mutex_);
  return apply_settings();
}

Status AcutrolTurntable::activate() {
  std::lock_guard lock(mutex_);
  if (applied_generation_ != generation_ || !link_.is_open())
    if (auto s = apply_settings(); !s) return s;
  if (auto s = engage(); !s) return s;
  active_ = true;
  return ok();
}

Status AcutrolTurntable::deactivate() {
  std::lock_guard lock(mutex_);
  active_ = false;
  Status result = ok();
  for (int n = 0; n < 3; ++n)
    if (auto s = set(command(config_.commands.interlock_open, n)); !s && result) result = s;
  return result;
}

DeviceResult<TurntableState> AcutrolTurntable::read_state_locked() {
  const auto& c = config_.commands;
  std::string line;
  for (int n = 0; n < 3; ++n) line += command(c.read_position, n) + ";";
  for (int n = 0; n < 3; ++n) line += command(c.read_rate, n) + ";";
  line += c.query_error;
  auto r = exchange(line, 7);
  if (!r) return r.error();
  const auto& f = *r;
  TurntableState st;
  st.remote = true;
  for (size_t n = 0; n < 3; ++n) {
    auto& a = st.axes[n];
    if (!parse_number(f[n], a.position_deg) || !parse_number(f[n + 3], a.velocity_deg_per_s))
      return device_error(DeviceErrc::framing, "turntable: `" + line + "` answered `" + f[n] +
                                                   "`, `" + f[n + 3] + "`: not numbers");
  }
  int code = 0;
  std::string text;
  if (parse_error_entry(f[6], code, text) && code != 0) {
    latch(code, text);
    (void)drain_errors("");  // the rest of the queue, latched too
  }
  bool all = true;
  for (size_t n = 0; n < 3; ++n) {
    auto& a = st.axes[n];
    const auto& l = latched_[n];
    a.fault = l.fault;
    a.error_code = l.error_code;
    a.plus_limit = l.plus_limit;
    a.minus_limit = l.minus_limit;
    a.enabled = active_;
    a.moving = std::abs(a.velocity_deg_per_s) > config_.in_position_rate_deg_per_s;
    a.in_position =
        !a.moving && std::abs(a.position_deg - demand_deg_[n]) <= config_.in_position_tolerance_deg;
    a.homed = homing_ && a.in_position && std::abs(demand_deg_[n]) < 1e-9;
    all = all && a.in_position;
    st.any_fault = st.any_fault || a.fault || a.plus_limit || a.minus_limit;
  }
  st.all_in_position = all;
  st.emergency_stop = estop_latched_;
  return st;
}

DeviceResult<TurntableState> AcutrolTurntable::read_state() {
  std::lock_guard lock(mutex_);
  return read_state_locked();
}

DeviceResult<bool> AcutrolTurntable::prepare_move() {
  std::lock_guard lock(mutex_);
  bool restored = false;
  if (applied_generation_ != generation_) {
    // A new connection: the controller may have restarted with its power-on limits and its
    // interlocks open. Ours again, and the axes engaged where they stand, before anything moves.
    if (auto s = apply_settings(); !s) return s.error();
    if (active_)
      if (auto s = engage(); !s) return s.error();
    if (applied_generation_ != generation_)  // it restarted again meanwhile
      return device_error(DeviceErrc::controller_reset,
                          "turntable: the link to " + config_.link.describe() +
                              " was re-established while its settings were written");
    restored = true;
  }
  move_generation_ = generation_;
  homing_ = false;
  return restored;
}

Status AcutrolTurntable::write_targets(const Attitude& target) {
  std::lock_guard lock(mutex_);
  const double goal[3] = {target.yaw_deg, target.pitch_deg, target.roll_deg};
  for (int n = 0; n < 3; ++n) {
    // Position mode again first: a halt (Mode:Off) left the axis out of it.
    auto s = set(command(config_.commands.mode_position, n));
    demand_deg_[static_cast<size_t>(n)] = goal[n];
    if (s) s = set(command(config_.commands.demand_position, n, goal[n]));
    // Reconnected on the way: the controller restarted after prepare_move and refuses with its
    // interlocks open. That is a lost move, issued again, not the demand's refusal.
    if (auto lost = move_lost_locked()) return *lost;
    if (!s) return s;
  }
  return ok();
}

Status AcutrolTurntable::start_homing() {
  // The subset has no homing command: home is the zero demand on every axis.
  if (auto s = prepare_move(); !s) return s.error();
  if (auto s = write_targets({0, 0, 0}); !s) return s;
  std::lock_guard lock(mutex_);
  homing_ = true;
  return ok();
}

std::optional<DeviceError> AcutrolTurntable::move_lost() {
  std::lock_guard lock(mutex_);
  return move_lost_locked();
}

std::optional<DeviceError> AcutrolTurntable::move_lost_locked() const {
  if (move_generation_ == generation_) return std::nullopt;
  return device_error(DeviceErrc::controller_reset,
                      "turntable: the link to " + config_.link.describe() +
                          " was re-established during the move; the controller restarted with "
                          "its interlocks open");
}

Status AcutrolTurntable::home() {
  return motion_.home(poll_hook_);
}

DeviceResult<TurntableState> AcutrolTurntable::move_to(const Attitude& target) {
  return motion_.move_to(target, cancel_, poll_hook_);
}

Status AcutrolTurntable::halt() {
  std::lock_guard lock(mutex_);
  Status result = ok();
  for (int n = 0; n < 3; ++n)
    if (auto r = exchange(command(config_.commands.mode_off, n), 0); !r && result)
      result = r.error();
  // An axis already released refuses Mode:Off (−221): read it off the queue, so that it is not
  // taken for the next command's refusal. The table is stopped either way.
  if (result) (void)drain_errors("");
  return result;
}

Status AcutrolTurntable::emergency_stop() {
  std::lock_guard lock(mutex_);
  // Every interlock opened on one line first (nothing waits for an error query in between).
  std::string line;
  for (int n = 0; n < 3; ++n) {
    if (n)
      line += ';';  // appended, not prefixed: GCC 12 at -O3 warns falsely (-Wrestrict) on "x" +
                    // string&&
    line += command(config_.commands.interlock_open, n);
  }
  auto r = exchange(line, 0);
  estop_latched_ = estop_latched_ || bool(r);
  active_ = false;
  if (!r) return r.error();
  (void)drain_errors(line);
  return ok();
}

Status AcutrolTurntable::reset_faults() {
  std::lock_guard lock(mutex_);
  latched_ = {};
  estop_latched_ = false;
  if (auto s = set(config_.commands.interlock_reset); !s) return s;
  // The e-stop (perhaps another connection's) opened the interlocks: an active table is engaged
  // again where it stands, as a Modbus table's drives stay enabled through its fault reset.
  if (active_)
    if (auto s = engage(); !s) return s;
  return ok();
}

}  // namespace magrig::drivers
