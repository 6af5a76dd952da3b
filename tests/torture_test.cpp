// The socket torture test: 10 000 malformed, truncated, non-object, mistyped and binary lines
// spread over 200 concurrent clients, oversized requests, and clients that never read, three
// rounds over. Every bad line gets exactly one ERROR with a stable code, a well-behaved client
// is answered throughout, nothing is submitted, and the daemon's memory does not grow from round
// to round.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <fstream>
#include <random>
#include <set>
#include <thread>

#include "cli/api_client.hpp"
#include "daemon_process.hpp"
#include "raw_client.hpp"
#include "sim_process.hpp"

using magrig::testing::DaemonProcess;
using magrig::testing::proc_status_kib;
using magrig::testing::SimProcess;
using magrig::testing::TempDir;
using nlohmann::json;

namespace {

constexpr int kLines = 10000, kClients = 200, kOversized = 20, kNonReaders = 10;

std::vector<std::string> bad_lines(std::mt19937_64& rng) {
  const std::string full = R"({"class":"SUBMIT","id":1,"spec":{"schedule":"paper-18"}})";
  std::uniform_int_distribution<int> byte(0, 255);
  std::vector<std::string> lines;
  for (int i = 0; i < kLines; ++i) {
    const std::string id = std::to_string(i);
    switch (i % 8) {
      case 0: {  // binary: any bytes but the newline; never empty (empty lines are skipped)
        std::string b(1 + rng() % 200, 'x');
        for (char& c : b) {
          c = static_cast<char>(byte(rng));
          if (c == '\n') c = 'n';
        }
        if (b == "\r") b = "\x01";
        lines.push_back(b);
        break;
      }
      case 1:  // truncated
        lines.push_back(full.substr(0, 1 + rng() % (full.size() - 1)));
        break;
      case 2: {  // JSON, not an object
        static const char* kNot[] = {"[1,2,3]", "42", "\"STATUS\"", "null", "true", "  "};
        lines.push_back(kNot[rng() % 6]);
        break;
      }
      case 3:
        lines.push_back(R"({"id":)" + id + "}");
        break;
      case 4:
        lines.push_back(R"({"class":5,"id":)" + id + "}");
        break;
      case 5:
        lines.push_back(R"({"class":"STATUS","id":[)" + id + "]}");
        break;
      case 6:
        lines.push_back(R"({"class":"XYZ)" + id + R"(","id":)" + id + "}");
        break;
      default: {  // control commands with wrong fields: refused before anything moves
        static const char* kWrong[] = {R"({"class":"CONFIRM","id":0})",
                                       R"({"class":"SUBMIT","id":0,"spec":{"schedule":"nope"}})",
                                       R"({"class":"SUBMIT","id":0,"spec":{"settle_s":-1}})",
                                       R"({"class":"JOB","id":0,"job":"x"})",
                                       R"({"class":"RESUME","id":0,"job":99999})"};
        lines.push_back(kWrong[rng() % 5]);
      }
    }
  }
  return lines;
}

struct RoundResult {
  int replies = 0, errors_with_code = 0, too_long = 0;
  std::set<std::string> codes;
};

RoundResult torture_round(const std::string& socket, std::mt19937_64& rng) {
  RoundResult out;
  const auto lines = bad_lines(rng);
  // Clients that never read: each sends far more requests than its queue holds.
  std::thread non_readers([&] {
    std::string burst;
    for (int i = 0; i < 20000; ++i)
      burst += R"({"class":"STATUS"})"
               "\n";
    for (int k = 0; k < kNonReaders; ++k) {
      const int fd = magrig::testing::connect_unix(socket);
      if (fd < 0) continue;
      magrig::testing::send_all(fd, burst);  // fails once the daemon drops us
      // Only now look: the daemon has hung up (EOF or reset), it did not keep 20 000 replies.
      EXPECT_LT(magrig::testing::drain(fd), 20000L * 200)
          << "a client that does not read was not dropped";
      ::close(fd);
    }
  });
  std::vector<int> fds;
  for (int k = 0; k < kClients; ++k) fds.push_back(magrig::testing::connect_unix(socket));
  std::vector<std::string> rest(kClients);
  std::vector<size_t> expected(kClients, 0);
  for (int k = 0; k < kClients; ++k) {
    EXPECT_GE(fds[k], 0);
    EXPECT_EQ(magrig::testing::read_lines(fds[k], 1, std::chrono::seconds(20), &rest[k]).size(),
              1u);
  }
  for (int i = 0; i < kLines; ++i) {
    const int k = i % kClients;
    EXPECT_TRUE(magrig::testing::send_all(fds[k], lines[i] + "\n"));
    ++expected[k];
  }
  for (int k = 0; k < kClients; ++k) {
    for (const auto& r :
         magrig::testing::read_lines(fds[k], expected[k], std::chrono::seconds(30), &rest[k])) {
      ++out.replies;
      const json j = json::parse(r, nullptr, false);
      if (j.is_object() && j.value("class", "") == "ERROR" && j.contains("code")) {
        ++out.errors_with_code;
        out.codes.insert(j["code"].get<std::string>());
      } else {
        ADD_FAILURE() << "not an ERROR with a code: " << r;
      }
    }
    ::close(fds[k]);
  }
  // Oversized: ERROR too_long, then the daemon hangs up.
  for (int k = 0; k < kOversized; ++k) {
    const int fd = magrig::testing::connect_unix(socket);
    std::string r;
    magrig::testing::read_lines(fd, 1, std::chrono::seconds(10), &r);
    magrig::testing::send_all(fd, std::string(70000, '{'));
    for (const auto& l : magrig::testing::read_lines(fd, 1, std::chrono::seconds(10), &r))
      out.too_long += l.find("\"code\":\"too_long\"") != std::string::npos;
    ::close(fd);
  }
  non_readers.join();
  return out;
}

}  // namespace

