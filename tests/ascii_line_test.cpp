// The generic ASCII-line magnetometer driver: its line parser, and both of its modes (polled and
// streaming) against magrig-sim's FVM-400-style instrument, compared with the simulator's truth.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include "calib/attitude.hpp"
#include "drivers/ascii_line.hpp"
#include "sim_process.hpp"

using namespace magrig;
using namespace magrig::drivers;
using magrig::testing::SimProcess;

TEST(AsciiLine, ParsesFieldsColumnsAndScale) {
  AsciiLineConfig c;
  auto v = parse_ascii_line("+12345.5, -2345.25 ,40000,46520.1", c);
  ASSERT_TRUE(v);
  EXPECT_EQ(*v, Vec3(12345.5, -2345.25, 40000));
  c.separator = ' ';
  c.columns = {3, 1, 2};
  c.scale_to_nT = 100000;  // gauss → nT
  auto g = parse_ascii_line("T=1 0.1\t-0.2   0.45  0.05", c);
  ASSERT_TRUE(g);
  EXPECT_NEAR(g->x(), 45000, 1e-6);
  EXPECT_NEAR(g->y(), 10000, 1e-6);
  EXPECT_NEAR(g->z(), -20000, 1e-6);
  AsciiLineConfig d;
  for (const char* bad : {"1,2", "1,x,3", "1,2,3e999", "", ",,", "1,2,3 4"})
    EXPECT_FALSE(parse_ascii_line(bad, d)) << bad;
}

class AsciiLineSim : public ::testing::TestWithParam<bool> {};

TEST_P(AsciiLineSim, ReadingsMatchTruthAtTheHomeAttitude) {
  const bool polled = GetParam();
  const std::string truth_file =
      ::testing::TempDir() + "magrig-ascii-truth-" + std::to_string(::getpid()) + ".json";
  SimProcess sim({"--seed", "12", "--magnetometer-protocol", "ascii-line", "--truth", truth_file,
                  "--drift-nT-per-s", "0"});
  std::ifstream in(truth_file);
  const auto t = nlohmann::json::parse(in);
  std::filesystem::remove(truth_file);
  Mat3 a;
  Vec3 b, m;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) a(r, k) = t["without_iron"]["sensor_matrix"][r][k];
    b[r] = t["without_iron"]["offset_nT"][r];
    m[r] = t["field_vector_nT"][r];
  }
  AsciiLineConfig c;
  c.link.transport = LinkConfig::Transport::serial;
  c.link.device = sim.magnetometer_pty();
  if (polled) {
    c.poll_command = "D\r\n";
  } else {
    c.start_command = "S1\r\n";
    c.stop_command = "S0\r\n";
  }
  AsciiLineMagnetometer mag(c);
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  auto r = mag.read(25, 1, std::chrono::seconds(6));
  ASSERT_TRUE(r) << r.error().message;
  Vec3 mean = Vec3::Zero();
  for (const auto& s : *r) mean += s.field_nT / 25.0;
  const Vec3 expected = a * (sensor_from_lab(Attitude{}) * m) + b;  // the table rests at 0, 0, 0
  const double sd = std::sqrt(1.0 + 1.0 / 12) / 5.0;                // noise 1 nT, printed to 1 nT
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(mean[k], expected[k], 6 * sd) << k;
  EXPECT_EQ(mag.lines_rejected(), 0);
}
INSTANTIATE_TEST_SUITE_P(Modes, AsciiLineSim, ::testing::Values(true, false), [](const auto& i) {
  return i.param ? std::string("polled") : std::string("streaming");
});

TEST(AsciiLineSimFaults, GarbageLinesAreCountedAndSkipped) {
  SimProcess sim({"--magnetometer-protocol", "ascii-line"});
  AsciiLineConfig c;
  c.link.transport = LinkConfig::Transport::tcp;
  c.link.port = sim.magnetometer_port();
  c.poll_command = "D\r\n";
  AsciiLineMagnetometer mag(c);
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  EXPECT_EQ(sim.ctl("mag garbage 400"), "OK");  // longer than any line: dropped whole
  auto r = mag.read(5, 0, std::chrono::seconds(5));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->size(), 5u);
  EXPECT_GE(mag.lines_rejected(), 1);
  for (const auto& s : *r) EXPECT_LT(std::abs(s.field_nT.norm() - 46520), 0.2 * 46520);
}

// A streaming fluxgate on a serial line that holds seconds of output (a USB adapter behind a
// throttled tty, the simulator's --line-buffer-s): while the host is busy moving the table for
// seconds, the instrument goes on sending. Then the iron block goes on, and a read begins. Every
// reading it returns must show the iron: a line sent before the read, however late the line
// delivers it, is never taken for a fresh one.
TEST(AsciiLineStreaming, LinesSentBeforeAReadNeverCountHoweverLateTheyArrive) {
  const std::string truth_file =
      ::testing::TempDir() + "magrig-ascii-late-" + std::to_string(::getpid()) + ".json";
  SimProcess sim({"--seed", "5", "--magnetometer-protocol", "ascii-line", "--magnetometer-stream",
                  "--stream-rate-hz", "20", "--line-buffer-s", "15", "--truth", truth_file,
                  "--drift-nT-per-s", "0"});
  std::ifstream in(truth_file);
  const auto t = nlohmann::json::parse(in);
  std::filesystem::remove(truth_file);
  auto expected = [&](const char* session) {
    Mat3 a;
    Vec3 b, m;
    for (int r = 0; r < 3; ++r) {
      for (int k = 0; k < 3; ++k) a(r, k) = t[session]["sensor_matrix"][r][k];
      b[r] = t[session]["offset_nT"][r];
      m[r] = t["field_vector_nT"][r];
    }
    return Vec3(a * (sensor_from_lab(Attitude{}) * m) + b);  // the table rests at 0, 0, 0
  };
  const Vec3 without = expected("without_iron"), with = expected("with_iron");
  ASSERT_GT((with - without).norm(), 300) << "the iron must show, or the test cannot fail";
  AsciiLineConfig c;
  c.link.transport = LinkConfig::Transport::serial;
  c.link.device = sim.magnetometer_pty();
  AsciiLineMagnetometer mag(c);
  ASSERT_TRUE(mag.open());
  ASSERT_TRUE(mag.configure());
  for (int pose = 0; pose < 2; ++pose) {
    // The host is busy elsewhere (a long move) for 6 s, longer than the 256 bytes the tty shows.
    std::this_thread::sleep_for(std::chrono::seconds(6));
    ASSERT_EQ(sim.ctl(pose == 0 ? "iron on" : "iron off"),
              "OK iron " + std::string(pose == 0 ? "on" : "off"));
    auto r = mag.read(20, 1, std::chrono::seconds(5));
    ASSERT_TRUE(r) << r.error().message;
    const Vec3& now = pose == 0 ? with : without;
    for (const auto& s : *r)
      EXPECT_LT((s.field_nT - now).cwiseAbs().maxCoeff(), 20)
          << "pose " << pose << ": a reading from before the read began";
  }
  const auto st = nlohmann::json::parse(sim.ctl("state").substr(3));
  EXPECT_EQ(st["line_overrun_bytes"], 0) << "read all the time: the adapter never fills";
  EXPECT_EQ(mag.lines_rejected(), 0);
}
