// Interoperability with software no one here wrote: mbpoll reads and writes the simulator's
// registers; the turntable driver, configured from JSON with a non-default register map, drives
// a Modbus server written with pymodbus.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>
#include <csignal>
#include <cstdio>
#include <map>
#include <regex>

#include "drivers/modbus_turntable.hpp"
#include "sim_process.hpp"

using namespace magrig;
using namespace magrig::drivers;
using magrig::testing::SimProcess;

namespace {

std::string run(const std::string& cmd) {
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  std::string out;
  char b[512];
  while (p && std::fgets(b, sizeof b, p)) out += b;
  if (p) ::pclose(p);
  return out;
}

// mbpoll prints "[address]: \tvalue" lines.
std::map<int, long> mbpoll_values(const std::string& out) {
  std::map<int, long> v;
  const std::regex line(R"(\[(\d+)\]:\s+(-?\d+))");
  for (std::sregex_iterator it(out.begin(), out.end(), line), end; it != end; ++it)
    v[std::stoi((*it)[1])] = std::stol((*it)[2]);
  return v;
}

// mbpoll [options] host [values to write]
std::string mbpoll(int port, const std::string& args, const std::string& write = "") {
  return run("mbpoll -m tcp -a 1 -0 -1 -p " + std::to_string(port) + " " + args + " 127.0.0.1 " +
             write);
}

}  // namespace

TEST(Interop, MbpollReadsAndWritesTheSimulatorsRegisters) {
  SimProcess sim;
  // Globals: map version 1, status with the remote bit (and in position at power-on).
  auto g = mbpoll_values(mbpoll(sim.modbus_port(), "-t 4 -r 0 -c 5"));
  ASSERT_EQ(g.size(), 5u) << mbpoll(sim.modbus_port(), "-t 4 -r 0 -c 5");
  EXPECT_EQ(g[4], 1);
  EXPECT_TRUE(g[1] & 16);
  // Pitch soft limits at power-on: ±60° in 1e-4° (int32, high word first).
  auto lim = mbpoll_values(mbpoll(sim.modbus_port(), "-t 4:int -B -r 134 -c 2"));
  EXPECT_EQ(lim[134], -600000);
  EXPECT_EQ(lim[136], 600000);
  // Write a yaw set-point (25.5°) and enable + start, all with mbpoll.
  mbpoll(sim.modbus_port(), "-t 4:int -B -r 104", "255000");
  auto target = mbpoll_values(mbpoll(sim.modbus_port(), "-t 4:int -B -r 104 -c 1"));
  EXPECT_EQ(target[104], 255000);
  mbpoll(sim.modbus_port(), "-t 4 -r 0", "9");
  // Read the move back with the driver until it is in position (bounded), then with mbpoll.
  ModbusTurntableConfig c;
  c.port = sim.modbus_port();
  ModbusTurntable table(c);
  auto st = table.read_state();
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (st && !(st->all_in_position && std::abs(st->axes[0].position_deg - 25.5) < 0.01) &&
         std::chrono::steady_clock::now() < deadline)
    st = table.read_state();
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[0].position_deg, 25.5, 0.01);
  auto actual = mbpoll_values(mbpoll(sim.modbus_port(), "-t 4:int -B -r 106 -c 1"));
  EXPECT_NEAR(actual[106], 255000, 100);  // within the 0.01° window, in encoder counts
}

