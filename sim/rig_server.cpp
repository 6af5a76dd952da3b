#include "sim/rig_server.hpp"

#include <fcntl.h>
#include <modbus.h>
#include <poll.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>
#include <vector>

#include "calib/attitude.hpp"
#include "sim/acutrol_emulator.hpp"
#include "sim/fixture_instrument.hpp"
#include "sim/loopback.hpp"
#include "sim/turntable_model.hpp"

namespace magrig::sim {
namespace {

volatile std::sig_atomic_t g_stop = 0;
void on_signal(int) {
  g_stop = 1;
}

// The default register map (docs/register-map.md), written out independently of drivers/.
constexpr int kRegisters = 200;
constexpr int kControl = 0, kStatus = 1, kHeartbeat = 2, kHeartbeatTimeout = 3, kMapVersion = 4;
constexpr int kAxisBase = 100, kAxisStride = 20;
constexpr int kAxControl = 0, kAxStatus = 1, kAxError = 2, kAxTarget = 4, kAxActual = 6,
              kAxVelLimit = 8, kAxActualVel = 10, kAxAccel = 12, kAxSoftMin = 14, kAxSoftMax = 16;
constexpr double kAngleLsb = 1e-4, kVelLsb = 1e-3, kAccelLsb = 1e-2;

std::int32_t reg_int32(const uint16_t* r) {
  return static_cast<std::int32_t>((static_cast<std::uint32_t>(r[0]) << 16) | r[1]);
}
void put_int32(uint16_t* r, double value) {
  const auto u = static_cast<std::uint32_t>(static_cast<std::int32_t>(std::lround(value)));
  r[0] = static_cast<uint16_t>(u >> 16);
  r[1] = static_cast<uint16_t>(u & 0xFFFF);
}

struct Faults {
  int modbus_delay_ms = 0;
  bool modbus_timeout = false;
  int modbus_drop = 0;
  int exception_code = 0, exception_count = 0;
};

class RigServer {
 public:
  explicit RigServer(const ServeOptions& o) : opt_(o), table_(o.seed), m_(o.site.vector_lab_nT()) {
    iron_mounted_ = o.iron_mounted;
  }

  int run();

 private:
  double now_s() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  }
  void advance();
  void publish();
  void absorb();
  void serve_modbus(size_t i);
  void serve_rtu();
  void respond(modbus_t* ctx, const uint8_t* query, int length);
  struct Ctl {
    int fd;
    std::string in;
  };
  void serve_acutrol(Ctl& c);
  RigNow rig_now();
  std::optional<std::string> add_instruments();
  std::string ids() const;
  void power_on_registers();
  void restart_controller(double down_s);
  std::string handle_ctl(const std::string& line);
  bool write_truth() const;

