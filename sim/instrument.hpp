#pragma once
// One simulated magnetometer protocol: the bytes a host sends in, the bytes the instrument sends
// back, and what it sends by itself (continuous or free-running output). Written from each
// instrument's own documentation, independently of drivers/. The rig supplies the reading (the
// field at the table's attitude now, with noise and faults); an emulator only encodes it and
// keeps the instrument's state (modes, rate, write enable).
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "calib/types.hpp"

namespace magrig::sim {

using ReadingSource = std::function<Vec3()>;  // the field now, in nT

class InstrumentEmulator {
 public:
  virtual ~InstrumentEmulator() = default;
  // Bytes received from the host; returns the reply bytes (command answers, polled readings).
  virtual std::string receive(std::string_view bytes, double now_s, const ReadingSource& read) = 0;
  // What the instrument sends by itself up to now_s (continuous mode, a free-running stream).
  virtual std::string due(double now_s, const ReadingSource& read) = 0;
};

// Honeywell HMR2300 (datasheet commands *ddWE, *ddR=, *ddA, *ddB, *ddP, *ddC, ESC, *ddQ, ...).
// `*ddWE` enables the next command only: a write command (R=, A, B, ZN/ZF, TN/TF, VN/VF, SP, RST,
// ID=, !BR=) without it is answered `WE_OFF` and not carried out, whatever came before.
// continuous_at_power_up: the unit was stored (*ddSP) in continuous mode, so it streams from
// the moment the port opens until ESC.
// `*dd#` answers "SER# " and `serial`.
std::unique_ptr<InstrumentEmulator> make_hmr2300(bool continuous_at_power_up, double now_s,
                                                 std::string serial);

// An FVM-400-style fluxgate: "x,y,z,total\r\n" in nT; "D" answers one line, "S1" streams at
// 10 lines/s, "S0" stops. free_running: it streams at stream_rate_hz from the moment the port
// opens and ignores S0 (as instruments that have no stop command do).
std::unique_ptr<InstrumentEmulator> make_ascii_line(bool free_running, double stream_rate_hz,
                                                    double now_s);

// How the rig was started (magrig-sim serve --magnetometer-stream, --stream-rate-hz).
struct InstrumentOptions {
  bool streams_at_power_up = false;
  double stream_rate_hz = 10;
  std::string serial;  // what an instrument that can say its serial number answers
};

// The simulator's instruments by protocol name (--magnetometer-protocol), in instruments.cpp,
// one line each; the first is the default.
struct InstrumentRegistration {
  const char* protocol;
  std::unique_ptr<InstrumentEmulator> (*make)(const InstrumentOptions& options, double now_s);
};
std::span<const InstrumentRegistration> instrument_emulators();

}  // namespace magrig::sim
