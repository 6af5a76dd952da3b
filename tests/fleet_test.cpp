// The fleet's PostgreSQL against a real server (tests/postgres_server.hpp): the schema, a job
// stored once however often delivered, and the replicator through a server stopped mid-transfer,
// a password changed and a password file others can read. In-process: a real store, a real
// Replicator, the server as a process of its own.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>

#include <atomic>
#include <chrono>
#include <random>
#include <thread>

#include "config/daemon_config.hpp"
#include "daemon/replicator.hpp"
#include "daemon/store.hpp"
#include "fleet/queries.hpp"
#include "fleet/replicate.hpp"
#include "fleet/schema.hpp"
#include "fleet_jobs.hpp"
#include "postgres_server.hpp"

using namespace magrig;
using namespace magrig::daemon;
using magrig::testing::add_finished_job;
using magrig::testing::PostgresServer;
using magrig::testing::TempDir;
using magrig::testing::write_password_file;
using nlohmann::json;

namespace {

std::unique_ptr<Store> open_store(const std::string& path) {
  auto s = Store::open(path);
  EXPECT_TRUE(s) << s.error();
  return std::move(s.value());
}

// Every reading of the job on the server equal to the store's, field by field and in order.
void expect_readings_equal(Store& store, PostgresServer& pg, const std::string& rig, long job) {
  const auto mine = store.readings(job, 0, 1 << 30);
  auto c = pg.superuser();
  auto r = c->exec(
      "SELECT seq, sensor, session, phase, pose, t_s, x_nt, y_nt, z_nt, rejected FROM readings "
      "WHERE rig_id = $1 AND job_id = $2 ORDER BY seq",
      {rig, std::to_string(job)});
  ASSERT_TRUE(r) << r.error();
  ASSERT_EQ(r.value().rows(), static_cast<int>(mine.size())) << rig << " job " << job;
  for (int i = 0; i < r.value().rows(); ++i) {
    const auto& m = mine[i];
    SCOPED_TRACE(rig + " job " + std::to_string(job) + " reading " + std::to_string(i));
    EXPECT_EQ(std::stol(r.value().text(i, 0)), m.rowid);
    EXPECT_EQ(r.value().text(i, 1), m.sensor);
    EXPECT_EQ(r.value().text(i, 2), m.session);
    EXPECT_EQ(r.value().text(i, 3), protocol::to_string(m.phase));
    EXPECT_EQ(std::stoi(r.value().text(i, 4)), m.pose + 1);
    EXPECT_EQ(std::stod(r.value().text(i, 5)), m.t);  // exactly: 17 digits each way
    for (int k = 0; k < 3; ++k) EXPECT_EQ(std::stod(r.value().text(i, 6 + k)), m.field_nT[k]);
    EXPECT_EQ(r.value().text(i, 9) == "t", m.rejected);
  }
}

// Waits (bounded) until `done` holds, looking every 20 ms.
template <typename F>
bool eventually(F done, double timeout_s = 60) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return done();
}

ReplicatorOptions options(const PostgresServer& pg, const std::string& password_file,
                          const std::string& rig) {
  ReplicatorOptions o;
  o.pg = {pg.conninfo(), password_file, "test " + rig, false, 5, 30, {}};
  o.rig_id = rig;
  o.retry_initial_s = 0.05;
  o.retry_max_s = 0.4;
  o.idle_poll_s = 0.05;
  return o;
}

}  // namespace

// Three rigs starting at once migrate once; a database of a newer schema is refused by name and
// left as it is.
TEST(FleetSchema, MigratedOnceByThreeAtOnceAndANewerOneRefusedUntouched) {
  PostgresServer pg;
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  std::atomic<int> ok{0};
  std::vector<std::thread> rigs;
  for (int i = 0; i < 3; ++i)
    rigs.emplace_back([&] {
      auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60, {}});
      ASSERT_TRUE(c) << c.error();
      auto v = fleet::migrate(*c.value());
      ASSERT_TRUE(v) << v.error();
      EXPECT_EQ(v.value(), fleet::kFleetSchemaVersion);
      ++ok;
    });
  for (auto& t : rigs) t.join();
  EXPECT_EQ(ok, 3);
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM magrig_schema"), "1");
  for (const char* view : {"fleet_jobs", "fleet_calibrations", "fleet_table5"})
    EXPECT_EQ(pg.scalar(std::string("SELECT count(*) FROM ") + view), "0") << view;

  pg.sql("INSERT INTO magrig_schema(version) VALUES (7); CREATE TABLE later_table(x int);");
  auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60, {}});
  ASSERT_TRUE(c);
  auto v = fleet::migrate(*c.value());
  ASSERT_FALSE(v);
  EXPECT_NE(v.error().find("schema 7, newer than this magrig knows (1)"), std::string::npos)
      << v.error();
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM magrig_schema"), "2");
  EXPECT_EQ(pg.scalar("SELECT to_regclass('later_table') IS NOT NULL"), "t");
}