  ServeOptions opt_;
  TurntableModel table_;
  Vec3 m_;
  bool iron_mounted_ = false;
  Faults faults_;
  std::chrono::steady_clock::time_point t0_ = std::chrono::steady_clock::now();
  double last_step_s_ = 0;
  modbus_t* mb_ = nullptr;
  modbus_t* rtu_ = nullptr;  // optional RTU server on a tty
  modbus_mapping_t* map_ = nullptr;
  uint16_t last_control_ = 0;
  int last_heartbeat_timeout_ = 0;
  std::vector<int> mb_clients_;
  // The fixture's instruments, the first the one of --magnetometer-* (docs/simulator.md).
  std::vector<std::unique_ptr<FixtureInstrument>> instruments_;
  std::vector<Ctl> ctl_;
  AcutrolEmulator acutrol_{table_};
  std::vector<Ctl> acutrol_clients_;    // SCPI connections, each with its partial line
  double last_unsettled_s_ = -1e9;      // the last time any axis was moving or not in position
  double controller_down_until_s_ = 0;  // a restarting controller answers nobody
  long controller_restarts_ = 0;
  std::array<SimAxis, 3> power_on_axes_;  // the model's rates and limits as built
};

// Power-on register values: the model's own limits and rates, or the options' power-on rate and
// watchdog (a foreign controller's defaults).
void RigServer::power_on_registers() {
  uint16_t* r = map_->tab_registers;
  std::fill(r, r + kRegisters, uint16_t{0});
  for (int n = 0; n < 3; ++n) {
    SimAxis& a = table_.axis(n);
    const SimAxis& d = power_on_axes_[static_cast<size_t>(n)];
    a.rate_deg_per_s =
        opt_.power_on_rate_deg_per_s > 0 ? opt_.power_on_rate_deg_per_s : d.rate_deg_per_s;
    a.acceleration_deg_per_s2 = d.acceleration_deg_per_s2;
    a.soft_min_deg = d.soft_min_deg;
    a.soft_max_deg = d.soft_max_deg;
    uint16_t* b = r + kAxisBase + n * kAxisStride;
    put_int32(b + kAxVelLimit, a.rate_deg_per_s / kVelLsb);
    put_int32(b + kAxAccel, a.acceleration_deg_per_s2 / kAccelLsb);
    put_int32(b + kAxSoftMin, a.soft_min_deg / kAngleLsb);
    put_int32(b + kAxSoftMax, a.soft_max_deg / kAngleLsb);
    put_int32(b + kAxTarget, a.position_deg / kAngleLsb);  // holds where it stands
  }
  r[kHeartbeatTimeout] = static_cast<uint16_t>(opt_.power_on_heartbeat_timeout_ms);
  last_control_ = 0;
  last_heartbeat_timeout_ = -1;  // taken into the model by absorb()
  absorb();
}

// The controller reboots: connections drop, nobody is answered for down_s, then it comes up with
// its power-on settings, drives disabled, latches cleared. The mechanics stay where they are.
void RigServer::restart_controller(double down_s) {
  for (int& c : mb_clients_)
    if (c >= 0) {
      ::close(c);
      c = -1;
    }
  // Drive power drops with the controller: the axes stop where they are (brakes), then the
  // controller comes up with nothing latched.
  table_.emergency_stop(true);
  table_.reset_faults();
  power_on_registers();
  for (auto& c : acutrol_clients_)
    if (c.fd >= 0) {
      ::close(c.fd);
      c.fd = -1;
    }
  acutrol_.power_on();  // interlocks open, modes off: it comes up holding nothing
  controller_down_until_s_ = now_s() + down_s;
  ++controller_restarts_;
}

void RigServer::advance() {
  const double t = now_s();
  table_.step(t - last_step_s_);
  last_step_s_ = t;
  if (table_.any_moving() || !table_.all_in_position()) last_unsettled_s_ = t;
}

void RigServer::publish() {
  uint16_t* r = map_->tab_registers;
  uint16_t gs = 0;
  if (table_.estop()) gs |= 1;
  if (table_.any_fault()) gs |= 2;
  if (table_.all_in_position()) gs |= 4;
  if (table_.heartbeat_lost()) gs |= 8;
  gs |= 16;  // remote
  r[kStatus] = gs;
  r[kMapVersion] = static_cast<uint16_t>(opt_.map_version);
  for (int n = 0; n < 3; ++n) {
    const SimAxis& a = table_.axis(n);
    uint16_t* b = r + kAxisBase + n * kAxisStride;
    uint16_t s = 0;
    if (a.enabled) s |= 1;
    if (a.moving) s |= 2;
    if (a.in_position) s |= 4;
    if (a.homed) s |= 8;
    if (a.fault) s |= 16;
    if (a.position_deg >= a.hard_max_deg || a.limit_switch > 0) s |= 32;
    if (a.position_deg <= a.hard_min_deg || a.limit_switch < 0) s |= 64;
    if (a.following_error) s |= 128;
    b[kAxStatus] = s;
    b[kAxError] = static_cast<uint16_t>(a.error_code);
    put_int32(b + kAxActual, a.position_deg / kAngleLsb);  // the encoder: quantised to 1e-4°
    put_int32(b + kAxActualVel, a.velocity_deg_per_s / kVelLsb);
  }
}

void RigServer::absorb() {
  uint16_t* r = map_->tab_registers;
  const uint16_t c = r[kControl];
  table_.set_enabled(c & 1);
  if ((c & 2) && !(last_control_ & 2)) table_.emergency_stop(true);
  if ((c & 4) && !(last_control_ & 4)) table_.reset_faults();
  for (int n = 0; n < 3; ++n) {
    SimAxis& a = table_.axis(n);
    uint16_t* b = r + kAxisBase + n * kAxisStride;
    a.target_deg = reg_int32(b + kAxTarget) * kAngleLsb;
    if (reg_int32(b + kAxVelLimit) > 0) a.rate_deg_per_s = reg_int32(b + kAxVelLimit) * kVelLsb;
    if (reg_int32(b + kAxAccel) > 0)
      a.acceleration_deg_per_s2 = reg_int32(b + kAxAccel) * kAccelLsb;
    const double lo = reg_int32(b + kAxSoftMin) * kAngleLsb,
                 hi = reg_int32(b + kAxSoftMax) * kAngleLsb;
    if (lo < hi) {
      a.soft_min_deg = lo;
      a.soft_max_deg = hi;
    }
    if (b[kAxControl] & 2) table_.home(n);
    if (b[kAxControl] & 4) table_.halt(n);
    b[kAxControl] &= static_cast<uint16_t>(~(2 | 4));  // home and halt are one-shot commands
  }
  if (c & 8) {
    table_.start();
    r[kControl] = static_cast<uint16_t>(c & ~8);  // the start bit clears itself
  }
  table_.heartbeat(r[kHeartbeat]);
  if (r[kHeartbeatTimeout] != last_heartbeat_timeout_) {
    last_heartbeat_timeout_ = r[kHeartbeatTimeout];
    table_.set_heartbeat_timeout_ms(last_heartbeat_timeout_);
  }
  last_control_ = r[kControl];
}

// One RTU request on the tty: same handling as TCP, minus connections to drop.
// Answers one received request on either transport, with the injected faults; writes are then
// taken into the model.
void RigServer::respond(modbus_t* ctx, const uint8_t* query, int length) {
  if (faults_.modbus_timeout) return;  // swallow the request: the client times out
  if (faults_.modbus_delay_ms > 0)
    std::this_thread::sleep_for(std::chrono::milliseconds(faults_.modbus_delay_ms));
  if (faults_.exception_count > 0) {
    --faults_.exception_count;
    modbus_reply_exception(ctx, query, static_cast<unsigned>(faults_.exception_code));
    return;
  }
  modbus_reply(ctx, query, length, map_);
  const int function = query[modbus_get_header_length(ctx)];
  if (function == 0x06 || function == 0x10 || function == 0x17) absorb();
}

void RigServer::serve_rtu() {
  uint8_t query[MODBUS_RTU_MAX_ADU_LENGTH];
  const int rc = modbus_receive(rtu_, query);
  if (rc <= 0) return;  // garbage or a frame for another unit: nothing to answer
  if (now_s() < controller_down_until_s_) return;  // still booting
  advance();
  publish();
  respond(rtu_, query, rc);
}

void RigServer::serve_modbus(size_t i) {
  const int fd = mb_clients_[i];
  modbus_set_socket(mb_, fd);
  uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
  const int rc = modbus_receive(mb_, query);
  if (rc == -1) {
    ::close(fd);
    mb_clients_[i] = -1;
    return;
  }
  if (rc == 0) return;
  advance();
  publish();
  if (now_s() < controller_down_until_s_) {  // still booting: the connection is refused
    ::close(fd);
    mb_clients_[i] = -1;
    return;
  }
  if (faults_.modbus_drop > 0) {  // a dropped connection exists on TCP only
    --faults_.modbus_drop;
    ::close(fd);
    mb_clients_[i] = -1;
    return;
  }
  respond(mb_, query, rc);
}

// One ACUTROL connection's bytes: each LF-ended line to the emulator, its reply (if any) back.
// A line longer than the controller's input buffer is refused by closing the connection.
void RigServer::serve_acutrol(Ctl& c) {
  char b[512];
  const ssize_t n = ::read(c.fd, b, sizeof b);
  if (n <= 0 || now_s() < controller_down_until_s_) {
    ::close(c.fd);
    c.fd = -1;
    return;
  }
  c.in.append(b, static_cast<size_t>(n));
  size_t nl;
  while ((nl = c.in.find('\n')) != std::string::npos) {
    advance();  // the state a query reads is the table's now
    const std::string reply = acutrol_.line(std::string_view(c.in).substr(0, nl));
    c.in.erase(0, nl + 1);
    if (!reply.empty()) (void)!::write(c.fd, reply.data(), reply.size());
  }
  if (c.in.size() > 4096) {
    ::close(c.fd);
    c.fd = -1;
  }
}

std::string RigServer::handle_ctl(const std::string& line) {
  std::istringstream in(line);
  std::string a, b, c;
  in >> a >> b >> c;
  auto on = [](const std::string& s) { return s == "on" || s == "1" || s == "true"; };
  auto axis_index = [](const std::string& s) -> int {
    for (int n = 0; n < 3; ++n)
      if (s == std::to_string(n) ||
          s == std::array<const char*, 3>{"yaw", "pitch", "roll"}[static_cast<size_t>(n)])
        return n;
    return -1;
  };
  if (a == "iron" && (b == "on" || b == "off")) {
    iron_mounted_ = on(b);
    return "OK iron " + b;
  }
  if (a == "modbus" && b == "delay") return faults_.modbus_delay_ms = std::atoi(c.c_str()), "OK";
  if (a == "modbus" && b == "timeout") return faults_.modbus_timeout = on(c), "OK";
  if (a == "modbus" && b == "drop")
    return faults_.modbus_drop = std::max(1, std::atoi(c.c_str())), "OK";
  if (a == "modbus" && b == "exception") {
    std::string count;
    in >> count;
    faults_.exception_code = std::atoi(c.c_str());
    faults_.exception_count = count.empty() ? 1 : std::atoi(count.c_str());
    return faults_.exception_code > 0 ? "OK"
                                      : "ERR modbus exception CODE [COUNT]: code must be 1–11";
  }
  if (a == "axis" && (b == "fault" || b == "stuck" || b == "limit")) {
    const int n = axis_index(c);
    std::string d;
    in >> d;
    if (n < 0) return "ERR axis: name yaw, pitch, roll or 0–2";
    if (b == "fault")
      table_.inject_axis_fault(n, d.empty() ? 9 : std::atoi(d.c_str()));
    else if (b == "limit")
      table_.trip_limit_switch(n, d == "-" ? -1 : d == "off" ? 0 : 1);
    else
      table_.set_stuck(n, d.empty() || on(d));
    return "OK";
  }
  // `mag VERB [ARG]` for every instrument, `mag:ID VERB [ARG]` for one.
  if (a == "mag" || a.starts_with("mag:")) {
    std::vector<FixtureInstrument*> which;
    for (auto& m : instruments_)
      if (a == "mag" || a.substr(4) == m->spec().id) which.push_back(m.get());
    if (which.empty()) return "ERR " + a + ": no instrument " + a.substr(4) + " (" + ids() + ")";
    std::optional<std::string> reply;
    int dropped = 0;
    for (auto* m : which) {
      reply = m->control(b, c);
      if (!reply) break;
      if (b == "drop") dropped += std::atoi(reply->substr(11).c_str());
    }
    if (reply && b == "drop") return "OK dropped " + std::to_string(dropped);
    if (reply) return *reply;
  }
  if (a == "restart") {  // the controller reboots (power cut, watchdog of its own, firmware)
    restart_controller(b.empty() ? 0.0 : std::atof(b.c_str()) / 1000.0);
    return "OK restart";
  }
  if (a == "clear") {
    faults_ = Faults{};
    for (auto& m : instruments_) m->clear_faults();
    for (int n = 0; n < 3; ++n) {
      table_.set_stuck(n, false);
      table_.trip_limit_switch(n, 0);
    }
    return "OK";
  }
  if (a == "state") {
    advance();
    auto sum = [&](long (FixtureInstrument::*count)() const) {
      long n = 0;
      for (const auto& m : instruments_) n += ((*m).*count)();
      return n;
    };
    nlohmann::json each_state = nlohmann::json::object();
    for (const auto& m : instruments_) each_state[m->spec().id] = m->state();
    nlohmann::json j{
        {"attitude_deg",
         {table_.axis(0).position_deg, table_.axis(1).position_deg, table_.axis(2).position_deg}},
        {"iron_mounted", iron_mounted_},
        {"estop", table_.estop()},
        {"heartbeat_lost", table_.heartbeat_lost()},
        {"readings_sent", sum(&FixtureInstrument::readings_sent)},
        {"readings_marked", sum(&FixtureInstrument::readings_marked)},
        {"rate_deg_per_s",
         {table_.axis(0).rate_deg_per_s, table_.axis(1).rate_deg_per_s,
          table_.axis(2).rate_deg_per_s}},
        {"enabled", table_.axis(0).enabled},
        {"faults", table_.any_fault()},
        {"heartbeat_timeout_ms", map_->tab_registers[kHeartbeatTimeout]},
        {"controller_restarts", controller_restarts_},
        {"line_held_bytes", instruments_.front()->line_held_bytes()},
        {"line_overrun_bytes", sum(&FixtureInstrument::line_overrun_bytes)},
        {"instruments", each_state},
        {"acutrol_interlocks_closed",
         {acutrol_.interlock_closed(0), acutrol_.interlock_closed(1),
          acutrol_.interlock_closed(2)}},
        {"acutrol_errors_queued", acutrol_.errors_queued()}};
    return "OK " + j.dump();
  }
  return "ERR unknown command '" + line +
         "' (iron on|off, modbus delay MS|timeout on|off|drop N|exception CODE [N], "
         "axis fault AXIS [CODE]|stuck AXIS [on|off]|limit AXIS [+|-|off], mag garbage N|silence "
         "on|off|frozen on|off|spikes N|drop (mag:ID … for one instrument), "
         "restart [MS], clear, state)";
}

// The first instrument's truth at the top level (as with one), every instrument's under its id.
bool RigServer::write_truth() const {
  nlohmann::json t = instruments_.front()->truth();
  t.update({{"seed", opt_.seed},
            {"field_nT", m_.norm()},
            {"field_vector_nT", {m_.x(), m_.y(), m_.z()}},
            {"inclination_deg", opt_.site.inclination_deg},
            {"declination_deg", opt_.site.declination_deg},
            {"noise_nT", opt_.noise_nT},
            {"nT_per_count", 100000.0 / 15000.0}});
  nlohmann::json each = nlohmann::json::object();
  for (const auto& m : instruments_) each[m->spec().id] = m->truth();
  t["instruments"] = each;
  std::ofstream out(opt_.truth_file);
  return static_cast<bool>(out << t.dump(2) << "\n");
}

RigNow RigServer::rig_now() {
  advance();
  return {now_s(),
          {table_.axis(0).position_deg, table_.axis(1).position_deg, table_.axis(2).position_deg},
          table_.any_moving(),
          now_s() < last_unsettled_s_ + opt_.mark_settle_s,
          iron_mounted_};
}

// The instruments of --instrument, or the one of --magnetometer-*; each opens its ports.
std::optional<std::string> RigServer::add_instruments() {
  std::vector<InstrumentSpec> specs = opt_.instruments;
  if (specs.empty()) specs.push_back(default_instrument(opt_, 0));
  const InstrumentNoise noise{opt_.noise_nT, opt_.drift_nT_per_s, opt_.motion_noise_nT,
                              opt_.mark_unsettled_nT, opt_.line_buffer_s};
  for (std::size_t i = 0; i < specs.size(); ++i) {
    for (const auto& m : instruments_)
      if (m->spec().id == specs[i].id) return "--instrument: id " + specs[i].id + " twice";
    instruments_.push_back(std::make_unique<FixtureInstrument>(specs[i], opt_.seed, i, noise, m_,
                                                               [this] { return rig_now(); }));
    if (auto why = instruments_.back()->open()) return why;
  }
  return std::nullopt;
}

std::string RigServer::ids() const {
  std::string out;
  for (const auto& m : instruments_) out += (out.empty() ? "" : ", ") + m->spec().id;
  return out;
}

int RigServer::run() {
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);  // never outlive the test or demo that started us
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
  int mb_port = 0, ctl_port = 0;
  const int mb_listen = listen_loopback(opt_.modbus_port, &mb_port);
  const int ctl_listen = listen_loopback(opt_.ctl_port, &ctl_port);
  int acutrol_port = 0;
  const int acutrol_listen = listen_loopback(opt_.acutrol_port, &acutrol_port);
  if (mb_listen < 0 || ctl_listen < 0 || acutrol_listen < 0) {
    std::cerr << "magrig-sim serve: cannot listen on loopback: " << std::strerror(errno) << "\n";
    return 1;
  }
  mb_ = modbus_new_tcp("127.0.0.1", mb_port);
  map_ = modbus_mapping_new(0, 0, kRegisters, 0);
  if (!mb_ || !map_) {
    std::cerr << "magrig-sim serve: libmodbus: " << modbus_strerror(errno) << "\n";
    return 1;
  }
  for (int n = 0; n < 3; ++n) power_on_axes_[static_cast<size_t>(n)] = table_.axis(n);
  power_on_registers();
  publish();
  if (!opt_.modbus_rtu_device.empty()) {
    rtu_ = modbus_new_rtu(opt_.modbus_rtu_device.c_str(), 115200, 'N', 8, 1);
    if (!rtu_ || modbus_set_slave(rtu_, 1) != 0 || modbus_connect(rtu_) != 0) {
      std::cerr << "magrig-sim serve: --modbus-rtu " << opt_.modbus_rtu_device << ": "
                << modbus_strerror(errno) << "\n";
      return 1;
    }
  }
  if (auto why = add_instruments()) {
    std::cerr << "magrig-sim serve: " << *why << "\n";
    return 1;
  }
  if (!opt_.truth_file.empty() && !write_truth()) {
    std::cerr << "magrig-sim serve: --truth " << opt_.truth_file << ": cannot write\n";
    return 1;
  }
  nlohmann::json ready{{"modbus_tcp_port", mb_port},
                       {"magnetometer_tcp_port", instruments_.front()->tcp_port()},
                       {"ctl_port", ctl_port},
                       {"acutrol_tcp_port", acutrol_port}};
  if (!instruments_.front()->pty_path().empty())
    ready["magnetometer_pty"] = instruments_.front()->pty_path();
  nlohmann::json each = nlohmann::json::array();
  for (const auto& m : instruments_) {
    nlohmann::json e{
        {"id", m->spec().id}, {"tcp_port", m->tcp_port()}, {"serial", m->spec().serial}};
    if (!m->pty_path().empty()) e["pty"] = m->pty_path();
    each.push_back(e);
  }
  ready["instruments"] = each;
  std::cout << ready.dump() << std::endl;  // the line tests and the demo wait for

