#include "sim/rig_server.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>
#include <vector>

#include "calib/attitude.hpp"
#include "sim/acutrol_emulator.hpp"
#include "sim/instrument.hpp"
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

int listen_loopback(int port, int* bound_port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return -1;
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<uint16_t>(port));
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd, 16) != 0) {
    ::close(fd);
    return -1;
  }
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  *bound_port = ntohs(a.sin_port);
  return fd;
}

void set_nonblocking(int fd) {
  ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK);
}

std::int32_t reg_int32(const uint16_t* r) {
  return static_cast<std::int32_t>((static_cast<std::uint32_t>(r[0]) << 16) | r[1]);
}
void put_int32(uint16_t* r, double value) {
  const auto u = static_cast<std::uint32_t>(static_cast<std::int32_t>(std::lround(value)));
  r[0] = static_cast<uint16_t>(u >> 16);
  r[1] = static_cast<uint16_t>(u & 0xFFFF);
}

// A host's connection to the magnetometer (the pty or a TCP client), with the instrument's state
// for that connection.
struct MagPort {
  int fd = -1;
  bool is_pty = false;
  std::unique_ptr<InstrumentEmulator> instrument;
  // ServeOptions::line_buffer_s: the adapter's FIFO, each chunk with the time it was sent.
  std::deque<std::pair<double, std::string>> held;
  std::size_t held_bytes = 0;
};

struct Faults {
  int modbus_delay_ms = 0;
  bool modbus_timeout = false;
  int modbus_drop = 0;
  int exception_code = 0, exception_count = 0;
  int mag_garbage = 0;
  bool mag_silence = false;
  int mag_spikes = 0;
  bool mag_frozen = false;  // the instrument repeats one reading (a hung converter)
};