// A job delivered twice (a rig killed between the server's commit and its own note) is one row,
// its readings once each, equal to the store's; the calibration and Table 5 read back through
// the views; the read-only role reads and cannot write.
TEST(FleetReplicate, AJobDeliveredTwiceIsStoredOnceEqualToTheStore) {
  PostgresServer pg;
  TempDir dir;
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(5);
  const long id = add_finished_job(*store, rng, 18, 20, JobState::done, "HMR-0042");
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60, {}});
  ASSERT_TRUE(c) << c.error();
  ASSERT_TRUE(fleet::migrate(*c.value()));

  // As the replicator builds it, through its own path (one delivery), then once more by hand.
  Replicator r(*store, options(pg, pw, "rig-a"));
  r.start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; })) << r.status().dump();
  r.stop();
  EXPECT_EQ(pg.scalar("SELECT deliveries FROM jobs WHERE rig_id = 'rig-a'"), "1");
  ASSERT_TRUE(store->set_state(id, JobState::done, ""));  // final again: back in the outbox
  EXPECT_EQ(store->outbox_stats().pending, 1);
  Replicator again(*store, options(pg, pw, "rig-a"));
  again.start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; }));
  again.stop();
  EXPECT_EQ(again.status()["redelivered"], 1);

  EXPECT_EQ(pg.scalar("SELECT count(*) FROM jobs"), "1");
  EXPECT_EQ(pg.scalar("SELECT deliveries FROM jobs WHERE rig_id = 'rig-a' AND job_id = " +
                      std::to_string(id)),
            "2");
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM poses"), "18");
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM readings"), std::to_string(18 * 20));
  expect_readings_equal(*store, pg, "rig-a", id);
  EXPECT_EQ(pg.scalar("SELECT offset_y_nt || ' ' || offset_sd_z_nt || ' ' || serial FROM "
                      "fleet_calibrations"),
            "-821 2 HMR-0042");
  EXPECT_EQ(pg.scalar("SELECT row->>'without_iron_corrected_nT' FROM fleet_table5"), "46521.5");

  const auto reader_pw = write_password_file(dir.path + "/reader", PostgresServer::kReaderPassword);
  auto reader = fleet::PgConnection::open(
      {pg.conninfo("fleet_reader"), reader_pw, "qa", /*read_only=*/true, 10, 60, {}});
  ASSERT_TRUE(reader) << reader.error();
  auto rows = fleet::fleet_sensor(*reader.value(), "HMR-0042");
  ASSERT_TRUE(rows) << rows.error();
  ASSERT_EQ(rows.value().size(), 1u) << rows.value().dump();
  EXPECT_EQ(rows.value()[0]["rig"], "rig-a");
  EXPECT_EQ(rows.value()[0]["sessions"]["without_iron"]["offset_sd_nT"][2], 2.0);
  EXPECT_EQ(rows.value()[0]["table5"].size(), 1u);
  auto write = reader.value()->exec("DELETE FROM jobs");
  ASSERT_FALSE(write);
  EXPECT_NE(write.error().find("read-only"), std::string::npos) << write.error();
}

