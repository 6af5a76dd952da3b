// magrigctl against a server that is not magrigd, or a broken one: a fake server on a Unix socket
// sends arrays, numbers, wrong types, a foreign protocol, floods of events and endless lines. The
// real binary runs as a process, because what is checked is what only a process shows: its exit
// status (4, the documented unusable-daemon error, never a signal) and its peak memory (from
// wait4: an upper bound, since the forked child's pages before exec count as well).
#include <fcntl.h>
#include <gtest/gtest.h>
#include <malloc.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "raw_client.hpp"

namespace fs = std::filesystem;

namespace {

const std::string kHello = R"({"class":"HELLO","release":"0.1.0","proto_major":2,"proto_minor":0})"
                           "\n";

// Writes to the connection until the peer goes away (or the script returns false).
using Script = std::function<bool(const std::function<bool(const std::string&)>& send)>;

class FakeServer {
 public:
  FakeServer(const fs::path& path, Script script) : path_(path) {
    listener_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strncpy(a.sun_path, path.c_str(), sizeof a.sun_path - 1);
    if (::bind(listener_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::listen(listener_, 4) != 0)
      throw std::runtime_error("fake server: cannot listen on " + path.string());
    thread_ = std::thread([this, script] {
      const int fd = ::accept4(listener_, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd < 0) return;
      auto send = [fd](const std::string& bytes) { return magrig::testing::send_all(fd, bytes); };
      script(send);
      ::shutdown(fd, SHUT_WR);
      char b[4096];
      while (::read(fd, b, sizeof b) > 0) {  // until magrigctl has gone
      }
      ::close(fd);
    });
  }
  ~FakeServer() {
    ::shutdown(listener_, SHUT_RDWR);
    thread_.join();
    ::close(listener_);
  }

 private:
  fs::path path_;
  int listener_ = -1;
  std::thread thread_;
};

struct CtlRun {
  int exit_status = -1;  // -1: killed by a signal
  int signal = 0;
  long max_rss_kB = 0;
  std::string err;
};

class HostileServer : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("magrig-hs-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // magrigctl ARGS against a fake server running the script; stdout is discarded.
  CtlRun run(const std::vector<std::string>& args, const Script& script) {
    const fs::path socket = dir_ / "s.sock";
    fs::remove(socket);
    FakeServer server(socket, script);
    std::vector<std::string> argv{std::string(MAGRIG_BIN_DIR) + "/magrigctl", "--socket",
                                  socket.string()};
    argv.insert(argv.end(), args.begin(), args.end());
    const fs::path err_file = dir_ / "err";
    // Freed memory is not held back for use-after-free checks: the peak is the program's. (Set
    // here, before the fork: only the child reads it, at its start.)
    const std::string asan = std::getenv("ASAN_OPTIONS") ? std::getenv("ASAN_OPTIONS") : "";
    if (asan.find("quarantine_size_mb=0") == std::string::npos)
      ::setenv("ASAN_OPTIONS",
               (asan + ":quarantine_size_mb=0:thread_local_quarantine_size_kb=0").c_str(), 1);
    std::fflush(stdout);  // else our buffered lines could be written twice
    ::malloc_trim(0);     // the forked child's pages before exec count in its peak: few
    const pid_t pid = ::fork();
    if (pid == 0) {
      std::vector<char*> c;
      for (auto& s : argv) c.push_back(s.data());
      c.push_back(nullptr);
      const int null_fd = ::open("/dev/null", O_WRONLY);
      const int err_fd = ::open(err_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      ::dup2(null_fd, 1);
      ::dup2(err_fd, 2);
      ::execv(c[0], c.data());
      ::_exit(127);
    }
    int status = 0;
    rusage usage{};
    ::wait4(pid, &status, 0, &usage);
    CtlRun r;
    if (WIFEXITED(status)) r.exit_status = WEXITSTATUS(status);
    if (WIFSIGNALED(status)) r.signal = WTERMSIG(status);
    r.max_rss_kB = usage.ru_maxrss;
    std::printf("magrigctl %s: exit %d, peak %.1f MiB\n", args.empty() ? "" : args[0].c_str(),
                r.exit_status, usage.ru_maxrss / 1024.0);
    std::ifstream in(err_file);
    std::stringstream ss;
    ss << in.rdbuf();
    r.err = ss.str();
    return r;
  }

  // The server sends these lines, then closes its side.
  CtlRun run_lines(const std::vector<std::string>& args, const std::vector<std::string>& lines) {
    return run(args, [lines](const auto& send) {
      for (const auto& l : lines)
        if (!send(l + "\n")) return false;
      return true;
    });
  }

  fs::path dir_;
};

// The product's limit is 100 MB. Under AddressSanitizer every allocation carries redzones and
// shadow, and its baseline alone is about 74 MiB (measured in CI's instrumented build, with the
// quarantine off for the child: 74–130 MiB): there the limit is twice that.
#if defined(__SANITIZE_ADDRESS__)
constexpr long kMemoryLimit_kB = 200 * 1024;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr long kMemoryLimit_kB = 200 * 1024;
#else
constexpr long kMemoryLimit_kB = 100 * 1024;
#endif
#else
constexpr long kMemoryLimit_kB = 100 * 1024;
#endif

TEST_F(HostileServer, AHelloThatIsNotAnObjectIsAnUnusableDaemon) {
  // The magrigctl before this change died of SIGABRT (exit 134) on both.
  for (const std::string hello : {"[1,2,3]", "42", "\"HELLO\"", "null", "{\"class\":7}",
                                  "{\"no\":\"class\"}", "not json at all", "{\"class\":\"JOB\"}"}) {
    const CtlRun r = run_lines({"status"}, {hello});
    EXPECT_EQ(r.exit_status, 4) << hello << " → signal " << r.signal << "; " << r.err;
    EXPECT_NE(r.err.find("no HELLO"), std::string::npos) << hello << ": " << r.err;
  }
}

TEST_F(HostileServer, AnotherProtocolMajorIsRefusedByName) {
  for (const std::string major : {"99", "0", "1", "\"2\"", "1.5"}) {  // 1: before the one attitude
    const CtlRun r = run_lines({"status"}, {R"({"class":"HELLO","release":"9.0.0","proto_major":)" +
                                                major + R"(,"proto_minor":0})",
                                            R"({"class":"STATUS","id":1,"state":"idle"})"});
    EXPECT_EQ(r.exit_status, 4) << major << ": " << r.err;
    EXPECT_NE(r.err.find("proto_major"), std::string::npos) << major << ": " << r.err;
  }
  // Ours is accepted: the check is not one that refuses everything.
  const CtlRun ok = run_lines({"status"}, {kHello, R"({"class":"STATUS","id":1,"state":"idle"})"});
  EXPECT_EQ(ok.exit_status, 0) << ok.err;
}

TEST_F(HostileServer, RepliesOfTheWrongShapeAreAnUnusableDaemonNeverACrash) {
  struct Case {
    std::vector<std::string> args;
    std::string reply;
  };
  const std::vector<Case> cases{
      {{"job", "1"}, "[1,2,3]"},
      {{"job", "1"}, "42"},
      {{"job", "1"}, R"({"class":"JOB","id":1,"job":1,"state":5,"spec":{}})"},
      {{"job", "1"}, R"({"class":"JOB","id":1,"job":1,"state":"done","spec":[],"poses":3})"},
      {{"job", "1"}, R"({"class":"JOB","id":1})"},
      {{"result", "1"},
       R"({"class":"JOB","id":1,"state":"done","result":{"sessions":)"
       R"({"with_iron":{"offset_nT":[1]}}}})"},
      {{"result", "1"},
       R"({"class":"JOB","id":1,"state":"done","result":{"comparison":)"
       R"({"rows":[{"attitude_deg":7}]}}})"},
      {{"result", "1"}, R"({"class":"JOB","id":1,"state":[],"result":{}})"},
      {{"jobs"}, R"({"class":"JOBS","id":1,"jobs":[{"job":1,"state":{}}]})"},
      {{"jobs"}, R"({"class":"JOBS","id":1,"jobs":"all"})"},
      {{"export", "1"}, R"({"class":"EXPORT","id":1,"csv":17})"},
      {{"export", "1", "--raw"}, R"({"class":"EXPORT","id":1,"csv":"a,b","more":"yes"})"},
      {{"export", "1", "--raw", "--json"}, R"({"class":"EXPORT","id":1,"readings":[1,2]})"},
      {{"submit", "--count", "18"}, R"({"class":"SUBMIT","id":1})"},
      {{"calibration", "1"}, R"({"class":"JOB","id":1,"state":"done","result":{"sessions":[]}})"},
      {{"report", "1"}, R"({"class":"REPORT","id":1,"html":["<p>"]})"},
      {{"job", "1"}, R"({"class":"ERROR","id":1,"code":[],"message":{}})"},
  };
  for (const auto& c : cases) {
    const CtlRun r = run_lines(c.args, {kHello, c.reply});
    EXPECT_EQ(r.exit_status, 4) << c.args[0] << " ← " << c.reply << ": signal " << r.signal << "; "
                                << r.err;
    EXPECT_EQ(r.err.rfind("magrigctl: ", 0), 0u) << c.reply << ": " << r.err;
  }
}

// A result of a job that did not end done — one session's fit kept, then a fault; or a state
// this magrigctl does not know — is printed, and exit 1 says why on stderr (fuzz_client_reply
// found exit 1 with nothing said, for a state "dgne").
TEST_F(HostileServer, AResultOfAJobNotDoneExitsOneSayingSo) {
  const std::string result =
      R"("result":{"sessions":{"without_iron":{"method":"ellipsoid","offset_nT":[1,2,3],)"
      R"("matrix":[[1,0,0],[0,1,0],[0,0,1]],"field_nT":48000,"field_convention":"det1",)"
      R"("residual_rms_nT":1,"noise_nT":1,"sd":{"available":true,"offset_nT":[0.5,0.5,0.5]},)"
      R"("warnings":[],"rejected":[]}}}})";
  for (const std::string state : {"failed", "dgne"}) {
    const std::string reply = R"({"class":"JOB","id":1,"job":1,"state":")" + state + "\"," + result;
    const CtlRun r = run_lines({"result", "1"}, {kHello, reply});
    EXPECT_EQ(r.exit_status, 1) << state << ": signal " << r.signal << "; " << r.err;
    EXPECT_NE(r.err.find("job 1 is " + state + ", not done"), std::string::npos) << r.err;
  }
  const CtlRun done = run_lines(
      {"result", "1"}, {kHello, R"({"class":"JOB","id":1,"job":1,"state":"done",)" + result});
  EXPECT_EQ(done.exit_status, 0) << done.err;
  EXPECT_EQ(done.err, "");
}

TEST_F(HostileServer, EventsWatchedAsTheyComeAreNotMistakenForAMalformedReply) {
  // `wait` on events of the right shape, then one of the wrong shape.
  const CtlRun done = run_lines(
      {"wait", "1"}, {kHello, R"({"class":"WATCH","id":1})",
                      R"({"class":"EVENT","event":"state","job":1,"state":"running","time":1})",
                      R"({"class":"EVENT","event":"state","job":1,"state":"done","time":2})"});
  EXPECT_EQ(done.exit_status, 0) << done.err;
  const CtlRun bad =
      run_lines({"watch", "1"}, {kHello, R"({"class":"WATCH","id":1})",
                                 R"({"class":"EVENT","event":"state","job":1,"pose":"three"})"});
  EXPECT_EQ(bad.exit_status, 4) << bad.err;
}

TEST_F(HostileServer, NumbersWhereWholeNumbersBelongAreAnUnusableDaemon) {
  // 70 nines parse as the double 1e70, whose conversion to an integer is undefined behaviour:
  // fuzz_client_reply found magrigctl doing it for an event's job (UBSan, CI). Fractions,
  // negative counts beyond long and huge values are refused where docs/api.md has integers.
  const std::string nines(70, '9');
  const std::vector<std::string> events{
      R"({"class":"EVENT","event":"state","job":)" + nines + R"(,"state":"running"})",
      R"({"class":"EVENT","event":"state","job":1,"state":"running","pose":1e300,"num_poses":18})",
      R"({"class":"EVENT","event":"pose","job":1,"pose":2.5,"samples":10,"rejected":0})",
      R"({"class":"EVENT","event":"state","job":1,"state":"running","elapsed_s":1,)"
      R"("poses_total":-)" +
          nines + "}",
  };
  for (const auto& e : events) {
    const CtlRun r = run_lines({"watch", "1"}, {kHello, R"({"class":"WATCH","id":1})", e});
    EXPECT_EQ(r.exit_status, 4) << e << ": signal " << r.signal << "; " << r.err;
    EXPECT_NE(r.err.find("whole number"), std::string::npos) << e << ": " << r.err;
  }
  // A raw export whose `next` is not a whole number.
  const CtlRun page = run_lines(
      {"export", "1", "--raw"},
      {kHello, R"({"class":"EXPORT","id":1,"csv":"session,phase\n","more":true,"next":1e200})"});
  EXPECT_EQ(page.exit_status, 4) << page.err;
  // Huge but meaningful doubles where doubles belong are printed, not refused.
  const CtlRun ok = run_lines(
      {"wait", "1"}, {kHello, R"({"class":"WATCH","id":1})",
                      R"({"class":"EVENT","event":"state","job":1,"state":"running",)"
                      R"("elapsed_s":1e300,"poses_total":18,"poses_done":3,"remaining_s":1e308})",
                      R"({"class":"EVENT","event":"state","job":1,"state":"done","time":2})"});
  EXPECT_EQ(ok.exit_status, 0) << ok.err;
}

TEST_F(HostileServer, AnEventFloodWithoutTheReplyEndsWithinTheMemoryLimit) {
  // The magrigctl before this change queued every event: 1.1 GB.
  const std::string event =
      R"({"class":"EVENT","event":"pose","job":1,"session":"with_iron","phase":"calibration",)"
      R"("pose":3,"total_nT":48012.5,"samples":20,"rejected":0,"field_nT":[1,2,3]})"
      "\n";
  std::string block;
  for (int i = 0; i < 1000; ++i) block += event;
  const CtlRun r = run({"job", "1"}, [&](const auto& send) {
    if (!send(kHello)) return false;
    for (int i = 0; i < 100000; ++i)  // 15 GB, if magrigctl read it all
      if (!send(block)) return false;
    return true;
  });
  EXPECT_EQ(r.exit_status, 4) << r.err;
  EXPECT_NE(r.err.find("events"), std::string::npos) << r.err;
  EXPECT_LT(r.max_rss_kB, kMemoryLimit_kB);
}

TEST_F(HostileServer, AnEndlessLineEndsAtTheLineLimitWithinTheMemoryLimit) {
  // The magrigctl before this change held the whole line: 520 MB for 100 MB.
  const std::string chunk(1 << 20, 'a');
  const CtlRun r = run({"job", "1"}, [&](const auto& send) {
    if (!send(kHello) || !send(R"({"class":"JOB","id":1,"x":")")) return false;
    for (int i = 0; i < 100000; ++i)
      if (!send(chunk)) return false;
    return true;
  });
  EXPECT_EQ(r.exit_status, 4) << r.err;
  EXPECT_NE(r.err.find("longer than 16 MiB"), std::string::npos) << r.err;
  EXPECT_LT(r.max_rss_kB, kMemoryLimit_kB);
}

TEST_F(HostileServer, LinesAtTheLimitsCostLessThanTheMemoryLimit) {
  // What a line may cost once parsed: just under the limit with the costliest nodes (object
  // members with distinct keys) and with the most nodes (an array of numbers) it is read and
  // printed; over it, or deeper than 64, refused before parsing. Each within the memory limit.
  auto object_of = [](long members) {
    std::string s = R"({"class":"JOB","id":1,"job":1,"state":"done","pad":{)";
    for (long i = 0; i < members; ++i) s += (i ? ",\"" : "\"") + std::to_string(i) + "\":0";
    return s + "}}";
  };
  auto array_of = [](long values) {
    std::string s = R"({"class":"JOB","id":1,"job":1,"state":"done","pad":[0)";
    for (long i = 1; i < values; ++i) s += ",0";
    return s + "]}";
  };
  // The lines are built by the server once magrigctl is connected, after the fork: the peak
  // is magrigctl's, not this process's.
  const std::vector<std::pair<std::function<std::string()>, bool>> lines{
      {[&] { return object_of(400000); }, true},
      {[&] { return object_of(480000); }, false},
      {[&] { return array_of(1200000); }, true},
      {[&] { return array_of(1400000); }, false}};
  for (const auto& [make, accepted] : lines) {
    const CtlRun r = run({"job", "1", "--json"}, [&, make = make](const auto& send) {
      return send(kHello) && send(make() + "\n");
    });
    EXPECT_EQ(r.exit_status, accepted ? 0 : 4) << r.err;
    if (!accepted) {
      EXPECT_NE(r.err.find("once parsed"), std::string::npos) << r.err;
    }
    EXPECT_LT(r.max_rss_kB, kMemoryLimit_kB);
  }
  const CtlRun deep = run_lines(
      {"job", "1", "--json"}, {kHello, R"({"class":"JOB","id":1,"x":)" + std::string(100000, '[') +
                                           std::string(100000, ']') + "}"});
  EXPECT_EQ(deep.exit_status, 4) << deep.err;
  EXPECT_NE(deep.err.find("nested deeper"), std::string::npos) << deep.err;
}

TEST_F(HostileServer, AFullPageOfReadingsAsMagrigdSendsItIsWithinEveryLimit) {
  // The largest reply magrigctl asks for: EXPORT raw as JSON, kMaxReadingsPerPage (20 000)
  // readings in docs/api.md's shape, written here with the widest numbers a reading has.
  std::string page = R"({"class":"EXPORT","id":1,"job":1,"raw":true,"total":20000,)"
                     R"("count":20000,"next":20000,"more":false,"readings":[)";
  for (int i = 0; i < 20000; ++i)
    page += std::string(i ? "," : "") +
            R"({"session":"without_iron","phase":"calibration","pose":)" +
            std::to_string(i / 20 + 1) +
            R"(,"t_s":1797000000.123456,"attitude_deg":[-359.99990000000003,-59.123400000000004,)"
            R"(59.987600000000002],"field_nT":[-48123.456000000006,21345.678999999998,)"
            R"(-39876.543000000005],"rejected":false})";
  page += "]}";
  const CtlRun r = run({"export", "1", "--raw", "--json"},
                       [&](const auto& send) { return send(kHello) && send(page + "\n"); });
  EXPECT_EQ(r.exit_status, 0) << page.size() << " bytes: " << r.err;
  EXPECT_LT(r.max_rss_kB, kMemoryLimit_kB);
}

}  // namespace

// A job of several sensors (issue 26): `calibration JOB --sensor ID` writes that sensor's fit,
// `result --sensor ID` prints it, and a sensor the job does not have is named with the ones it has.
TEST_F(HostileServer, SensorChoosesOneSensorsFitAndAnUnknownSensorIsNamedWithTheJobsOwn) {
  const auto fit = [](int offset) {
    const std::string o = std::to_string(offset);
    return R"({"method":"ellipsoid","offset_nT":[)" + o + "," + o + "," + o +
           R"(],"matrix":[[1,0,0],[0,1,0],[0,0,1]],"field_nT":48000,"field_convention":"det1",)"
           R"("residual_rms_nT":1,"noise_nT":1,"sd":{"available":true,"offset_nT":[0.5,0.5,0.5]},)"
           R"("warnings":[],"rejected":[]})";
  };
  const std::string job =
      R"({"class":"JOB","id":1,"job":1,"state":"done","result":{"sessions":{"without_iron":)" +
      fit(11) + R"(},"sensors":{"a":{"sessions":{"without_iron":)" + fit(11) +
      R"(}},"b":{"sessions":{"without_iron":)" + fit(22) + R"(}}}}})";
  const std::string out = (dir_ / "b.json").string();
  const CtlRun b = run_lines({"calibration", "1", "--sensor", "b", "-o", out}, {kHello, job});
  ASSERT_EQ(b.exit_status, 0) << b.err;
  std::ifstream in(out);
  const auto written = nlohmann::json::parse(in);
  EXPECT_EQ(written.dump().find("11"), std::string::npos) << "sensor a's fit: " << written.dump();
  EXPECT_NE(written.dump().find("22"), std::string::npos) << written.dump();
  EXPECT_EQ(run_lines({"result", "1", "--sensor", "a"}, {kHello, job}).exit_status, 0);
  const CtlRun unknown = run_lines({"result", "1", "--sensor", "c"}, {kHello, job});
  EXPECT_EQ(unknown.exit_status, 1);
  EXPECT_NE(unknown.err.find("job 1 has no sensor c (its sensors: a, b)"), std::string::npos)
      << unknown.err;
}