class RigServer {
 public:
  explicit RigServer(const ServeOptions& o)
      : opt_(o), table_(o.seed), rng_(o.seed ^ 0x9E3779B97F4A7C15ull), m_(o.site.vector_lab_nT()) {
    std::mt19937_64 rig(o.seed);  // same draws as `generate`: sensor, then block
    sensor_ = random_sensor(rig);
    iron_ = random_iron_block(rig);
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
  void serve_magnetometer(MagPort& p);
  struct Ctl {
    int fd;
    std::string in;
  };
  void serve_acutrol(Ctl& c);
  MagPort open_port(int fd, bool is_pty);
  Vec3 reading();
  void mag_write(MagPort& p, std::string bytes);
  void release_held(MagPort& p);
  void power_on_registers();
  void restart_controller(double down_s);
  std::string handle_ctl(const std::string& line);
  bool write_truth() const;

  ServeOptions opt_;
  TurntableModel table_;
  std::mt19937_64 rng_;
  Vec3 m_;
  SensorModel sensor_;
  IronBlock iron_;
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
  std::vector<MagPort> mag_;
  std::vector<Ctl> ctl_;
  AcutrolEmulator acutrol_{table_};
  std::vector<Ctl> acutrol_clients_;  // SCPI connections, each with its partial line
  long readings_sent_ = 0, readings_marked_ = 0;
  double last_unsettled_s_ = -1e9;      // the last time any axis was moving or not in position
  double controller_down_until_s_ = 0;  // a restarting controller answers nobody
  long controller_restarts_ = 0;
  std::optional<Vec3> frozen_;            // the last reading, for `mag frozen`
  std::array<SimAxis, 3> power_on_axes_;  // the model's rates and limits as built
  int pty_slave_ = -1;  // our own end of the host's tty: how much waits unread there
  long line_overrun_bytes_ = 0;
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

void RigServer::mag_write(MagPort& p, std::string bytes) {
  if (bytes.empty() || faults_.mag_silence) return;  // a silent instrument sends nothing at all
  if (faults_.mag_garbage > 0) {  // junk on the line before the next thing the instrument sends
    std::string junk;
    for (int i = 0; i < faults_.mag_garbage; ++i) junk += static_cast<char>(rng_() & 0xFF);
    faults_.mag_garbage = 0;
    bytes = junk + bytes;
  }
  if (p.is_pty && opt_.line_buffer_s > 0) {  // through the adapter's FIFO
    const double t = now_s();
    if (!p.held.empty() && t - p.held.front().first > opt_.line_buffer_s) {
      line_overrun_bytes_ += static_cast<long>(bytes.size());  // full: an overrun
      return;
    }
    p.held_bytes += bytes.size();
    p.held.emplace_back(t, std::move(bytes));
    release_held(p);
    return;
  }
  // Like a real serial line, output that nobody reads is lost rather than blocking the rig.
  if (::write(p.fd, bytes.data(), bytes.size()) < 0 && errno != EAGAIN) {
    // The peer went away; the port is reaped on its next read.
  }
}

// The adapter hands the host more only while the tty is not throttled (little waits unread).
void RigServer::release_held(MagPort& p) {
  constexpr int kThrottleBytes = 256;
  int queued = 0;
  if (::ioctl(pty_slave_, FIONREAD, &queued) != 0) return;
  std::size_t room =
      queued < kThrottleBytes ? static_cast<std::size_t>(kThrottleBytes - queued) : 0;
  while (room > 0 && !p.held.empty()) {
    std::string& front = p.held.front().second;
    const ssize_t n = ::write(p.fd, front.data(), std::min(room, front.size()));
    if (n <= 0) return;
    const auto sent = static_cast<std::size_t>(n);
    room -= sent;
    p.held_bytes -= sent;
    front.erase(0, sent);
    if (front.empty()) p.held.pop_front();
  }
}

// The field the sensor sees now: the true reading at the table's attitude, noise, drift, the
// motors' disturbance while moving, injected spikes, and the optional unsettled marker.
Vec3 RigServer::reading() {
  advance();
  if (faults_.mag_frozen && frozen_) {
    ++readings_sent_;
    return *frozen_;
  }
  const SensorModel s = iron_mounted_ ? with_iron(sensor_, iron_) : sensor_;
  const Attitude att{table_.axis(0).position_deg, table_.axis(1).position_deg,
                     table_.axis(2).position_deg};
  std::normal_distribution<double> noise(0, opt_.noise_nT), motion(0, opt_.motion_noise_nT);
  Vec3 h = true_reading(s, m_, att);
  for (int k = 0; k < 3; ++k) {
    const double n = noise(rng_);  // drawn before the motion's: `a(rng) + b(rng)` has no order
    h[k] += n + opt_.drift_nT_per_s * now_s() + (table_.any_moving() ? motion(rng_) : 0.0);
  }
  if (faults_.mag_spikes > 0) {
    --faults_.mag_spikes;
    h[static_cast<int>(rng_() % 3)] += 5000;
  }
  if (opt_.mark_unsettled_nT != 0 && now_s() < last_unsettled_s_ + opt_.mark_settle_s) {
    h.x() += opt_.mark_unsettled_nT;  // taken while moving or before the settle time ended
    ++readings_marked_;
  }
  ++readings_sent_;
  frozen_ = h;
  return h;
}

MagPort RigServer::open_port(int fd, bool is_pty) {
  MagPort p;
  p.fd = fd;
  p.is_pty = is_pty;
  const InstrumentOptions options{opt_.magnetometer_stream, opt_.stream_rate_hz};
  for (const auto& e : instrument_emulators())
    if (opt_.magnetometer_protocol == e.protocol) p.instrument = e.make(options, now_s());
  if (!p.instrument)  // the command line admits only registered names
    p.instrument = instrument_emulators().front().make(options, now_s());
  return p;
}

void RigServer::serve_magnetometer(MagPort& p) {
  char buf[256];
  const ssize_t n = ::read(p.fd, buf, sizeof buf);
  if (n <= 0) {
    if (n < 0 && (errno == EAGAIN || errno == EIO) && p.is_pty) return;  // pty without a reader
    if (n < 0 && errno == EAGAIN) return;
    ::close(p.fd);
    p.fd = -1;
    return;
  }
  std::string out = p.instrument->receive(std::string_view(buf, static_cast<size_t>(n)), now_s(),
                                          [this] { return reading(); });
  mag_write(p, std::move(out));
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
  if (a == "mag" && b == "garbage")
    return faults_.mag_garbage = std::max(1, std::atoi(c.c_str())), "OK";
  if (a == "mag" && b == "silence") return faults_.mag_silence = on(c), "OK";
  if (a == "mag" && b == "frozen") return faults_.mag_frozen = on(c), "OK";
  if (a == "mag" && b == "drop") {  // the TCP link to the magnetometer breaks (a cable pulled)
    int dropped = 0;
    for (auto& p : mag_)
      if (!p.is_pty && p.fd >= 0) {
        ::close(p.fd);
        p.fd = -1;
        ++dropped;
      }
    return "OK dropped " + std::to_string(dropped);
  }
  if (a == "mag" && b == "spikes")
    return faults_.mag_spikes = std::max(1, std::atoi(c.c_str())), "OK";
  if (a == "restart") {  // the controller reboots (power cut, watchdog of its own, firmware)
    restart_controller(b.empty() ? 0.0 : std::atof(b.c_str()) / 1000.0);
    return "OK restart";
  }
  if (a == "clear") {
    faults_ = Faults{};
    for (int n = 0; n < 3; ++n) {
      table_.set_stuck(n, false);
      table_.trip_limit_switch(n, 0);
    }
    return "OK";
  }
  if (a == "state") {
    advance();
    nlohmann::json j{
        {"attitude_deg",
         {table_.axis(0).position_deg, table_.axis(1).position_deg, table_.axis(2).position_deg}},
        {"iron_mounted", iron_mounted_},
        {"estop", table_.estop()},
        {"heartbeat_lost", table_.heartbeat_lost()},
        {"readings_sent", readings_sent_},
        {"readings_marked", readings_marked_},
        {"rate_deg_per_s",
         {table_.axis(0).rate_deg_per_s, table_.axis(1).rate_deg_per_s,
          table_.axis(2).rate_deg_per_s}},
        {"enabled", table_.axis(0).enabled},
        {"faults", table_.any_fault()},
        {"heartbeat_timeout_ms", map_->tab_registers[kHeartbeatTimeout]},
        {"controller_restarts", controller_restarts_},
        {"line_held_bytes", mag_.empty() || !mag_[0].is_pty ? 0 : mag_[0].held_bytes},
        {"line_overrun_bytes", line_overrun_bytes_},
        {"acutrol_interlocks_closed",
         {acutrol_.interlock_closed(0), acutrol_.interlock_closed(1),
          acutrol_.interlock_closed(2)}},
        {"acutrol_errors_queued", acutrol_.errors_queued()}};
    return "OK " + j.dump();
  }
  return "ERR unknown command '" + line +
         "' (iron on|off, modbus delay MS|timeout on|off|drop N|exception CODE [N], "
         "axis fault AXIS [CODE]|stuck AXIS [on|off]|limit AXIS [+|-|off], mag garbage N|silence "
         "on|off|frozen on|off|spikes N|drop, "
         "restart [MS], clear, state)";
}

bool RigServer::write_truth() const {
  auto mat = [](const Mat3& m) {
    nlohmann::json out = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) out.push_back({m(r, 0), m(r, 1), m(r, 2)});
    return out;
  };
  auto vec = [](const Vec3& v) { return nlohmann::json{v.x(), v.y(), v.z()}; };
  auto session = [&](const SensorModel& s) {
    return nlohmann::json{{"sensor_matrix", mat(s.sensor_matrix)},
                          {"offset_nT", vec(s.offset_nT)},
                          {"matrix", mat(s.sensor_matrix.inverse())},
                          {"field_det1_nT", m_.norm() * std::cbrt(s.sensor_matrix.determinant())}};
  };
  nlohmann::json t{{"seed", opt_.seed},
                   {"field_nT", m_.norm()},
                   {"field_vector_nT", vec(m_)},
                   {"inclination_deg", opt_.site.inclination_deg},
                   {"declination_deg", opt_.site.declination_deg},
                   {"noise_nT", opt_.noise_nT},
                   {"nT_per_count", 100000.0 / 15000.0},
                   {"without_iron", session(sensor_)},
                   {"with_iron", session(with_iron(sensor_, iron_))}};
  std::ofstream out(opt_.truth_file);
  return static_cast<bool>(out << t.dump(2) << "\n");
}

int RigServer::run() {
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);  // never outlive the test or demo that started us
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
  int mb_port = 0, mag_port = 0, ctl_port = 0;
  const int mb_listen = listen_loopback(opt_.modbus_port, &mb_port);
  const int mag_listen = listen_loopback(opt_.magnetometer_port, &mag_port);
  const int ctl_listen = listen_loopback(opt_.ctl_port, &ctl_port);
  int acutrol_port = 0;
  const int acutrol_listen = listen_loopback(opt_.acutrol_port, &acutrol_port);
  if (mb_listen < 0 || mag_listen < 0 || ctl_listen < 0 || acutrol_listen < 0) {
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
  std::string pty_path;
  if (opt_.magnetometer_pty) {
    const int master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (master < 0 || ::grantpt(master) != 0 || ::unlockpt(master) != 0) {
      std::cerr << "magrig-sim serve: cannot open a pty: " << std::strerror(errno) << "\n";
      return 1;
    }
    pty_path = ::ptsname(master);
    // Keep the slave open and raw, so the line discipline never cooks the binary records and the
    // master does not read EIO before a client opens it.
    const int slave = pty_slave_ = ::open(pty_path.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
    termios tio{};
    ::tcgetattr(slave, &tio);
    ::cfmakeraw(&tio);
    ::tcsetattr(slave, TCSANOW, &tio);
    set_nonblocking(master);
    mag_.push_back(open_port(master, true));
  }
  if (!opt_.truth_file.empty() && !write_truth()) {
    std::cerr << "magrig-sim serve: --truth " << opt_.truth_file << ": cannot write\n";
    return 1;
  }
  nlohmann::json ready{{"modbus_tcp_port", mb_port},
                       {"magnetometer_tcp_port", mag_port},
                       {"ctl_port", ctl_port},
                       {"acutrol_tcp_port", acutrol_port}};
  if (!pty_path.empty()) ready["magnetometer_pty"] = pty_path;
  std::cout << ready.dump() << std::endl;  // the line tests and the demo wait for

  while (!g_stop) {
    std::vector<pollfd> fds;
    enum Kind { kStdin, kMbListen, kMb, kMagListen, kMag, kCtlListen, kCtl, kRtu, kAcListen, kAc };
    std::vector<std::pair<Kind, size_t>> what;
    auto add = [&](int fd, Kind k, size_t i) {
      fds.push_back({fd, POLLIN, 0});
      what.emplace_back(k, i);
    };
    add(STDIN_FILENO, kStdin, 0);
    if (rtu_) add(modbus_get_socket(rtu_), kRtu, 0);
    add(mb_listen, kMbListen, 0);
    for (size_t i = 0; i < mb_clients_.size(); ++i) add(mb_clients_[i], kMb, i);
    add(mag_listen, kMagListen, 0);
    for (size_t i = 0; i < mag_.size(); ++i) add(mag_[i].fd, kMag, i);
    add(ctl_listen, kCtlListen, 0);
    for (size_t i = 0; i < ctl_.size(); ++i) add(ctl_[i].fd, kCtl, i);
    add(acutrol_listen, kAcListen, 0);
    for (size_t i = 0; i < acutrol_clients_.size(); ++i) add(acutrol_clients_[i].fd, kAc, i);
    const int rc = ::poll(fds.data(), fds.size(), 2);
    if (rc < 0 && errno != EINTR) break;
    advance();
    for (size_t k = 0; rc > 0 && k < fds.size(); ++k) {
      if (!(fds[k].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const auto [kind, i] = what[k];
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
      } else if (kind == kMagListen) {
        const int c = ::accept4(mag_listen, nullptr, nullptr, SOCK_CLOEXEC);
        if (c >= 0) {
          set_nonblocking(c);
          mag_.push_back(open_port(c, false));
        }
      } else if (kind == kMag) {
        if (fds[k].revents & POLLIN)
          serve_magnetometer(mag_[i]);
        else if (!mag_[i].is_pty) {
          ::close(mag_[i].fd);
          mag_[i].fd = -1;
        }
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
    const double t = now_s();
    for (auto& p : mag_)
      if (p.fd >= 0) {
        mag_write(p, p.instrument->due(t, [this] { return reading(); }));
        if (!p.held.empty()) release_held(p);
      }
    std::erase(mb_clients_, -1);
    std::erase_if(mag_, [](const MagPort& p) { return p.fd < 0; });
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

int serve(const ServeOptions& options) {
  return RigServer(options).run();
}

}  // namespace magrig::sim
