#pragma once
// magrig-sim serve: one process, one poll() loop, serving
//  - the turntable over Modbus TCP (libmodbus server side) with the default register map,
//  - the magnetometer on a pty and on a TCP port, speaking the HMR2300 protocol,
//  - a control channel (text lines over TCP) to mount the iron block and inject faults.
// Its wire encoding is written here, independently of drivers/ (a codec bug cannot hide behind
// itself). docs/simulator.md.
#include <cstdint>
#include <string>

#include "sim/physics.hpp"

namespace magrig::sim {

struct ServeOptions {
  std::uint64_t seed = 1;
  int modbus_port = 0;            // 0: any free port (printed on stdout)
  std::string modbus_rtu_device;  // also serve Modbus RTU (unit 1, 115200 8N1) on this tty
  int magnetometer_port = 0;
  int ctl_port = 0;
  bool magnetometer_pty = true;
  // "hmr2300", or "ascii-line": an FVM-400-style instrument printing "x,y,z,total" in nT per line,
  // one line for "D", streaming at 10 lines/s after "S1" until "S0".
  std::string magnetometer_protocol = "hmr2300";
  double noise_nT = 1.0;
  double drift_nT_per_s = 0.01;
  double motion_noise_nT = 25.0;  // extra disturbance while any motor moves
  bool iron_mounted = false;
  SiteField site;
  std::string truth_file;
};

// Runs until SIGINT/SIGTERM or until stdin closes; returns the exit status.
int serve(const ServeOptions& options);

}  // namespace magrig::sim
