// Device readiness for the runner: connecting (each failure and recovery logged once), the
// table's latched faults (our own heartbeat latch cleared, every other one left for RESET), and
// RESET itself. Runs on the runner's thread.
#include <spdlog/spdlog.h>

#include <algorithm>

#include "daemon/runner.hpp"

namespace magrig::daemon {
namespace {

// The shape of a message without its counts: "0 of 8 readings (70959 malformed lines)" and the
// same with other numbers are one condition, logged once.
std::string without_digits(const std::string& s) {
  std::string out;
  for (char ch : s)
    if (ch < '0' || ch > '9') out += ch;
  return out;
}

std::string join(const std::vector<std::string>& v) {
  std::string out;
  for (const auto& s : v) out += (out.empty() ? "" : ", ") + s;
  return out;
}

}  // namespace

std::vector<std::string> Runner::latched_faults_locked() const {
  auto faults = table_faults_;
  if (estop_requested_ && std::find(faults.begin(), faults.end(), "emergency_stop") == faults.end())
    faults.insert(faults.begin(), "emergency_stop");
  return faults;
}

namespace {

void note_error(std::string& current, const std::string& error, const std::string& device) {
  const bool same = without_digits(error) == without_digits(current);
  current = error;   // STATUS shows the latest, with its figures
  if (same) return;  // logged once per change, not per retry
  if (error.empty())
    spdlog::info("{} connected", device);
  else
    spdlog::warn("{} not connected: {}", device, error);
}

}  // namespace

void Runner::set_table_error(const std::string& error) {
  note_error(table_error_, error, "turntable");
}

void Runner::set_sensor_error(std::size_t k, const std::string& error) {
  // One sensor is "the magnetometer", as the log always said; several are named.
  note_error(
      links_[k].error, error,
      sensors_.size() == 1 ? std::string("magnetometer") : "magnetometer " + sensors_[k]->id());
}

void Runner::note_state(const drivers::TurntableState& st) {
  std::lock_guard lock(mutex_);
  last_attitude_ = st.attitude();
  const auto faults = st.latched_faults();
  if (faults != table_faults_) {
    if (!faults.empty())
      spdlog::warn("turntable: latched faults: {}", join(faults));
    else if (!table_faults_.empty())
      spdlog::info("turntable: no latched faults");
  }
  table_faults_ = faults;
}

bool Runner::clear_own_heartbeat_latch(const drivers::TurntableState& st) {
  // The watchdog is magrigd's own: a lapse (an outage of magrigd longer than the timeout, a
  // stall) says nothing about the rig, so it is cleared. Anything else latched with it is left,
  // and the heartbeat latch with it: one fault reset would clear them all.
  if (st.latched_faults() != std::vector<std::string>{"heartbeat_lost"}) return false;
  if (auto s = table_.reset_faults(); !s) {
    spdlog::warn("turntable: could not clear its heartbeat_lost latch: {}", s.error().message);
    return false;
  }
  spdlog::warn(
      "turntable: cleared its heartbeat_lost latch, left by an outage of magrigd (its own "
      "watchdog)");
  return true;
}

bool Runner::connect_table() {
  liveness_.busy_for(3 * config_.turntable.rig().call_bound);
  auto s = table_.configure();
  if (s) {
    // Fed at once: after an outage of magrigd its watchdog may be about to lapse.
    (void)table_.heartbeat();
    // Its latched faults are known before it counts as connected: STATUS never shows a
    // connected table with faults not yet read.
    auto st = table_.read_state();
    if (st && clear_own_heartbeat_latch(*st)) st = table_.read_state();
    if (st)
      note_state(*st);
    else
      s = st.error();
  }
  std::lock_guard lock(mutex_);
  table_connected_ = static_cast<bool>(s);
  if (table_connected_) ++table_connects_;
  table_active_ = false;
  set_table_error(s ? "" : s.error().message);
  return table_connected_;
}

bool Runner::connect_magnetometer(std::size_t k) {
  const std::string error = sensors_[k]->connect(liveness_);
  std::lock_guard lock(mutex_);
  links_[k].ready = error.empty();
  if (links_[k].ready) ++links_[k].connects;
  set_sensor_error(k, error);
  return links_[k].ready;
}

bool Runner::connect_magnetometers() {
  bool all = true;
  for (std::size_t k = 0; k < sensors_.size(); ++k) {
    bool ready;
    {
      std::lock_guard lock(mutex_);
      ready = links_[k].ready;
    }
    if (!ready) all = connect_magnetometer(k) && all;
  }
  return all;
}

void Runner::refresh_table_state() {
  liveness_.busy_for(config_.turntable.rig().call_bound);
  auto st = table_.read_state();
  if (st && clear_own_heartbeat_latch(*st)) st = table_.read_state();
  if (st) return note_state(*st);
  std::lock_guard lock(mutex_);
  table_connected_ = table_.connected();
  if (!table_connected_) set_table_error(st.error().message);
}

std::string Runner::ensure_devices() {
  bool connected;
  {
    std::lock_guard lock(mutex_);
    connected = table_connected_;
  }
  if (!connected) connected = connect_table();
  std::string why;
  if (connected) {
    refresh_table_state();
    std::lock_guard lock(mutex_);
    connected = table_connected_;
    if (const auto faults = latched_faults_locked(); !faults.empty())
      why = "turntable: latched faults: " + join(faults) +
            "; check the rig, then RESET (magrigctl reset)";
  }
  bool active;
  {
    std::lock_guard lock(mutex_);
    active = table_active_;
    if (!connected && why.empty()) why = table_error_;
  }
  if (connected && why.empty() && !active) {
    liveness_.busy_for(config_.turntable.rig().call_bound);
    auto s = table_.activate();
    std::lock_guard lock(mutex_);
    table_active_ = static_cast<bool>(s);
    if (!s) why = s.error().message;
  }
  // A job needs every sensor at its start (a sensor that fails later is marked and left).
  if (!connect_magnetometers()) {
    std::lock_guard lock(mutex_);
    for (std::size_t k = 0; k < links_.size(); ++k)
      if (!links_[k].ready)
        why += (why.empty() ? "" : "; ") +
               (links_.size() == 1 ? "" : "magnetometer " + sensors_[k]->id() + ": ") +
               links_[k].error;
  }
  return why;
}

void Runner::do_reset() {
  bool connected;
  {
    std::lock_guard lock(mutex_);
    connected = table_connected_;
  }
  if (!connected) connected = connect_table();
  nlohmann::json e{{"event", "reset"}};
  if (!connected) {
    std::lock_guard lock(mutex_);
    e["ok"] = false;
    e["error"] = table_error_;
    emit(e);
    return;
  }
  liveness_.busy_for(3 * config_.turntable.rig().call_bound);
  // What RESET writes: the global control word with fault-reset set and the e-stop bit
  // released, then without fault-reset (docs/register-map.md).
  auto s = table_.reset_faults();
  auto st = table_.read_state();
  if (st) note_state(*st);
  std::vector<std::string> remaining;
  {
    std::lock_guard lock(mutex_);
    if (st) estop_requested_ = st->emergency_stop;
    remaining = latched_faults_locked();
  }
  if (s && st && remaining.empty()) {
    // Drives enabled again where they stand (an e-stop disabled them): nothing jumps.
    auto a = table_.activate();
    std::lock_guard lock(mutex_);
    table_active_ = static_cast<bool>(a);
    if (!a) s = a;
  }
  e["ok"] = s && st && remaining.empty();
  e["faults"] = remaining;
  if (!s)
    e["error"] = s.error().message;
  else if (!st)
    e["error"] = st.error().message;
  else if (!remaining.empty())
    e["error"] = "still latched after the fault reset: " + join(remaining) +
                 " (the cause is still there, e.g. an axis on its limit switch)";
  if (e["ok"] == true)
    spdlog::info("RESET: the table's latched faults were cleared");
  else
    spdlog::warn("RESET: {}", e["error"].get<std::string>());
  emit(e);
}

}  // namespace magrig::daemon