// The server stopped in the middle of a backlog of 40 jobs, and started again: the rig stores
// every job meanwhile (nothing waits for the server), STATUS shows the backlog and the reason,
// and afterwards every job is on the server exactly once with every reading equal.
TEST(FleetReplicate, ServerStoppedMidTransferThenEveryJobOnceAndNothingBlocked) {
  PostgresServer pg;
  TempDir dir;
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(6);
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  std::vector<long> ids;
  for (int i = 0; i < 40; ++i)
    ids.push_back(add_finished_job(*store, rng, 18, 200, JobState::done));
  Replicator r(*store, options(pg, pw, "rig-b"));
  r.start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending < 35; }));
  pg.stop("immediate");  // mid-transfer: whatever transaction was open is gone
  ASSERT_TRUE(eventually([&] { return r.status().contains("last_error"); }));
  // Jobs go on while the server is away, each stored at once.
  for (int i = 0; i < 10; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    ids.push_back(add_finished_job(*store, rng, 18, 20, i % 3 ? JobState::done : JobState::failed));
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
  }
  const json down = r.status();
  EXPECT_GE(down["backlog"].get<long>(), 10) << down.dump();
  EXPECT_TRUE(down.contains("oldest")) << down.dump();
  EXPECT_NE(down["last_error"].get<std::string>().find("PostgreSQL"), std::string::npos)
      << down.dump();
  pg.start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; }, 120))
      << r.status().dump();
  r.stop();
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM jobs WHERE rig_id = 'rig-b'"),
            std::to_string(ids.size()));
  EXPECT_EQ(pg.scalar("SELECT count(DISTINCT job_id) FROM jobs"), std::to_string(ids.size()));
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM jobs WHERE state = 'failed'"), "4");
  for (long id : ids) expect_readings_equal(*store, pg, "rig-b", id);
}

// A password changed on the server: delivery fails, saying so (and never the password), the rig
// goes on; the file rewritten with the new password, delivery resumes without a restart.
TEST(FleetReplicate, APasswordChangedIsSaidAndANewFileResumesDelivery) {
  PostgresServer pg;
  TempDir dir;
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(7);
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  pg.sql("ALTER ROLE magrig PASSWORD 'changed-by-the-dba';");
  const long id = add_finished_job(*store, rng, 9, 10, JobState::done);
  Replicator r(*store, options(pg, pw, "rig-c"));
  r.start();
  ASSERT_TRUE(eventually([&] { return r.status().contains("last_error"); })) << r.status().dump();
  const json failing = r.status();
  EXPECT_NE(failing["last_error"].get<std::string>().find("password authentication failed"),
            std::string::npos)
      << failing.dump();
  EXPECT_EQ(failing["backlog"], 1);
  EXPECT_EQ(failing.dump().find(PostgresServer::kRigPassword), std::string::npos);
  EXPECT_EQ(failing.dump().find("changed-by-the-dba"), std::string::npos);
  write_password_file(pw, "changed-by-the-dba");
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; })) << r.status().dump();
  r.stop();
  expect_readings_equal(*store, pg, "rig-c", id);
}

// A password file others may read is refused, naming the file and its mode; a conninfo holding
// a password is refused by the configuration's check.
TEST(FleetReplicate, APasswordFileOthersCanReadIsRefusedNamingItsMode) {
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", "secret-text", 0644);
  auto p = fleet::read_password_file(pw);
  ASSERT_FALSE(p);
  EXPECT_NE(p.error().find(pw + " has mode 0644"), std::string::npos) << p.error();
  EXPECT_EQ(p.error().find("secret-text"), std::string::npos);
  auto why = fleet::check_conninfo("host=/tmp dbname=fleet password=oops");
  ASSERT_TRUE(why);
  EXPECT_NE(why->find("password_file"), std::string::npos) << *why;
  EXPECT_TRUE(fleet::check_conninfo("host=db.lab sslmode=verify-full sslrootcert=/etc/ca.pem") ==
              std::nullopt);
  EXPECT_TRUE(fleet::check_conninfo("host=/tmp dbname='unclosed"));
}

