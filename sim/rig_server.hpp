#pragma once
// magrig-sim serve: one process, one poll() loop, serving
//  - the turntable over Modbus TCP (libmodbus server side) with the default register map, and
//    as an ACUTROL3000-style SCPI controller on a TCP port of its own,
//  - the magnetometer on a pty and on a TCP port, speaking the HMR2300 or an ASCII-line protocol
//    (sim/instrument.hpp: one emulator per protocol),
//  - a control channel (text lines over TCP) to mount the iron block and inject faults.
// Its wire encoding is written here, independently of drivers/ (a codec bug cannot hide behind
// itself). docs/simulator.md.
#include <cstdint>
#include <string>

#include <vector>

#include "sim/fixture_instrument.hpp"
#include "sim/physics.hpp"

namespace magrig::sim {

struct ServeOptions {
  std::uint64_t seed = 1;
  int modbus_port = 0;            // 0: any free port (printed on stdout)
  std::string modbus_rtu_device;  // also serve Modbus RTU (unit 1, 115200 8N1) on this tty
  // The same table also as an ACUTROL3000-style controller: SCPI lines over TCP
  // (sim/acutrol_emulator.hpp). 0: any free port (printed on stdout as acutrol_tcp_port).
  int acutrol_port = 0;
  int magnetometer_port = 0;
  // The fixture's instruments (--instrument), each with its own sensor, mounting, ports and
  // faults; empty: one, "m0", from the magnetometer_* options below.
  std::vector<InstrumentSpec> instruments;
  int ctl_port = 0;
  bool magnetometer_pty = true;
  // "hmr2300", or "ascii-line": an FVM-400-style instrument printing "x,y,z,total" in nT per line,
  // one line for "D", streaming at 10 lines/s after "S1" until "S0".
  std::string magnetometer_protocol = "hmr2300";
  double noise_nT = 1.0;
  double drift_nT_per_s = 0.01;
  double motion_noise_nT = 25.0;  // extra disturbance while any motor moves
  bool iron_mounted = false;
  // The instrument streams from the moment its port opens (HMR2300: stored in continuous mode,
  // until ESC; ascii-line: free-running at stream_rate_hz, S0 ignored), also while the table moves.
  bool magnetometer_stream = false;
  double stream_rate_hz = 50;
  // The pty's line as a USB-serial adapter and a throttled tty make it (0: off): what the host
  // has not read waits in the adapter's FIFO, which holds line_buffer_s seconds of the
  // instrument's output (later bytes are lost, an overrun), and is handed to the host only while
  // fewer than 256 bytes wait unread at the tty. A host that drains what it sees once still
  // receives seconds of old lines afterwards, as from a real adapter after a long move.
  double line_buffer_s = 0;
  // Readings taken while any axis moves, or less than mark_settle_s after it came to rest, get
  // mark_unsettled_nT added on x: a test can then tell whether any reached a pose.
  double mark_unsettled_nT = 0;
  double mark_settle_s = 0;
  // A foreign controller's power-on defaults (0: the model's own): every axis' rate, and the
  // watchdog it starts with (its heartbeat-timeout register).
  double power_on_rate_deg_per_s = 0;
  int power_on_heartbeat_timeout_ms = 0;
  int map_version = 1;
  SiteField site;
  std::string truth_file;
};

// The instrument of the --magnetometer-* options: the one of a rig without --instrument, and
// the start of instrument `index`'s spec before its own keys (only the first gets the port).
InstrumentSpec default_instrument(const ServeOptions& opt, std::size_t index);

// Runs until SIGINT/SIGTERM or until stdin closes; returns the exit status.
int serve(const ServeOptions& options);

}  // namespace magrig::sim