  while (!g_stop) {
    std::vector<pollfd> fds;
    enum Kind { kStdin, kMbListen, kMb, kMag, kCtlListen, kCtl, kRtu, kAcListen, kAc };
    struct What {
      Kind kind;
      size_t i, slot;
    };
    std::vector<What> what;
    auto add = [&](int fd, Kind k, size_t i, size_t slot = 0) {
      fds.push_back({fd, POLLIN, 0});
      what.push_back({k, i, slot});
    };
    add(STDIN_FILENO, kStdin, 0);
    if (rtu_) add(modbus_get_socket(rtu_), kRtu, 0);
    add(mb_listen, kMbListen, 0);
    for (size_t i = 0; i < mb_clients_.size(); ++i) add(mb_clients_[i], kMb, i);
    for (size_t i = 0; i < instruments_.size(); ++i) {
      const std::vector<int> own = instruments_[i]->poll_fds();
      for (size_t slot = 0; slot < own.size(); ++slot) add(own[slot], kMag, i, slot);
    }
    add(ctl_listen, kCtlListen, 0);
    for (size_t i = 0; i < ctl_.size(); ++i) add(ctl_[i].fd, kCtl, i);
    add(acutrol_listen, kAcListen, 0);
    for (size_t i = 0; i < acutrol_clients_.size(); ++i) add(acutrol_clients_[i].fd, kAc, i);
    const int rc = ::poll(fds.data(), fds.size(), 2);
    if (rc < 0 && errno != EINTR) break;
    advance();
    for (size_t k = 0; rc > 0 && k < fds.size(); ++k) {
      if (!(fds[k].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const auto [kind, i, slot] = what[k];
      if (kind == kStdin) {
        char b[64];
        if (::read(STDIN_FILENO, b, sizeof b) <= 0) g_stop = 1;  // parent closed our stdin
      } else if (kind == kMbListen) {
        const int c = ::accept4(mb_listen, nullptr, nullptr, SOCK_CLOEXEC);
        if (c >= 0) mb_clients_.push_back(c);
      } else if (kind == kMb) {
        serve_modbus(i);
      } else if (kind == kRtu) {
        serve_rtu();
      } else if (kind == kMag) {
        instruments_[i]->on_ready(slot, fds[k].revents);
      } else if (kind == kAcListen) {
        const int c = ::accept4(acutrol_listen, nullptr, nullptr, SOCK_CLOEXEC);
        if (c >= 0 && now_s() < controller_down_until_s_)
          ::close(c);  // still booting: nobody is answered
        else if (c >= 0)
          acutrol_clients_.push_back({c, {}});
      } else if (kind == kAc) {
        serve_acutrol(acutrol_clients_[i]);
      } else if (kind == kCtlListen) {
        const int c = ::accept4(ctl_listen, nullptr, nullptr, SOCK_CLOEXEC);
        if (c >= 0) ctl_.push_back({c, {}});
      } else if (kind == kCtl) {
        char b[512];
        const ssize_t n = ::read(ctl_[i].fd, b, sizeof b);
        if (n <= 0) {
          ::close(ctl_[i].fd);
          ctl_[i].fd = -1;
          continue;
        }
        ctl_[i].in.append(b, static_cast<size_t>(n));
        size_t nl;
        while ((nl = ctl_[i].in.find('\n')) != std::string::npos) {
          const std::string reply = handle_ctl(ctl_[i].in.substr(0, nl)) + "\n";
          ctl_[i].in.erase(0, nl + 1);
          (void)!::write(ctl_[i].fd, reply.data(), reply.size());
        }
      }
    }
    for (auto& m : instruments_) m->tick();
    std::erase(mb_clients_, -1);
    std::erase_if(ctl_, [](const Ctl& c) { return c.fd < 0; });
    std::erase_if(acutrol_clients_, [](const Ctl& c) { return c.fd < 0; });
  }
  for (int c : mb_clients_) ::close(c);
  for (const auto& c : acutrol_clients_) ::close(c.fd);
  if (rtu_) {
    modbus_close(rtu_);
    modbus_free(rtu_);
  }
  modbus_mapping_free(map_);
  modbus_free(mb_);
  return 0;
}

}  // namespace

InstrumentSpec default_instrument(const ServeOptions& opt, std::size_t index) {
  InstrumentSpec spec;
  spec.id = "m" + std::to_string(index);
  spec.protocol = opt.magnetometer_protocol;
  spec.stream = opt.magnetometer_stream;
  spec.stream_rate_hz = opt.stream_rate_hz;
  spec.pty = opt.magnetometer_pty;
  spec.tcp_port = index == 0 ? opt.magnetometer_port : 0;
  return spec;
}

int serve(const ServeOptions& options) {
  return RigServer(options).run();
}

}  // namespace magrig::sim