// Two stores under one rig.id (two rigs configured alike, a rig rebuilt on a fresh store): the
// first keeps it; the second is refused, naming the first store, and delivers nothing — neither's
// job 1 replaces the other's.
TEST(FleetReplicate, ASecondStoreUnderOneRigIdIsRefusedNamingTheFirst) {
  PostgresServer pg;
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  auto first = open_store(dir.path + "/first.db");
  auto second = open_store(dir.path + "/second.db");
  ASSERT_NE(first->identity(), second->identity());
  ASSERT_EQ(first->identity().size(), 32u);
  std::mt19937_64 rng(8);
  add_finished_job(*first, rng, 9, 4, JobState::done, "FIRST");
  add_finished_job(*second, rng, 9, 4, JobState::done, "SECOND");
  Replicator a(*first, options(pg, pw, "rig-x"));
  a.start();
  ASSERT_TRUE(eventually([&] { return first->outbox_stats().pending == 0; })) << a.status().dump();
  Replicator b(*second, options(pg, pw, "rig-x"));
  b.start();
  ASSERT_TRUE(eventually([&] { return b.status().contains("last_error"); })) << b.status().dump();
  const std::string why = b.status()["last_error"];
  EXPECT_NE(why.find("rig.id rig-x is already the store " + first->identity()), std::string::npos)
      << why;
  EXPECT_NE(why.find("give this rig a rig.id of its own"), std::string::npos) << why;
  EXPECT_EQ(b.status()["backlog"], 1);
  b.stop();
  EXPECT_EQ(pg.scalar("SELECT serial FROM calibrations WHERE rig_id = 'rig-x'"), "FIRST");
  // Reopened, a store is the same store: its rig id still its own.
  a.stop();
  first.reset();
  first = open_store(dir.path + "/first.db");
  add_finished_job(*first, rng, 9, 4, JobState::done, "FIRST");
  Replicator again(*first, options(pg, pw, "rig-x"));
  again.start();
  ASSERT_TRUE(eventually([&] { return first->outbox_stats().pending == 0; }))
      << again.status().dump();
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM jobs WHERE rig_id = 'rig-x'"), "2");
}

// The configuration's side: replication needs a rig.id, of the characters it may have; a
// conninfo with a password is refused before anything connects; metrics go to a .prom file.
TEST(FleetConfig, RigIdConninfoAndMetricsAreCheckedNamingTheKey) {
  auto parse = [](json extra) {
    json c{{"api", {{"unix_socket", "/tmp/x.sock"}}},
           {"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 4001}}}};
    c.update(extra);
    auto r = config::parse_daemon_config(c);
    return r ? std::string() : r.error();
  };
  const json pg{{"postgresql", {{"conninfo", "host=/tmp dbname=fleet"}}}};
  EXPECT_EQ(parse({{"replication", pg}, {"rig", {{"id", "rig-3"}}}}), "");
  EXPECT_NE(parse({{"replication", pg}}).find("rig.id: needed with replication"),
            std::string::npos);
  EXPECT_NE(parse({{"replication", pg}, {"rig", {{"id", "rig 3/../x"}}}}).find("rig.id: \"rig 3"),
            std::string::npos);
  EXPECT_NE(parse({{"replication", {{"postgresql", {{"conninfo", "host=db password=x"}}}}},
                   {"rig", {{"id", "r"}}}})
                .find("replication.postgresql.conninfo: holds a password"),
            std::string::npos);
  EXPECT_NE(parse({{"replication", {{"postgresql", {{"conninfo", "host=db"}, {"user", "x"}}}}},
                   {"rig", {{"id", "r"}}}})
                .find("user"),
            std::string::npos);
  EXPECT_NE(parse({{"replication", {{"retry_initial_s", 10}, {"retry_max_s", 1}}}})
                .find("replication.retry_max_s: below retry_initial_s"),
            std::string::npos);
  EXPECT_EQ(parse({{"metrics", {{"textfile", "/var/lib/prometheus/node-exporter/m.prom"}}}}), "");
  EXPECT_NE(parse({{"metrics", {{"textfile", "/tmp/metrics.txt"}}}}).find("metrics.textfile"),
            std::string::npos);
}

// TLS through libpq's own settings: with sslmode=verify-full and the server's CA the job is
// delivered over an encrypted connection (the server says so); with another CA the connection
// is refused, libpq's reason in STATUS, nothing delivered and the rig unaffected.
TEST(FleetReplicate, TlsWithTheServersCaDeliversAndAnotherCaIsRefused) {
  PostgresServer pg;
  pg.enable_tls();
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  {  // a CA that did not sign the server's certificate
    int rc = -1;
    const std::string out = magrig::testing::run_command(
        "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=localhost -keyout " +
            dir.path + "/other.key -out " + dir.path + "/other.crt 2>&1",
        &rc);
    ASSERT_EQ(rc, 0) << out;
  }
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(9);
  const long id = add_finished_job(*store, rng, 9, 10, JobState::done);
  ReplicatorOptions wrong = options(pg, pw, "rig-t");
  wrong.pg.conninfo = pg.tls_conninfo(dir.path + "/other.crt");
  Replicator refused(*store, wrong);
  refused.start();
  ASSERT_TRUE(eventually([&] { return refused.status().contains("last_error"); }))
      << refused.status().dump();
  const std::string why = refused.status()["last_error"];
  EXPECT_NE(why.find("certificate verify failed"), std::string::npos) << why;
  EXPECT_EQ(refused.status()["backlog"], 1);
  refused.stop();

  ReplicatorOptions right = options(pg, pw, "rig-t");
  right.pg.conninfo = pg.tls_conninfo(pg.tls_ca());
  Replicator r(*store, right);
  r.start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; })) << r.status().dump();
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM readings WHERE rig_id = 'rig-t'"), "90");
  // While connected (the idle replicator keeps its connection), the server reports it TLS.
  EXPECT_EQ(pg.scalar("SELECT bool_and(s.ssl) FROM pg_stat_ssl s JOIN pg_stat_activity a "
                      "USING (pid) WHERE a.application_name = 'test rig-t'"),
            "t");
  r.stop();
  expect_readings_equal(*store, pg, "rig-t", id);
}

