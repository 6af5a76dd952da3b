// The HMR2300 driver against magrig-sim on a pty and on TCP: readings at a known attitude match
// the simulator's truth within its noise; garbage, spikes and silence are counted, resynchronised
// or timed out with a clear message.
#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "calib/attitude.hpp"
#include "drivers/hmr2300.hpp"
#include "drivers/modbus_turntable.hpp"
#include "sim_process.hpp"

using namespace magrig;
using namespace magrig::drivers;
using magrig::testing::SimProcess;

namespace {

Hmr2300Config pty_config(const SimProcess& sim, hmr2300::Format f) {
  Hmr2300Config c;
  c.link.transport = LinkConfig::Transport::serial;
  c.link.device = sim.magnetometer_pty();
  c.link.baud = 19200;
  c.rate_sps = 154;
  c.format = f;
  return c;
}

Hmr2300Config tcp_config(const SimProcess& sim) {
  Hmr2300Config c;
  c.link.transport = LinkConfig::Transport::tcp;
  c.link.port = sim.magnetometer_port();
  c.rate_sps = 100;
  return c;
}

struct Truth {
  Mat3 a;
  Vec3 b, m;
  double nT_per_count, noise;
};

Truth read_truth(const std::string& path) {
  std::ifstream in(path);
  const auto j = nlohmann::json::parse(in);
  Truth t;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) t.a(r, c) = j["without_iron"]["sensor_matrix"][r][c];
    t.b[r] = j["without_iron"]["offset_nT"][r];
    t.m[r] = j["field_vector_nT"][r];
  }
  t.nT_per_count = j["nT_per_count"];
  t.noise = j["noise_nT"];
  return t;
}

Vec3 mean(const std::vector<FieldSample>& s) {
  Vec3 sum = Vec3::Zero();
  for (const auto& x : s) sum += x.field_nT;
  return sum / double(s.size());
}

}  // namespace

class Hmr2300Sim : public ::testing::TestWithParam<hmr2300::Format> {};

TEST_P(Hmr2300Sim, ReadingsAtAKnownAttitudeMatchTruth) {
  const std::string truth_file =
      ::testing::TempDir() + "magrig-truth-" + std::to_string(::getpid()) + ".json";
  SimProcess sim({"--seed", "8", "--truth", truth_file, "--drift-nT-per-s", "0"});
  const Truth t = read_truth(truth_file);
  std::filesystem::remove(truth_file);

  ModbusTurntableConfig tc;
  tc.port = sim.modbus_port();
  tc.heartbeat_timeout = std::chrono::milliseconds(0);
  tc.axes = {AxisLimits{-360, 360, 90, 180}, AxisLimits{-60, 60, 60, 120},
             AxisLimits{-60, 60, 60, 120}};
  ModbusTurntable table(tc);
  ASSERT_TRUE(table.configure());
  ASSERT_TRUE(table.activate());
  const Attitude att{120, 35, -20};
  auto st = table.move_to(att);
  ASSERT_TRUE(st) << st.error().message;

  Hmr2300 mag(pty_config(sim, GetParam()));
  ASSERT_TRUE(mag.open());
  auto c = mag.configure();
  ASSERT_TRUE(c) << c.error().message;
  auto r = mag.read(60, 3, std::chrono::seconds(5));
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->size(), 60u);
  const Vec3 expected = t.a * (sensor_from_lab(st->attitude()) * t.m) + t.b;
  // Per reading: white noise plus quantisation (one count, uniform); the mean of 60 has sd
  // sqrt(σ² + q²/12)/√60 ≈ 0.28 nT. The encoder attitude differs from the true one by < 1e-4°
  // (≈ 0.1 nT of field direction). 6 sd + 0.3 nT.
  const double sd =
      std::sqrt(t.noise * t.noise + t.nT_per_count * t.nT_per_count / 12) / std::sqrt(60.0);
  const Vec3 got = mean(*r);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(got[k], expected[k], 6 * sd + 0.3) << "axis " << k;
  // Readings are whole counts.
  for (int k = 0; k < 3; ++k) {
    const double counts = r->front().field_nT[k] / t.nT_per_count;
    EXPECT_NEAR(counts, std::round(counts), 1e-6);
  }
  EXPECT_LE(r->front().time, r->back().time);
}
INSTANTIATE_TEST_SUITE_P(Formats, Hmr2300Sim,
                         ::testing::Values(hmr2300::Format::binary, hmr2300::Format::ascii));

