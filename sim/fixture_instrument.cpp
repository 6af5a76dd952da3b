#include "sim/fixture_instrument.hpp"

#include <sys/ioctl.h>
#include <termios.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <sstream>

#include "calib/attitude.hpp"
#include "sim/loopback.hpp"

namespace magrig::sim {
namespace {

nlohmann::json mat_json(const Mat3& m) {
  nlohmann::json out = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) out.push_back({m(r, 0), m(r, 1), m(r, 2)});
  return out;
}
nlohmann::json vec_json(const Vec3& v) {
  return {v.x(), v.y(), v.z()};
}

bool parse_number(const std::string& s, double* out) {
  char* end = nullptr;
  errno = 0;
  *out = std::strtod(s.c_str(), &end);
  return !s.empty() && end == s.c_str() + s.size() && errno == 0 && std::isfinite(*out);
}

}  // namespace

std::optional<std::string> parse_instrument_spec(const std::string& text, InstrumentSpec* spec) {
  std::istringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    const auto eq = item.find('=');
    const std::string key = item.substr(0, eq),
                      value = eq == std::string::npos ? "" : item.substr(eq + 1);
    double x = 0;
    auto flag = [&](bool* out) -> bool {
      if (eq == std::string::npos || value == "1" || value == "on") return *out = true, true;
      if (value == "0" || value == "off") return *out = false, true;
      return false;
    };
    if (key == "id") {
      if (value.empty() || value.size() > 32 ||
          !std::all_of(value.begin(), value.end(),
                       [](unsigned char c) { return std::isalnum(c) || c == '_' || c == '-'; }))
        return "id '" + value + "': 1 to 32 of A-Z, a-z, 0-9, _ and -";
      spec->id = value;
    } else if (key == "protocol") {
      bool known = false;
      std::string names;
      for (const auto& e : instrument_emulators()) {
        known |= value == e.protocol;
        names += std::string(names.empty() ? "" : ", ") + e.protocol;
      }
      if (!known) return "protocol '" + value + "': use one of " + names;
      spec->protocol = value;
    } else if (key == "stream") {
      if (!flag(&spec->stream)) return "stream '" + value + "': use stream, stream=1 or stream=0";
    } else if (key == "pty") {
      if (!flag(&spec->pty)) return "pty '" + value + "': use pty=1 or pty=0";
    } else if (key == "rate-hz") {
      if (!parse_number(value, &x) || x < 1 || x > 1000)
        return "rate-hz '" + value + "': 1 to 1000";
      spec->stream_rate_hz = x;
    } else if (key == "port") {
      if (!parse_number(value, &x) || x < 0 || x > 65535 || x != std::floor(x))
        return "port '" + value + "': 0 to 65535";
      spec->tcp_port = static_cast<int>(x);
    } else if (key == "mount-deg") {
      std::array<double, 3> a{};
      std::istringstream angles(value);
      std::string part;
      int n = 0;
      while (std::getline(angles, part, ':'))
        if (n > 2 || !parse_number(part, &a[static_cast<std::size_t>(n++)]))
          return "mount-deg '" + value + "': YAW:PITCH:ROLL in degrees";
      if (n != 3) return "mount-deg '" + value + "': YAW:PITCH:ROLL in degrees";
      spec->mount_deg = Attitude{a[0], a[1], a[2]};
    } else if (key == "serial") {
      if (value.empty() || value.size() > 32 ||
          !std::all_of(value.begin(), value.end(), [](unsigned char c) {
            return std::isalnum(c) || c == '_' || c == '-' || c == '.';
          }))
        return "serial '" + value + "': 1 to 32 of A-Z, a-z, 0-9, _, - and .";
      spec->serial = value;
    } else {
      return "unknown key '" + key +
             "' (id, protocol, stream, rate-hz, mount-deg, port, pty, serial)";
    }
  }
  return std::nullopt;
}

FixtureInstrument::FixtureInstrument(InstrumentSpec spec, std::uint64_t seed, std::size_t index,
                                     InstrumentNoise noise, Vec3 field_lab_nT,
                                     std::function<RigNow()> rig_now)
    : spec_(std::move(spec)),
      noise_(noise),
      field_lab_nT_(std::move(field_lab_nT)),
      rig_now_(std::move(rig_now)) {
  if (index == 0) {  // the draws of the one-instrument rig and of `generate`: sensor, then block
    std::mt19937_64 rig(seed);
    sensor_ = random_sensor(rig);
    iron_ = random_iron_block(rig);
    rng_.seed(seed ^ 0x9E3779B97F4A7C15ull);
  } else {
    std::seed_seq own{seed, static_cast<std::uint64_t>(index)};
    std::mt19937_64 rig(own);
    sensor_ = random_sensor(rig);
    iron_ = random_iron_block(rig);
    rng_.seed(rig());
  }
  if (spec_.serial.empty()) {
    std::seed_seq own{seed, static_cast<std::uint64_t>(index), std::uint64_t{0x5E41}};
    std::mt19937_64 draw(own);
    spec_.serial = std::to_string(1000000 + draw() % 9000000);
  }
  // The mounting turns the table's frame into the sensor's before its own errors act.
  sensor_.sensor_matrix = sensor_.sensor_matrix * sensor_from_lab(spec_.mount_deg);
}

