#include "drivers/modbus_turntable.hpp"

#include <modbus.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <thread>

namespace magrig::drivers {
namespace {

constexpr std::uint16_t kEnableAll = 1 << 0, kEstop = 1 << 1, kFaultReset = 1 << 2, kStart = 1 << 3;
constexpr std::uint16_t kAxisHome = 1 << 1, kAxisHalt = 1 << 2;

bool is_exception(int e) {
  return e >= EMBXILFUN && e <= EMBXGTAR;
}
bool is_protocol_error(int e) {
  return e == EMBBADCRC || e == EMBBADDATA || e == EMBBADEXC || e == EMBUNKEXC || e == EMBMDATA ||
         e == EMBBADSLAVE;
}

}  // namespace

std::optional<std::string> ModbusTurntableConfig::validate() const {
  std::ostringstream os;
  if (transport == Transport::tcp && (port < 1 || port > 65535))
    os << "turntable.port: must be 1–65535, got " << port;
  else if (transport == Transport::rtu && device.empty())
    os << "turntable.device: an RTU transport needs a serial device";
  else if (unit_id < 0 || unit_id > 247)
    os << "turntable.unit_id: must be 0–247, got " << unit_id;
  else if (max_attempts < 1)
    os << "turntable.max_attempts: must be ≥ 1, got " << max_attempts;
  else if (response_timeout.count() <= 0 || poll_period.count() <= 0)
    os << "turntable timeouts and poll period must be > 0 ms";
  else if (!(map.angle_lsb_deg > 0) || !(map.velocity_lsb_deg_per_s > 0) ||
           !(map.acceleration_lsb_deg_per_s2 > 0))
    os << "turntable.register_map: scale factors must be > 0";
  else {
    for (int n = 0; n < 3; ++n) {
      const auto& a = axes[n];
      if (!(a.min_deg < a.max_deg)) {
        os << "turntable.axes[" << n << "]: min_deg " << a.min_deg << " must be below max_deg "
           << a.max_deg;
        break;
      }
      if (!(a.rate_deg_per_s > 0) || !(a.acceleration_deg_per_s2 > 0)) {
        os << "turntable.axes[" << n << "]: rate_deg_per_s and acceleration_deg_per_s2 must be > 0";
        break;
      }
      if (std::max(std::abs(a.min_deg), std::abs(a.max_deg)) / map.angle_lsb_deg > 2147483647.0) {
        os << "turntable.axes[" << n << "]: limits do not fit an int32 at " << map.angle_lsb_deg
           << "° per count";
        break;
      }
    }
    if (os.str().empty()) return std::nullopt;
  }
  return os.str();
}

namespace {
MotionSettings motion_settings(const ModbusTurntableConfig& c) {
  return {c.axes, c.in_position_window_deg, c.move_time_margin, c.settle_allowance, c.poll_period};
}
}  // namespace

ModbusTurntable::ModbusTurntable(ModbusTurntableConfig config)
    : config_(std::move(config)), motion_(motion_settings(config_), *this) {}

ModbusTurntable::~ModbusTurntable() {
  std::lock_guard lock(link_mutex_);
  disconnect();
}

Status ModbusTurntable::connect() {
  disconnect();
  if (auto why = config_.validate()) return device_error(DeviceErrc::bad_config, *why);
  if (config_.transport == ModbusTurntableConfig::Transport::tcp)
    ctx_ = modbus_new_tcp(config_.host.c_str(), config_.port);
  else
    ctx_ = modbus_new_rtu(config_.device.c_str(), config_.baud, config_.parity, config_.data_bits,
                          config_.stop_bits);
  if (!ctx_)
    return device_error(
        DeviceErrc::bad_config,
        std::string("turntable: cannot create Modbus context: ") + modbus_strerror(errno));
  modbus_set_slave(ctx_, config_.unit_id);
  // Never MODBUS_ERROR_RECOVERY_LINK: libmodbus then retries forever inside a call.
  modbus_set_error_recovery(ctx_, MODBUS_ERROR_RECOVERY_NONE);
  const auto rt = config_.response_timeout.count(), bt = config_.byte_timeout.count();
  modbus_set_response_timeout(ctx_, static_cast<uint32_t>(rt / 1000),
                              static_cast<uint32_t>((rt % 1000) * 1000));
  modbus_set_byte_timeout(ctx_, static_cast<uint32_t>(bt / 1000),
                          static_cast<uint32_t>((bt % 1000) * 1000));
  if (modbus_connect(ctx_) == -1) {
    const int e = errno;
    disconnect();
    const std::string where = config_.transport == ModbusTurntableConfig::Transport::tcp
                                  ? config_.host + ":" + std::to_string(config_.port)
                                  : config_.device;
    return device_error(DeviceErrc::not_connected,
                        "turntable: cannot connect to " + where + ": " + modbus_strerror(e));
  }
  ++link_generation_;
  connected_ = true;
  return ok();
}

void ModbusTurntable::disconnect() {
  connected_ = false;
  if (!ctx_) return;
  modbus_close(ctx_);
  modbus_free(ctx_);
  ctx_ = nullptr;
}

// Runs one Modbus operation with the reconnect state machine: exceptions are final (the device
// answered); protocol errors flush and retry; timeouts retry, and reconnect after two in a row;
// link errors reconnect with a doubling backoff. Every failure ends as a named error.
template <typename Op>
Status ModbusTurntable::with_link(const char* what, Op op, bool may_connect) {
  std::lock_guard lock(link_mutex_);
  if (!ctx_ && !may_connect)
    return device_error(DeviceErrc::not_connected,
                        std::string("turntable: ") + what + ": not connected");
  auto backoff = config_.backoff_initial;
  DeviceError last = device_error(DeviceErrc::not_connected,
                                  std::string("turntable: ") + what + ": no connection");
  int consecutive_timeouts = 0;
  const int attempts = may_connect ? config_.max_attempts : 1;
  for (int attempt = 0; attempt < attempts; ++attempt) {
    if (attempt > 0) {
      ++stats_.retries;
      std::this_thread::sleep_for(backoff);
      backoff = std::min(backoff * 2, config_.backoff_max);
    }
    if (!ctx_) {
      if (auto c = connect(); !c) {
        last = c.error();
        continue;
      }
      if (attempt > 0) ++stats_.reconnects;
    }
    errno = 0;
    if (op(ctx_) != -1) return ok();
    const int e = errno;
    const std::string text = std::string("turntable: ") + what + ": " + modbus_strerror(e);
    if (is_exception(e)) {
      ++stats_.exceptions;
      return device_error(DeviceErrc::modbus_exception,
                          text + " (exception " + std::to_string(e - MODBUS_ENOBASE) + ")");
    }
    if (e == ETIMEDOUT) {
      ++stats_.timeouts;
      last = device_error(DeviceErrc::timeout, text);
      modbus_flush(ctx_);
      if (++consecutive_timeouts >= 2) disconnect();
    } else if (is_protocol_error(e)) {
      last = device_error(DeviceErrc::framing, text);
      modbus_flush(ctx_);
    } else {
      last = device_error(DeviceErrc::connection_lost, text);
      disconnect();
    }
  }
  if (attempts > 1) last.message += " (after " + std::to_string(attempts) + " attempts)";
  return last;
}

Status ModbusTurntable::read_registers(int address, int count, std::uint16_t* out) {
  const std::string what =
      "reading registers " + std::to_string(address) + "–" + std::to_string(address + count - 1);
  return with_link(what.c_str(),
                   [&](_modbus* c) { return modbus_read_registers(c, address, count, out); });
}

Status ModbusTurntable::write_register(int address, std::uint16_t value) {
  const std::string what = "writing register " + std::to_string(address);
  return with_link(what.c_str(),
                   [&](_modbus* c) { return modbus_write_register(c, address, value); });
}

Status ModbusTurntable::write_int32(int address, std::int32_t value) {
  const auto u = static_cast<std::uint32_t>(value);
  const std::uint16_t hi = static_cast<std::uint16_t>(u >> 16),
                      lo = static_cast<std::uint16_t>(u & 0xFFFF);
  const std::uint16_t regs[2] = {config_.map.high_word_first ? hi : lo,
                                 config_.map.high_word_first ? lo : hi};
  const std::string what =
      "writing registers " + std::to_string(address) + "–" + std::to_string(address + 1);
  return with_link(what.c_str(),
                   [&](_modbus* c) { return modbus_write_registers(c, address, 2, regs); });
}

std::int32_t ModbusTurntable::int32_at(const std::uint16_t* r) const {
  const std::uint32_t hi = config_.map.high_word_first ? r[0] : r[1];
  const std::uint32_t lo = config_.map.high_word_first ? r[1] : r[0];
  return static_cast<std::int32_t>((hi << 16) | lo);
}

DeviceResult<TurntableState> ModbusTurntable::read_state() {
  const RegisterMap& m = config_.map;
  // The watchdog register too: a controller that restarted shows its power-on value there.
  const int global_lo =
      std::min({m.global_control, m.global_status, m.heartbeat_counter, m.heartbeat_timeout_ms});
  const int global_hi =
      std::max({m.global_control, m.global_status, m.heartbeat_counter, m.heartbeat_timeout_ms});
  std::vector<std::uint16_t> global(static_cast<size_t>(global_hi - global_lo + 1));
  if (auto s = read_registers(global_lo, static_cast<int>(global.size()), global.data()); !s)
    return s.error();
  TurntableState st;
  watchdog_register_ = global[static_cast<size_t>(m.heartbeat_timeout_ms - global_lo)];
  const std::uint16_t gs = global[static_cast<size_t>(m.global_status - global_lo)];
  st.emergency_stop = gs & 1;
  st.any_fault = gs & 2;
  st.all_in_position = gs & 4;
  st.heartbeat_lost = gs & 8;
  st.remote = gs & 16;
  const int block = m.axis_block_registers();
  const int span = 2 * m.axis_stride + block;
  std::vector<std::uint16_t> regs(static_cast<size_t>(3 * std::max(block, m.axis_stride)));
  const bool one_read = m.axis_stride >= block && span <= 125;
  if (one_read) {
    regs.resize(static_cast<size_t>(span));
    if (auto s = read_registers(m.axis_base, span, regs.data()); !s) return s.error();
  }
  for (int n = 0; n < 3; ++n) {
    std::vector<std::uint16_t> own;
    const std::uint16_t* a = nullptr;
    if (one_read) {
      a = regs.data() + n * m.axis_stride;
    } else {
      own.resize(static_cast<size_t>(block));
      if (auto s = read_registers(axis_address(n, 0), block, own.data()); !s) return s.error();
      a = own.data();
    }
    AxisState& ax = st.axes[static_cast<size_t>(n)];
    const std::uint16_t s = a[m.axis_status];
    ax.enabled = s & 1;
    ax.moving = s & 2;
    ax.in_position = s & 4;
    ax.homed = s & 8;
    ax.fault = s & 16;
    ax.plus_limit = s & 32;
    ax.minus_limit = s & 64;
    ax.following_error = s & 128;
    ax.error_code = a[m.axis_error];
    ax.position_deg = int32_at(a + m.actual) * m.angle_lsb_deg;
    ax.velocity_deg_per_s = int32_at(a + m.actual_velocity) * m.velocity_lsb_deg_per_s;
  }
  return st;
}

Status ModbusTurntable::configure() {
  {
    std::lock_guard lock(link_mutex_);
    if (auto c = connect(); !c) return c;
  }
  return apply_settings();
}

std::uint16_t ModbusTurntable::watchdog_value() const {
  return static_cast<std::uint16_t>(std::min<long>(65535, config_.heartbeat_timeout.count()));
}

bool ModbusTurntable::settings_stale() const {
  std::lock_guard lock(link_mutex_);
  return applied_generation_ != link_generation_ ||
         (watchdog_register_ >= 0 && watchdog_register_ != watchdog_value());
}

Status ModbusTurntable::apply_settings() {
  long generation;
  {
    std::lock_guard lock(link_mutex_);
    generation = link_generation_;
  }
  const RegisterMap& m = config_.map;
  std::uint16_t version = 0;
  if (auto s = read_registers(m.map_version, 1, &version); !s) return s;
  if (config_.expected_map_version && version != *config_.expected_map_version)
    return device_error(
        DeviceErrc::bad_config,
        "turntable: the controller reports map_version " + std::to_string(version) + " (register " +
            std::to_string(m.map_version) + "), turntable.expected_map_version is " +
            std::to_string(*config_.expected_map_version) + "; nothing was written");
  if (auto s = write_register(m.heartbeat_timeout_ms, watchdog_value()); !s) return s;
  for (int n = 0; n < 3; ++n) {
    const auto& l = config_.axes[static_cast<size_t>(n)];
    for (auto [offset, value] :
         {std::pair{m.velocity_limit, l.rate_deg_per_s / m.velocity_lsb_deg_per_s},
          std::pair{m.acceleration, l.acceleration_deg_per_s2 / m.acceleration_lsb_deg_per_s2},
          std::pair{m.soft_min, l.min_deg / m.angle_lsb_deg},
          std::pair{m.soft_max, l.max_deg / m.angle_lsb_deg}})
      if (auto s =
              write_int32(axis_address(n, offset), static_cast<std::int32_t>(std::lround(value)));
          !s)
        return s;
  }
  auto st = read_state();
  if (!st) return st.error();
  std::lock_guard lock(link_mutex_);
  // Only if no reconnect came in between: else the new connection's controller has not got them.
  if (generation == link_generation_) {
    if (applied_generation_ >= 0) ++stats_.reconfigurations;
    applied_generation_ = generation;
  }
  return ok();
}

Status ModbusTurntable::activate() {
  auto st = read_state();
  if (!st) return st.error();
  if (auto e = MotionSupervisor::state_error(*st)) return *e;
  // Set-points first, so that enabling holds the table where it is.
  for (int n = 0; n < 3; ++n) {
    const double p = st->axes[static_cast<size_t>(n)].position_deg;
    if (auto s = write_int32(axis_address(n, config_.map.target),
                             static_cast<std::int32_t>(std::lround(p / config_.map.angle_lsb_deg)));
        !s)
      return s;
  }
  control_ = kEnableAll;
  return write_register(config_.map.global_control, control_);
}

Status ModbusTurntable::deactivate() {
  control_ = 0;
  return write_register(config_.map.global_control, control_);
}

Status ModbusTurntable::home() {
  return motion_.home(poll_hook_);
}

Status ModbusTurntable::start_homing() {
  for (int n = 0; n < 3; ++n)
    if (auto s = write_register(axis_address(n, config_.map.axis_control), kAxisHome); !s) return s;
  return ok();
}

DeviceResult<TurntableState> ModbusTurntable::move_to(const Attitude& target) {
  return motion_.move_to(target, cancel_, poll_hook_);
}

DeviceResult<bool> ModbusTurntable::prepare_move() {
  bool restored = false;
  if (settings_stale()) {
    // A reconnect, or a controller that restarted with its power-on settings: ours again, and
    // the drives enabled again where they stand, before anything moves.
    if (auto s = apply_settings(); !s) return s.error();
    if (control_ & kEnableAll)
      if (auto s = activate(); !s) return s.error();
    restored = true;
  }
  std::lock_guard lock(link_mutex_);
  move_generation_ = link_generation_;
  return restored;
}

Status ModbusTurntable::write_targets(const Attitude& target) {
  const double goal[3] = {target.yaw_deg, target.pitch_deg, target.roll_deg};
  for (int n = 0; n < 3; ++n)
    if (auto s = write_int32(
            axis_address(n, config_.map.target),
            static_cast<std::int32_t>(std::lround(goal[n] / config_.map.angle_lsb_deg)));
        !s)
      return s;
  // Start all set-points together; the table clears the start bit itself.
  return write_register(config_.map.global_control, static_cast<std::uint16_t>(control_ | kStart));
}

std::optional<DeviceError> ModbusTurntable::move_lost() {
  if (!settings_stale()) return std::nullopt;  // the controller restarted: it forgot the move
  std::lock_guard lock(link_mutex_);
  return device_error(DeviceErrc::controller_reset,
                      move_generation_ != link_generation_
                          ? "turntable: the link was re-established during the move; the "
                            "controller may have restarted"
                          : "turntable: the controller's watchdog register reads " +
                                std::to_string(watchdog_register_) + " ms, not our " +
                                std::to_string(watchdog_value()) +
                                " ms: it restarted with its power-on settings");
}

Status ModbusTurntable::halt() {
  Status result = ok();
  for (int n = 0; n < 3; ++n)
    if (auto s = write_register(axis_address(n, config_.map.axis_control), kAxisHalt); !s && result)
      result = s;
  return result;
}

Status ModbusTurntable::emergency_stop() {
  return write_register(config_.map.global_control, static_cast<std::uint16_t>(control_ | kEstop));
}

Status ModbusTurntable::reset_faults() {
  if (auto s = write_register(config_.map.global_control,
                              static_cast<std::uint16_t>((control_ & ~kEstop) | kFaultReset));
      !s)
    return s;
  return write_register(config_.map.global_control, control_);
}

Status ModbusTurntable::heartbeat() {
  const std::string what =
      "feeding the watchdog (register " + std::to_string(config_.map.heartbeat_counter) + ")";
  return with_link(
      what.c_str(),
      [&](_modbus* c) {
        return modbus_write_register(c, config_.map.heartbeat_counter, ++heartbeat_);
      },
      /*may_connect=*/false);
}

}  // namespace magrig::drivers