// The datasheet: *ddWE enables the next write command only. The simulator holds to that on its
// own (a second write after one WE is refused with WE_OFF and not carried out), and the driver
// configures it, so the driver sends a WE before each write.
TEST(Hmr2300SimFaults, WriteEnableCoversOneWriteCommandOnly) {
  SimProcess sim;
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<uint16_t>(sim.magnetometer_port()));
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  const std::string cmds = "*00WE\r*00R=20\r*00A\r*00R=154\r*00WE\r*00Q\r*00B\r*00Q\r";
  ASSERT_EQ(::write(fd, cmds.data(), cmds.size()), static_cast<ssize_t>(cmds.size()));
  std::string got;
  char b[256];
  while (std::count(got.begin(), got.end(), '\r') < 8) {
    pollfd p{fd, POLLIN, 0};
    ASSERT_GT(::poll(&p, 1, 3000), 0) << got;
    const ssize_t n = ::read(fd, b, sizeof b);
    ASSERT_GT(n, 0);
    got.append(b, static_cast<size_t>(n));
  }
  ::close(fd);
  // WE, R=20 done; A and R=154 refused; WE, then a query uses the enable up; B refused.
  EXPECT_EQ(got, "OK\rOK\rWE_OFF\rWE_OFF\rOK\rASCII ON, R=20\rWE_OFF\rASCII ON, R=20\r");
  Hmr2300 mag(tcp_config(sim));
  ASSERT_TRUE(mag.open());
  auto c = mag.configure();
  EXPECT_TRUE(c) << c.error().message;
  auto r = mag.read(3, 0, std::chrono::milliseconds(3000));
  EXPECT_TRUE(r) << r.error().message;
}

TEST(Hmr2300SimFaults, GarbageIsCountedAndResynchronised) {
  SimProcess sim;
  Hmr2300 mag(tcp_config(sim));
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  EXPECT_EQ(sim.ctl("mag garbage 25"), "OK");
  auto r = mag.read(20, 0, std::chrono::seconds(5));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->size(), 20u);
  for (const auto& s : *r) EXPECT_LT(std::abs(s.field_nT.norm() - 46520) / 46520, 0.2);
}

TEST(Hmr2300SimFaults, SilenceTimesOutWithACount) {
  SimProcess sim;
  Hmr2300 mag(tcp_config(sim));
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  EXPECT_EQ(sim.ctl("mag silence on"), "OK");
  auto r = mag.read(10, 0, std::chrono::milliseconds(600));
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, DeviceErrc::timeout);
  EXPECT_NE(r.error().message.find("0 of 10 readings"), std::string::npos) << r.error().message;
  EXPECT_EQ(sim.ctl("mag silence off"), "OK");
  auto again = mag.read(5, 0, std::chrono::seconds(3));
  EXPECT_TRUE(again) << again.error().message;
}

TEST(Hmr2300SimFaults, SpikesArriveAsReadingsForTheRunnerToReject) {
  // The driver passes spikes on (they are valid records); rejecting them robustly is the job
  // runner's (median/MAD within a pose). Here: they are there, and only as many as injected.
  SimProcess sim;
  Hmr2300 mag(tcp_config(sim));
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  EXPECT_EQ(sim.ctl("mag spikes 3"), "OK");
  auto r = mag.read(30, 0, std::chrono::seconds(5));
  ASSERT_TRUE(r) << r.error().message;
  std::vector<double> norms;
  for (const auto& s : *r) norms.push_back(s.field_nT.norm());
  std::sort(norms.begin(), norms.end());
  const double median = norms[norms.size() / 2];
  const long spikes = std::count_if(norms.begin(), norms.end(),
                                    [&](double n) { return std::abs(n - median) > 1000; });
  EXPECT_EQ(spikes, 3);
}

TEST(Hmr2300SimFaults, BadConfigurationIsRefusedBeforeOpening) {
  Hmr2300Config c;
  c.link.device = "/dev/null";
  c.rate_sps = 77;
  Hmr2300 mag(c);
  auto s = mag.open();
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code, DeviceErrc::bad_config);
  EXPECT_NE(s.error().message.find("rate_sps"), std::string::npos);
  c.rate_sps = 20;
  c.link.device = "/nonexistent/tty";
  Hmr2300 missing(c);
  auto m = missing.open();
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code, DeviceErrc::not_connected);
}

// The TCP link pulled mid-stream: a named link error (the runner then reopens, Runner.*), and a
// reopened driver reads again.
TEST(Hmr2300SimFaults, ADroppedLinkIsNamedAndAReopenedDriverReadsAgain) {
  SimProcess sim;
  Hmr2300 mag(tcp_config(sim));
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  ASSERT_TRUE(mag.read(3, 0, std::chrono::seconds(3)));
  EXPECT_EQ(sim.ctl("mag drop"), "OK dropped 1");
  auto r = mag.read(10, 0, std::chrono::seconds(2));
  ASSERT_FALSE(r);
  EXPECT_TRUE(r.error().code == DeviceErrc::connection_lost ||
              r.error().code == DeviceErrc::not_connected)
      << to_string(r.error().code) << ": " << r.error().message;
  mag.close();
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  auto again = mag.read(5, 0, std::chrono::seconds(3));
  ASSERT_TRUE(again) << again.error().message;
  EXPECT_EQ(again->size(), 5u);
}