// The backlog bounded: with the server away and 3 allowed, of 7 finished jobs the 4 oldest are
// set aside — named in STATUS, kept in the store, never dropped — and once the server is back
// they are taken up again as the backlog falls: all 7 on the server, once each.
TEST(FleetReplicate, ABacklogBeyondItsBoundSetsTheOldestAsideNamedAndDeliversThemLater) {
  PostgresServer pg;
  pg.stop();
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(10);
  std::vector<long> ids;
  for (int i = 0; i < 7; ++i) ids.push_back(add_finished_job(*store, rng, 9, 4, JobState::done));
  ReplicatorOptions o = options(pg, pw, "rig-s");
  o.max_backlog_jobs = 3;
  Replicator r(*store, o);
  r.start();
  ASSERT_TRUE(eventually([&] { return r.status().value("set_aside", 0) == 4; }))
      << r.status().dump();
  const json st = r.status();
  EXPECT_EQ(st["backlog"], 3);
  EXPECT_EQ(st["set_aside_jobs"], json(std::vector<long>(ids.begin(), ids.begin() + 4)));
  EXPECT_EQ(st["oldest"]["job"], ids[4]);
  pg.start();
  ASSERT_TRUE(eventually([&] {
    const auto s = store->outbox_stats();
    return s.pending == 0 && s.set_aside == 0;
  })) << r.status().dump();
  r.stop();
  EXPECT_EQ(pg.scalar("SELECT count(*) || ' ' || sum(deliveries) FROM jobs"), "7 7");
}

namespace {

// A TCP proxy to the server that can go silent: bytes stop flowing both ways, no FIN, no RST —
// a cable pulled, a switch lost, a VPN that dropped its tunnel.
class SilentNetwork {
 public:
  explicit SilentNetwork(int server_port) : server_port_(server_port) {
    listener_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t n = sizeof a;
    if (::bind(listener_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::listen(listener_, 16) != 0 ||
        ::getsockname(listener_, reinterpret_cast<sockaddr*>(&a), &n) != 0)
      throw std::runtime_error("proxy listen");
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] { run(); });
  }
  ~SilentNetwork() {
    stop_ = true;
    thread_.join();
    for (auto [c, s] : pairs_) ::close(c), ::close(s);
    ::close(listener_);
  }
  int port() const { return port_; }
  void go_silent() { silent_ = true; }
  // Back: what was silent stays dead (as after a real outage: those peers gave up), new
  // connections flow.
  void come_back() {
    dead_ = pairs_.size();
    silent_ = false;
  }

