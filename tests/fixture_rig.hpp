#pragma once
// The fixture of four sensors that the Fixture tests and bench/fixture_throughput.cpp run on
// magrig-sim: two HMR2300 (one on the pty as a serial line, one behind a TCP serial server) and
// two fluxgates streaming at 100 and 50 Hz, also while the table moves. Mountings: as drawn,
// upside down and turned (a preset), 30° in yaw (no preset), 90° in roll (a preset).
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "sim_process.hpp"

namespace magrig::testing {

struct FixtureSensor {
  const char* id;
  const char* sim;        // its --instrument
  double stream_rate_hz;  // a fluxgate's; 0: an HMR2300 at 154 sps
};
inline constexpr FixtureSensor kFixture[] = {
    {"board", "id=board,protocol=hmr2300", 0},
    {"flipped", "id=flipped,protocol=hmr2300,mount-deg=90:0:180,pty=0", 0},
    {"skewed", "id=skewed,protocol=ascii-line,stream,rate-hz=100,mount-deg=30:0:0,pty=0", 100},
    {"rolled", "id=rolled,protocol=ascii-line,stream,rate-hz=50,mount-deg=0:0:90,pty=0", 50},
};

inline std::vector<std::string> fixture_sim_args() {
  std::vector<std::string> args;
  for (const auto& f : kFixture) args.insert(args.end(), {"--instrument", f.sim});
  return args;
}

// One sensor's entry of `magnetometers` for the instrument the simulator serves as `id`: on its
// pty when it has one, else its TCP port. Null when the simulator has no such instrument.
inline nlohmann::json fixture_sensor_config(const SimProcess& sim, const std::string& id) {
  double rate_hz = 0;
  for (const auto& f : kFixture)
    if (id == f.id) rate_hz = f.stream_rate_hz;
  for (const auto& e : sim.info()["instruments"]) {
    if (e["id"] != id) continue;
    nlohmann::json s =
        rate_hz > 0
            ? nlohmann::json{{"driver", "ascii-line"},
                             {"sample_rate_hz", rate_hz},
                             {"resolution_nT", 1},
                             {"samples_per_pose", 10}}
            : nlohmann::json{{"driver", "hmr2300"}, {"rate_sps", 154}, {"samples_per_pose", 8}};
    s["id"] = id;
    s["discard_per_pose"] = 2;
    if (e.contains("pty")) {
      s["transport"] = "serial";
      s["device"] = e["pty"];
    } else {
      s["transport"] = "tcp";
      s["port"] = e["tcp_port"];
    }
    return s;
  }
  return nullptr;
}

}  // namespace magrig::testing