FixtureInstrument::~FixtureInstrument() {
  for (auto& p : ports_)
    if (p.fd >= 0) ::close(p.fd);
  if (listen_fd_ >= 0) ::close(listen_fd_);
  if (pty_slave_ >= 0) ::close(pty_slave_);
}

std::optional<std::string> FixtureInstrument::open() {
  listen_fd_ = listen_loopback(spec_.tcp_port, &tcp_port_);
  if (listen_fd_ < 0)
    return "instrument " + spec_.id + ": cannot listen on loopback port " +
           std::to_string(spec_.tcp_port) + ": " + std::strerror(errno);
  if (!spec_.pty) return std::nullopt;
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (master < 0 || ::grantpt(master) != 0 || ::unlockpt(master) != 0)
    return "instrument " + spec_.id + ": cannot open a pty: " + std::strerror(errno);
  pty_path_ = ::ptsname(master);
  // Keep the slave open and raw, so the line discipline never cooks the binary records and the
  // master does not read EIO before a client opens it.
  pty_slave_ = ::open(pty_path_.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
  termios tio{};
  ::tcgetattr(pty_slave_, &tio);
  ::cfmakeraw(&tio);
  ::tcsetattr(pty_slave_, TCSANOW, &tio);
  set_nonblocking(master);
  ports_.push_back(make_port(master, true, rig_now_().t_s));
  return std::nullopt;
}

FixtureInstrument::Port FixtureInstrument::make_port(int fd, bool is_pty, double now_s) const {
  Port p;
  p.fd = fd;
  p.is_pty = is_pty;
  const InstrumentOptions options{spec_.stream, spec_.stream_rate_hz, spec_.serial};
  for (const auto& e : instrument_emulators())
    if (spec_.protocol == e.protocol) p.instrument = e.make(options, now_s);
  if (!p.instrument)  // parse_instrument_spec admits only registered names
    p.instrument = instrument_emulators().front().make(options, now_s);
  return p;
}

std::vector<int> FixtureInstrument::poll_fds() const {
  std::vector<int> fds{listen_fd_};
  for (const auto& p : ports_) fds.push_back(p.fd);
  return fds;
}

void FixtureInstrument::on_ready(std::size_t slot, short revents) {
  if (slot == 0) {
    const int c = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
    if (c >= 0) {
      set_nonblocking(c);
      ports_.push_back(make_port(c, false, rig_now_().t_s));
    }
    return;
  }
  Port& p = ports_[slot - 1];
  if (revents & POLLIN) {
    serve(p);
  } else if (!p.is_pty) {
    ::close(p.fd);
    p.fd = -1;
  }
}

void FixtureInstrument::serve(Port& p) {
  char buf[256];
  const ssize_t n = ::read(p.fd, buf, sizeof buf);
  if (n <= 0) {
    if (n < 0 && (errno == EAGAIN || errno == EIO) && p.is_pty) return;  // pty without a reader
    if (n < 0 && errno == EAGAIN) return;
    ::close(p.fd);
    p.fd = -1;
    return;
  }
  const double t = rig_now_().t_s;
  write(p, p.instrument->receive(std::string_view(buf, static_cast<size_t>(n)), t,
                                 [this] { return reading(); }));
}

void FixtureInstrument::tick() {
  const double t = rig_now_().t_s;
  for (auto& p : ports_)
    if (p.fd >= 0) {
      write(p, p.instrument->due(t, [this] { return reading(); }));
      if (!p.held.empty()) release_held(p);
    }
  std::erase_if(ports_, [](const Port& p) { return p.fd < 0; });
}

void FixtureInstrument::write(Port& p, std::string bytes) {
  if (bytes.empty() || faults_.silence) return;  // a silent instrument sends nothing at all
  if (faults_.garbage > 0) {  // junk on the line before the next thing the instrument sends
    std::string junk;
    for (int i = 0; i < faults_.garbage; ++i) junk += static_cast<char>(rng_() & 0xFF);
    faults_.garbage = 0;
    bytes = junk + bytes;
  }
  if (p.is_pty && noise_.line_buffer_s > 0) {  // through the adapter's FIFO
    const double t = rig_now_().t_s;
    if (!p.held.empty() && t - p.held.front().first > noise_.line_buffer_s) {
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
void FixtureInstrument::release_held(Port& p) {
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

std::size_t FixtureInstrument::line_held_bytes() const {
  for (const auto& p : ports_)
    if (p.is_pty) return p.held_bytes;
  return 0;
}

SensorModel FixtureInstrument::model(bool iron_mounted) const {
  return iron_mounted ? with_iron(sensor_, iron_) : sensor_;
}

// The field this sensor sees now: the true reading at the table's attitude, noise, drift, the
// motors' disturbance while moving, injected spikes, and the optional unsettled marker.
Vec3 FixtureInstrument::reading() {
  const RigNow rig = rig_now_();
  if (faults_.frozen && frozen_) {
    ++readings_sent_;
    return *frozen_;
  }
  std::normal_distribution<double> noise(0, noise_.noise_nT), motion(0, noise_.motion_noise_nT);
  Vec3 h = true_reading(model(rig.iron_mounted), field_lab_nT_, rig.attitude);
  for (int k = 0; k < 3; ++k) {
    const double n = noise(rng_);  // drawn before the motion's: `a(rng) + b(rng)` has no order
    h[k] += n + noise_.drift_nT_per_s * rig.t_s + (rig.moving ? motion(rng_) : 0.0);
  }
  if (faults_.spikes > 0) {
    --faults_.spikes;
    h[static_cast<int>(rng_() % 3)] += 5000;
  }
  if (noise_.mark_unsettled_nT != 0 && rig.mark) {
    h.x() += noise_.mark_unsettled_nT;  // taken while moving or before the settle time ended
    ++readings_marked_;
  }
  ++readings_sent_;
  frozen_ = h;
  return h;
}

std::optional<std::string> FixtureInstrument::control(const std::string& verb,
                                                      const std::string& arg) {
  auto on = [](const std::string& s) { return s == "on" || s == "1" || s == "true"; };
  if (verb == "garbage") return faults_.garbage = std::max(1, std::atoi(arg.c_str())), "OK";
  if (verb == "silence") return faults_.silence = on(arg), "OK";
  if (verb == "frozen") return faults_.frozen = on(arg), "OK";
  if (verb == "spikes") return faults_.spikes = std::max(1, std::atoi(arg.c_str())), "OK";
  if (verb == "drop") {  // the TCP link breaks (a cable pulled)
    int dropped = 0;
    for (auto& p : ports_)
      if (!p.is_pty && p.fd >= 0) {
        ::close(p.fd);
        p.fd = -1;
        ++dropped;
      }
    return "OK dropped " + std::to_string(dropped);
  }
  return std::nullopt;
}

nlohmann::json FixtureInstrument::truth() const {
  auto session = [&](const SensorModel& s) {
    return nlohmann::json{
        {"sensor_matrix", mat_json(s.sensor_matrix)},
        {"offset_nT", vec_json(s.offset_nT)},
        {"matrix", mat_json(s.sensor_matrix.inverse())},
        {"field_det1_nT", field_lab_nT_.norm() * std::cbrt(s.sensor_matrix.determinant())}};
  };
  // The mounting as the fit defines it: the rotation Q of A = P·Q (P symmetric), which holds
  // the fixture's mounting and the sensor's own misalignment.
  const Mat3& a = sensor_.sensor_matrix;
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(a.transpose() * a);
  const Mat3 q = a * eig.operatorInverseSqrt();
  const Attitude qa = attitude_from_rotation(q);
  return {{"protocol", spec_.protocol},
          {"serial", spec_.serial},
          {"without_iron", session(model(false))},
          {"with_iron", session(model(true))},
          {"mount",
           {{"fixture_deg",
             {spec_.mount_deg.yaw_deg, spec_.mount_deg.pitch_deg, spec_.mount_deg.roll_deg}},
            {"matrix", mat_json(q)},
            {"rotation_deg", {qa.yaw_deg, qa.pitch_deg, qa.roll_deg}}}}};
}

nlohmann::json FixtureInstrument::state() const {
  return {{"readings_sent", readings_sent_},
          {"readings_marked", readings_marked_},
          {"connections", std::count_if(ports_.begin(), ports_.end(),
                                        [](const Port& p) { return !p.is_pty && p.fd >= 0; })},
          {"silent", faults_.silence},
          {"frozen", faults_.frozen},
          {"line_held_bytes", line_held_bytes()},
          {"line_overrun_bytes", line_overrun_bytes_}};
}

}  // namespace magrig::sim