 private:
  void run() {
    while (!stop_) {
      std::vector<pollfd> fds{{listener_, POLLIN, 0}};
      const size_t live_from = dead_;
      for (size_t i = live_from; i < pairs_.size(); ++i) {
        fds.push_back({pairs_[i].first, static_cast<short>(silent_ ? 0 : POLLIN), 0});
        fds.push_back({pairs_[i].second, static_cast<short>(silent_ ? 0 : POLLIN), 0});
      }
      if (::poll(fds.data(), fds.size(), 20) <= 0) continue;
      if (fds[0].revents & POLLIN) {
        const int c = ::accept4(listener_, nullptr, nullptr, SOCK_CLOEXEC);
        const int s = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
        sockaddr_in a{};
        a.sin_family = AF_INET;
        a.sin_port = htons(static_cast<uint16_t>(server_port_));
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        if (c >= 0 && ::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0)
          pairs_.emplace_back(c, s);
        else
          ::close(c), ::close(s);
        continue;  // the vector changed: poll again
      }
      for (size_t k = 1; k < fds.size(); ++k) {
        if (!(fds[k].revents & (POLLIN | POLLHUP | POLLERR))) continue;
        const auto& p = pairs_[live_from + (k - 1) / 2];
        const int from = fds[k].fd, to = from == p.first ? p.second : p.first;
        char b[65536];
        const ssize_t n = ::read(from, b, sizeof b);
        if (n <= 0) {
          ::shutdown(to, SHUT_WR);
          continue;
        }
        for (ssize_t at = 0; at < n;) {
          const ssize_t w = ::send(to, b + at, static_cast<size_t>(n - at), MSG_NOSIGNAL);
          if (w <= 0) break;
          at += w;
        }
      }
    }
  }
  int server_port_, port_ = 0, listener_ = -1;
  std::thread thread_;
  std::atomic<bool> stop_{false}, silent_{false};
  std::atomic<size_t> dead_{0};
  std::vector<std::pair<int, int>> pairs_;  // client, server (the proxy's thread only)
};

}  // namespace

// The network goes silent in the middle of a backlog: the statement in flight is given up by
// libpq's keep-alives (set short here in the conninfo, as a site may), the rig goes on storing
// jobs, stop() returns at once even while a statement waits, and once the network is back every
// job is on the server once.
TEST(FleetReplicate, ANetworkThatGoesSilentMidTransferIsGivenUpAndDeliveryResumes) {
  PostgresServer pg;
  const int server_port = pg.enable_tls();  // TCP on localhost (TLS offered, not required here)
  SilentNetwork net(server_port);
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  auto store = open_store(dir.path + "/magrigd.db");
  std::mt19937_64 rng(11);
  std::vector<long> ids;
  for (int i = 0; i < 30; ++i)
    ids.push_back(add_finished_job(*store, rng, 18, 200, JobState::done));
  ReplicatorOptions o = options(pg, pw, "rig-n");
  o.pg.conninfo = "host=127.0.0.1 port=" + std::to_string(net.port()) +
                  " dbname=fleet user=magrig sslmode=disable keepalives_idle=1 "
                  "keepalives_interval=1 keepalives_count=2";
  o.pg.statement_timeout_s = 3;  // also tcp_user_timeout: unacknowledged data given up after it
  auto r = std::make_unique<Replicator>(*store, o);
  r->start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending < 26; }));
  net.go_silent();
  ASSERT_TRUE(eventually([&] { return r->status().contains("last_error"); }, 30))
      << r->status().dump();
  for (int i = 0; i < 5; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    ids.push_back(add_finished_job(*store, rng, 18, 20, JobState::done));
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
  }
  EXPECT_GT(r->status()["backlog"].get<long>(), 5) << r->status().dump();
  // Stopping while the network is silent (the next attempt's connect waits on it): prompt.
  const auto t0 = std::chrono::steady_clock::now();
  r->stop();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(2));
  net.come_back();
  r = std::make_unique<Replicator>(*store, o);
  r->start();
  ASSERT_TRUE(eventually([&] { return store->outbox_stats().pending == 0; }, 120))
      << r->status().dump();
  r->stop();
  EXPECT_EQ(pg.scalar("SELECT count(*) || ' ' || count(DISTINCT job_id) FROM jobs"),
            std::to_string(ids.size()) + " " + std::to_string(ids.size()));
  for (long id : ids) expect_readings_equal(*store, pg, "rig-n", id);
}
