// The fleet's PostgreSQL against a real server (tests/postgres_server.hpp): the schema, a job
// stored once however often delivered, and the replicator through a server stopped mid-transfer,
// a password changed and a password file others can read. In-process: a real store, a real
// Replicator, the server as a process of its own.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <random>
#include <thread>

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
  o.pg = {pg.conninfo(), password_file, "test " + rig, false, 5, 30};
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
      auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60});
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
  auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60});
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
  auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60});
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
      {pg.conninfo("fleet_reader"), reader_pw, "qa", /*read_only=*/true, 10, 60});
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
