#pragma once
// One instrument on the simulated fixture (magrig-sim serve --instrument): its own sensor errors,
// its own view of the iron block, its mounting on the table, its noise and faults, its ports (a
// TCP listener and optionally a pty) and each connection's emulator state. The rig
// (sim/rig_server.cpp) owns the table and the poll loop; it tells an instrument where the table
// stands whenever the instrument takes a reading. docs/simulator.md.
#include <poll.h>

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "sim/instrument.hpp"
#include "sim/physics.hpp"

namespace magrig::sim {

struct InstrumentSpec {
  std::string id = "m0";
  std::string protocol = "hmr2300";
  bool stream = false;  // streams from power-up, also while the table moves
  double stream_rate_hz = 50;
  // The sensor on the fixture, as yaw, pitch, roll (Z-Y-X) of its frame in the table's:
  // v_sensor = R(mount)·v_table, the convention of the table's own attitudes.
  Attitude mount_deg;
  int tcp_port = 0;  // 0: any free port
  bool pty = true;
  // Its serial number, as an HMR2300 answers `*dd#`; empty: 7 digits drawn from the seed and
  // its place on the fixture.
  std::string serial;
};

// Parses "id=m1,protocol=ascii-line,stream,rate-hz=100,mount-deg=30:0:0,port=0,pty=0,serial=S" over
// the defaults in `spec`; returns why not.
std::optional<std::string> parse_instrument_spec(const std::string& text, InstrumentSpec* spec);

// Where the rig stands when a reading is taken.
struct RigNow {
  double t_s = 0;
  Attitude attitude;
  bool moving = false;
  bool mark = false;  // within the unsettled marker's window (ServeOptions::mark_unsettled_nT)
  bool iron_mounted = false;
};

// The rig's options every instrument shares.
struct InstrumentNoise {
  double noise_nT = 1;
  double drift_nT_per_s = 0;
  double motion_noise_nT = 0;
  double mark_unsettled_nT = 0;
  double line_buffer_s = 0;
};

class FixtureInstrument {
 public:
  // index 0 draws its sensor, block and noise exactly as the one-instrument rig always did (so
  // every seeded figure stays); the others from seeds of their own.
  FixtureInstrument(InstrumentSpec spec, std::uint64_t seed, std::size_t index,
                    InstrumentNoise noise, Vec3 field_lab_nT, std::function<RigNow()> rig_now);
  ~FixtureInstrument();
  FixtureInstrument(const FixtureInstrument&) = delete;
  FixtureInstrument& operator=(const FixtureInstrument&) = delete;

  // Listens on its TCP port and opens its pty; returns why not.
  std::optional<std::string> open();
  const InstrumentSpec& spec() const { return spec_; }
  int tcp_port() const { return tcp_port_; }
  const std::string& pty_path() const { return pty_path_; }

  // The poll loop: this instrument's descriptors (the listener, then each connection), and what
  // to do when one is readable or hung up. `slot` counts from 0 over those descriptors.
  std::vector<int> poll_fds() const;
  void on_ready(std::size_t slot, short revents);
  // Its own output up to now (streams, the adapter's FIFO); reaps closed connections.
  void tick();

  // A fault of `mag …` on the control channel ("garbage 5", "silence on", "drop", …); returns
  // the reply, or nullopt for a command it does not know.
  std::optional<std::string> control(const std::string& verb, const std::string& arg);
  void clear_faults() { faults_ = Faults{}; }

  nlohmann::json truth() const;  // without_iron, with_iron, mount
  long readings_sent() const { return readings_sent_; }
  long readings_marked() const { return readings_marked_; }
  long line_overrun_bytes() const { return line_overrun_bytes_; }
  std::size_t line_held_bytes() const;
  nlohmann::json state() const;

 private:
  // A host's connection (the pty or a TCP client), with the instrument's state for it.
  struct Port {
    int fd = -1;
    bool is_pty = false;
    std::unique_ptr<InstrumentEmulator> instrument;
    // ServeOptions::line_buffer_s: the adapter's FIFO, each chunk with the time it was sent.
    std::deque<std::pair<double, std::string>> held;
    std::size_t held_bytes = 0;
  };
  struct Faults {
    int garbage = 0;
    bool silence = false;
    int spikes = 0;
    bool frozen = false;  // repeats one reading (a hung converter)
  };
  Port make_port(int fd, bool is_pty, double now_s) const;
  void serve(Port& p);
  void write(Port& p, std::string bytes);
  void release_held(Port& p);
  Vec3 reading();
  SensorModel model(bool iron_mounted) const;

  InstrumentSpec spec_;
  InstrumentNoise noise_;
  Vec3 field_lab_nT_;
  std::function<RigNow()> rig_now_;
  std::mt19937_64 rng_;
  SensorModel sensor_;  // with its mounting
  IronBlock iron_;
  Faults faults_;
  std::optional<Vec3> frozen_;
  int listen_fd_ = -1, tcp_port_ = 0;
  int pty_slave_ = -1;  // our own end of the host's tty: how much waits unread there
  std::string pty_path_;
  std::vector<Port> ports_;
  long readings_sent_ = 0, readings_marked_ = 0, line_overrun_bytes_ = 0;
};

}  // namespace magrig::sim