TEST(Interop, DriverDrivesAPymodbusServerWithAnotherRegisterMap) {
  // Start the pymodbus peer; it prints {"port": N} once it listens.
  int in[2], out[2];
  ASSERT_EQ(::pipe(in), 0);
  ASSERT_EQ(::pipe(out), 0);
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    ::dup2(in[0], 0);
    ::dup2(out[1], 1);
    ::close(in[1]);
    ::close(out[0]);
    const std::string script =
        std::string(MAGRIG_SOURCE_DIR) + "/tests/peers/pymodbus_turntable.py";
    ::execl("/usr/bin/python3", "python3", script.c_str(), nullptr);
    ::_exit(127);
  }
  ::close(in[0]);
  ::close(out[1]);
  std::string line;
  char ch;
  while (::read(out[0], &ch, 1) == 1 && ch != '\n') line += ch;
  ASSERT_FALSE(line.empty()) << "pymodbus peer did not start";
  const int port = nlohmann::json::parse(line)["port"];

  const auto section = nlohmann::json::parse(R"({
    "transport": "tcp", "host": "127.0.0.1", "port": )" +
                                             std::to_string(port) + R"(,
    "heartbeat_timeout_ms": 0, "settle_allowance_ms": 1000,
    "register_map": {
      "global_control": 200, "global_status": 201, "heartbeat_counter": 202,
      "heartbeat_timeout_ms": 203, "map_version": 204,
      "axis_base": 300, "axis_stride": 32, "word_order": "low_first", "angle_lsb_deg": 0.001
    },
    "axes": [
      {"min_deg": -180, "max_deg": 180, "rate_deg_per_s": 40, "acceleration_deg_per_s2": 1000},
      {"min_deg": -45, "max_deg": 45, "rate_deg_per_s": 40, "acceleration_deg_per_s2": 1000},
      {"min_deg": -45, "max_deg": 45, "rate_deg_per_s": 40, "acceleration_deg_per_s2": 1000}
    ]
  })");
  auto cfg = drivers::parse_modbus_turntable(section);
  ASSERT_TRUE(cfg) << cfg.error();
  ModbusTurntable table(*cfg);
  auto c = table.configure();
  ASSERT_TRUE(c) << c.error().message;
  ASSERT_TRUE(table.activate());
  auto st = table.move_to({-42.5, 12.25, -30});
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_NEAR(st->axes[0].position_deg, -42.5, 1e-3);
  EXPECT_NEAR(st->axes[1].position_deg, 12.25, 1e-3);
  EXPECT_NEAR(st->axes[2].position_deg, -30, 1e-3);
  // The peer's own limit is not ours: the configured ±45° refuses 50° before anything is sent.
  auto refused = table.move_to({0, 50, 0});
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, DeviceErrc::out_of_range);
  ::close(in[1]);  // the peer exits when its stdin closes
  ::close(out[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
}

TEST(TurntableConfig, ErrorsNameTheKeyAndTheRule) {
  struct Case {
    const char* json;
    const char* expect;
  };
  for (const Case& k : {Case{R"({"port": 70000})", "turntable.port: must be ≤ 65535, got 70000"},
                        Case{R"({"transport": "udp"})",
                             "turntable.transport: must be one of tcp, rtu, got \"udp\""},
                        Case{R"({"axes": [{}, {"max_deg": 120}, {}]})",
                             "turntable.axes[1].max_deg: must be ≤ 90, got 120"},
                        Case{R"({"axes": [{}]})", "turntable.axes: must be an array of 3 objects"},
                        Case{R"({"register_map": {"axis_base": "x"}})",
                             "turntable.register_map.axis_base: must be a whole number"},
                        Case{R"({"register_map": {"axis": {"targt": 4}}})",
                             "turntable.register_map.axis.targt: unknown key"},
                        Case{R"({"prot": 502})", "turntable.prot: unknown key"},
                        Case{R"({"transport": "rtu"})", "RTU transport needs a serial device"}}) {
    auto r = drivers::parse_modbus_turntable(nlohmann::json::parse(k.json));
    ASSERT_FALSE(r) << k.json;
    EXPECT_NE(r.error().find(k.expect), std::string::npos) << r.error();
  }
  auto good = drivers::parse_modbus_turntable(
      nlohmann::json::parse(R"({"register_map": {"word_order": "low_first"}})"));
  ASSERT_TRUE(good) << good.error();
  EXPECT_FALSE(good->map.high_word_first);
}

TEST(Interop, ModbusRtuOverALinkedPtyPair) {
  // socat links two ptys; the simulator serves RTU on one, the driver talks RTU on the other.
  const std::string dir = ::testing::TempDir() + "magrig-rtu-" + std::to_string(::getpid());
  ASSERT_EQ(std::system(("mkdir -p " + dir).c_str()), 0);
  int err[2];
  ASSERT_EQ(::pipe(err), 0);
  const pid_t socat = ::fork();
  ASSERT_GE(socat, 0);
  if (socat == 0) {
    ::dup2(err[1], 2);
    ::close(err[0]);
    const std::string a = "pty,raw,echo=0,link=" + dir + "/sim",
                      b = "pty,raw,echo=0,link=" + dir + "/drv";
    ::execlp("socat", "socat", "-d", "-d", a.c_str(), b.c_str(), nullptr);
    ::_exit(127);
  }
  ::close(err[1]);
  std::string log;
  char ch;
  while (log.find("starting data transfer loop") == std::string::npos &&
         ::read(err[0], &ch, 1) == 1)
    log += ch;
  ASSERT_NE(log.find("starting data transfer loop"), std::string::npos) << log;
  {
    SimProcess sim({"--modbus-rtu", dir + "/sim"});
    ModbusTurntableConfig c;
    c.transport = ModbusTurntableConfig::Transport::rtu;
    c.device = dir + "/drv";
    c.baud = 115200;
    c.heartbeat_timeout = std::chrono::milliseconds(0);
    c.axes = {AxisLimits{-360, 360, 90, 180}, AxisLimits{-60, 60, 60, 120},
              AxisLimits{-60, 60, 60, 120}};
    ModbusTurntable table(c);
    auto s = table.configure();
    ASSERT_TRUE(s) << s.error().message;
    ASSERT_TRUE(table.activate());
    auto st = table.move_to({-20, 10, 5});
    ASSERT_TRUE(st) << st.error().message;
    EXPECT_NEAR(st->axes[0].position_deg, -20, 0.01);
    EXPECT_NEAR(st->axes[2].position_deg, 5, 0.01);
  }
  ::kill(socat, SIGTERM);
  ::waitpid(socat, nullptr, 0);
  ::close(err[0]);
  std::system(("rm -rf " + dir).c_str());
}