TEST(Torture, BadLinesManyClientsAndNonReadersEveryErrorCodedMemoryBounded) {
  TempDir dir;
  SimProcess sim;
  // Under AddressSanitizer, freed memory is held in a quarantine (256 MiB by default) that would
  // read as growth; a small one keeps the RSS comparison about magrigd's own memory.
  const char* asan = std::getenv("ASAN_OPTIONS");
  const std::string asan_options =
      std::string(asan ? asan : "") + ":quarantine_size_mb=4:thread_local_quarantine_size_kb=64";
  ::setenv("ASAN_OPTIONS", asan_options.c_str(), 1);
  nlohmann::json config = magrig::testing::sim_daemon_config(sim, dir.path);
  config["api"]["client_stall_ms"] = 500;  // non-readers: not read from, then dropped
  DaemonProcess d(config, dir.path);
  // A well-behaved client polls throughout and must always be answered.
  std::atomic<bool> done{false};
  std::atomic<int> probes{0}, unanswered{0};
  std::thread probe([&] {
    magrig::cli::ApiClient c;
    if (c.connect(d.socket(), std::chrono::seconds(10))) {
      ++unanswered;
      return;
    }
    while (!done) {
      std::string io;
      if (c.request({{"class", "STATUS"}}, std::chrono::seconds(10), &io).value("class", "") ==
          "STATUS")
        ++probes;
      else
        ++unanswered;
    }
  });
  std::mt19937_64 rng(2026);
  std::vector<long> rss;
  for (int round = 0; round < 3; ++round) {
    const auto r = torture_round(d.socket(), rng);
    EXPECT_EQ(r.replies, kLines) << "round " << round;
    EXPECT_EQ(r.errors_with_code, kLines) << "round " << round;
    EXPECT_EQ(r.too_long, kOversized) << "round " << round;
    EXPECT_EQ(r.codes, (std::set<std::string>{"bad_json", "bad_request", "unknown_command",
                                              "invalid_spec", "not_found"}));
    rss.push_back(proc_status_kib(d.pid(), "VmRSS"));
  }
  done = true;
  probe.join();
  EXPECT_GT(probes.load(), 0);
  EXPECT_EQ(unanswered.load(), 0);
  // Nothing bad was submitted; the dropped clients were logged.
  magrig::cli::ApiClient c;
  ASSERT_FALSE(c.connect(d.socket(), std::chrono::seconds(10)));
  std::string io;
  EXPECT_EQ(c.request({{"class", "JOBS"}}, std::chrono::seconds(10), &io)["jobs"].size(), 0u);
  EXPECT_NE(d.log().find("dropped"), std::string::npos);
  // Bounded: after the first round has warmed allocators and caches, further rounds of the same
  // load add (almost) nothing.
  std::cout << "torture: daemon RSS after each round (KiB): " << rss[0] << " " << rss[1] << " "
            << rss[2] << "; " << probes.load() << " probe STATUS answered\n";
  EXPECT_LT(rss[2] - rss[0], 16 * 1024) << "RSS grew from " << rss[0] << " to " << rss[2] << " KiB";
}
