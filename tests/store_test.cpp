// The store on its own: a store an older magrigd wrote is upgraded in place, and the job list
// comes from what is kept beside each job, not from its spec.
#include "daemon/store.hpp"

#include <gtest/gtest.h>
#include <sqlite3.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "daemon_process.hpp"

using namespace magrig;
using magrig::testing::TempDir;

namespace {
void exec(sqlite3* db, const std::string& sql) {
  char* err = nullptr;
  ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
}

// Every row a query returns, each as its columns' text joined by '|', straight from SQLite: what
// the file holds, independent of the Store's own reading of it.
std::vector<std::string> rows(const std::string& path, const std::string& sql) {
  std::vector<std::string> out;
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) return out;
  sqlite3_stmt* st = nullptr;
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &st, nullptr) == SQLITE_OK)
    while (sqlite3_step(st) == SQLITE_ROW) {
      std::string row;
      for (int c = 0; c < sqlite3_column_count(st); ++c) {
        const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(st, c));
        row += (c ? "|" : "") + std::string(text ? text : "NULL");
      }
      out.push_back(row);
    }
  else
    out.push_back(std::string("error: ") + sqlite3_errmsg(db));
  sqlite3_finalize(st);
  sqlite3_close(db);
  return out;
}

std::string file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}
}  // namespace

TEST(Store, AStoreOfTheFirstSchemaGetsItsScheduleNamesAndKeepsEverything) {
  TempDir dir;
  const std::string path = dir.path + "/old.db";
  {
    // The jobs table as the first magrigd created it: no schedule_name column.
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
    exec(db,
         "CREATE TABLE jobs(id INTEGER PRIMARY KEY AUTOINCREMENT, spec TEXT NOT NULL, state TEXT "
         "NOT NULL, reason TEXT NOT NULL DEFAULT '', created REAL NOT NULL, updated REAL NOT "
         "NULL, result TEXT NOT NULL DEFAULT '');"
         "INSERT INTO jobs(spec, state, reason, created, updated, result) VALUES"
         "('{\"schedule_name\":\"paper-18\",\"sessions\":[\"with_iron\"]}', 'done', '', 10, 20, "
         "'{\"x\":1}'),"
         "('{\"sessions\":[\"without_iron\"]}', 'failed', 'disk full', 30, 40, '');");
    sqlite3_close(db);
  }
  auto opened = daemon::Store::open(path);
  ASSERT_TRUE(opened) << opened.error();
  auto store = std::move(*opened);
  const auto jobs = store->jobs();
  ASSERT_EQ(jobs.size(), 2u);
  EXPECT_EQ(jobs[0].schedule_name, "paper-18");
  EXPECT_EQ(jobs[0].state, daemon::JobState::done);
  EXPECT_EQ(jobs[0].created, 10);
  EXPECT_EQ(jobs[1].schedule_name, "");  // a spec without one
  EXPECT_EQ(jobs[1].reason, "disk full");
  const auto first = store->job(1);
  ASSERT_TRUE(first);
  EXPECT_EQ(first->result, "{\"x\":1}");
  // New jobs keep their name; opening again does not upgrade twice.
  auto id = store->create_job("{\"schedule_name\":\"cube-24\"}", "cube-24");
  ASSERT_TRUE(id) << id.error();
  store.reset();
  auto again = daemon::Store::open(path);
  ASSERT_TRUE(again) << again.error();
  const auto after = (*again)->jobs();
  ASSERT_EQ(after.size(), 3u);
  EXPECT_EQ(after[2].schedule_name, "cube-24");
  EXPECT_EQ(after[2].state, daemon::JobState::queued);
}

TEST(Store, AStoreWithoutPoseFlagsGetsTheColumnAndKeepsEveryPoseAndReading) {
  TempDir dir;
  const std::string path = dir.path + "/before-flags.db";
  {
    // The schema as the last magrigd before pose flags created it, with one pose and its readings.
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
    exec(db,
         "CREATE TABLE jobs(id INTEGER PRIMARY KEY AUTOINCREMENT, spec TEXT NOT NULL, state TEXT "
         "NOT NULL, reason TEXT NOT NULL DEFAULT '', created REAL NOT NULL, updated REAL NOT "
         "NULL, result TEXT NOT NULL DEFAULT '', schedule_name TEXT NOT NULL DEFAULT '');"
         "CREATE TABLE poses(job INTEGER NOT NULL, session TEXT NOT NULL, phase TEXT NOT NULL, "
         "pose INTEGER NOT NULL, target_yaw REAL, target_pitch REAL, target_roll REAL, yaw REAL, "
         "pitch REAL, roll REAL, bx REAL, by REAL, bz REAL, spread REAL, n INTEGER, rejected "
         "INTEGER, t_start REAL, t_end REAL, PRIMARY KEY(job, session, phase, pose));"
         "CREATE TABLE samples(job INTEGER NOT NULL, session TEXT NOT NULL, phase TEXT NOT NULL, "
         "pose INTEGER NOT NULL, t REAL, bx REAL, by REAL, bz REAL, rejected INTEGER);"
         "INSERT INTO jobs(spec, state, created, updated, schedule_name) VALUES('{}', 'done', 1, "
         "2, 'x');"
         "INSERT INTO poses VALUES(1, 'without_iron', 'calibration', 0, 10, 20, 30, 10.001, "
         "19.999, 30, 21000, -3400, 41000, 1.25, 2, 0, 100, 101);"
         "INSERT INTO samples VALUES(1, 'without_iron', 'calibration', 0, 100.5, 21001, -3401, "
         "41001, 0), (1, 'without_iron', 'calibration', 0, 100.6, 20999, -3399, 40999, 0);");
    sqlite3_close(db);
  }
  auto opened = daemon::Store::open(path);
  ASSERT_TRUE(opened) << opened.error();
  auto& store = *opened;
  const auto poses = store->poses(1);
  ASSERT_EQ(poses.size(), 1u);
  EXPECT_EQ(poses[0].flags, "");
  EXPECT_EQ(poses[0].mean_nT, Vec3(21000, -3400, 41000));
  EXPECT_EQ(poses[0].spread_nT, 1.25);
  EXPECT_EQ(poses[0].t_end, 101);
  const auto samples = store->samples(1, "without_iron", protocol::Phase::calibration, 0);
  ASSERT_EQ(samples.size(), 2u);
  EXPECT_EQ(samples[1].field_nT, Vec3(20999, -3399, 40999));
  // A flagged pose stored now reads back flagged.
  daemon::PoseRecord flagged = poses[0];
  flagged.pose = 1;
  flagged.flags = "non_stationary";
  ASSERT_TRUE(store->add_pose(flagged, samples));
  EXPECT_EQ(store->poses(1).at(1).flags, "non_stationary");
}

// A pose of a phase this magrigd does not know (a newer magrig's, a row edited by hand): not
// served as if it were one it knows, the job says so by reason in JOB and JOBS alike, the row is
// left as it was, and the job's other poses and readings are served whole.
TEST(Store, APoseOfAnUnknownPhaseIsNamedNotServedAndKept) {
  TempDir dir;
  const std::string path = dir.path + "/phase.db";
  {
    auto store = daemon::Store::open(path);
    ASSERT_TRUE(store) << store.error();
    ASSERT_TRUE((*store)->create_job("{}", "x"));
    ASSERT_TRUE((*store)->set_state(1, daemon::JobState::done, ""));
    for (int k = 0; k < 3; ++k) {
      daemon::PoseRecord p;
      p.job = 1;
      p.session = "without_iron";
      p.phase = k < 2 ? protocol::Phase::calibration : protocol::Phase::validation;
      p.pose = k;
      p.mean_nT = Vec3(1000.0 * k, 2, 3);
      ASSERT_TRUE(
          (*store)->add_pose(p, {{100.0 + k, p.mean_nT, false}, {100.5 + k, p.mean_nT, false}}));
    }
    // A second job, all of whose poses this magrigd knows: JOBS marks the first alone.
    ASSERT_TRUE((*store)->create_job("{}", "y"));
    ASSERT_TRUE((*store)->set_state(2, daemon::JobState::done, ""));
    daemon::PoseRecord p;
    p.job = 2;
    p.session = "without_iron";
    p.phase = protocol::Phase::calibration;
    ASSERT_TRUE((*store)->add_pose(p, {{200.0, p.mean_nT, false}}));
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  exec(db,
       "UPDATE poses SET phase = 'verification' WHERE pose = 1;"
       "UPDATE samples SET phase = 'verification' WHERE pose = 1;");
  sqlite3_close(db);

  auto store = daemon::Store::open(path);
  ASSERT_TRUE(store) << store.error();
  const auto job = (*store)->job(1);
  ASSERT_TRUE(job);
  EXPECT_EQ(job->state, daemon::JobState::failed);
  EXPECT_NE(job->reason.find("without_iron 'verification' pose 2"), std::string::npos)
      << job->reason;
  EXPECT_NE(job->reason.find("does not know"), std::string::npos) << job->reason;
  // JOBS says what JOB says (it once listed the job as done).
  const auto list = (*store)->jobs();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].state, daemon::JobState::failed);
  EXPECT_EQ(list[0].reason, job->reason);
  EXPECT_EQ(list[1].state, daemon::JobState::done);
  EXPECT_EQ(list[1].reason, "");
  EXPECT_EQ((*store)->job(2)->state, daemon::JobState::done);
  const auto poses = (*store)->poses(1);
  ASSERT_EQ(poses.size(), 2u);
  EXPECT_EQ(poses[0].pose, 0);
  EXPECT_EQ(poses[0].phase, protocol::Phase::calibration);
  EXPECT_EQ(poses[1].pose, 2);
  EXPECT_EQ(poses[1].phase, protocol::Phase::validation);
  // A page of readings is full with the known ones (the cursor skips the row, not the page).
  const auto page = (*store)->readings(1, 0, 3);
  ASSERT_EQ(page.size(), 3u);
  for (const auto& r : page) EXPECT_NE(r.pose, 1);
  EXPECT_EQ(page.back().pose, 2);
  // Nothing was removed: the rows are where they were.
  EXPECT_EQ((*store)->count_samples(1), 6);
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM poses WHERE phase = 'verification'", -1,
                               &st, nullptr),
            SQLITE_OK);
  ASSERT_EQ(sqlite3_step(st), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int(st, 0), 1);
  sqlite3_finalize(st);
  sqlite3_close(db);
}

TEST(Store, TheJobListDoesNotReadSpecs) {
  // A name kept beside the job is what JOBS shows, whatever the spec says: the list never
  // parses the (possibly huge) specs.
  TempDir dir;
  auto store = daemon::Store::open(dir.path + "/s.db");
  ASSERT_TRUE(store) << store.error();
  ASSERT_TRUE((*store)->create_job("not json at all", "kept-name"));
  const auto jobs = (*store)->jobs();
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(jobs[0].schedule_name, "kept-name");
}

// docs/store.md names every column of every table a store has, in that table's section.
TEST(Store, TheDocumentedSchemaIsTheStoresSchema) {
  TempDir dir;
  const std::string path = dir.path + "/store.db";
  ASSERT_TRUE(daemon::Store::open(path).ok());
  std::ifstream in(std::string(MAGRIG_SOURCE_DIR) + "/docs/store.md");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string doc = ss.str();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  sqlite3_stmt* tables = nullptr;
  sqlite3_prepare_v2(db,
                     "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE "
                     "'sqlite_%'",
                     -1, &tables, nullptr);
  int checked = 0;
  while (sqlite3_step(tables) == SQLITE_ROW) {
    const std::string table = reinterpret_cast<const char*>(sqlite3_column_text(tables, 0));
    const auto at = doc.find("## `" + table + "`");
    ASSERT_NE(at, std::string::npos) << "table " << table << " undocumented";
    const std::string section = doc.substr(at, doc.find("\n## ", at + 1) - at);
    sqlite3_stmt* cols = nullptr;
    sqlite3_prepare_v2(db, ("PRAGMA table_info(" + table + ")").c_str(), -1, &cols, nullptr);
    while (sqlite3_step(cols) == SQLITE_ROW) {
      const std::string column = reinterpret_cast<const char*>(sqlite3_column_text(cols, 1));
      EXPECT_NE(section.find("`" + column + "`"), std::string::npos)
          << table << "." << column << " undocumented in docs/store.md";
      ++checked;
    }
    sqlite3_finalize(cols);
  }
  sqlite3_finalize(tables);
  sqlite3_close(db);
  EXPECT_GE(checked, 30);
}

namespace {
long application_id(const std::string& path) {
  sqlite3* db = nullptr;
  EXPECT_EQ(sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db, "PRAGMA application_id;", -1, &st, nullptr);
  const long id =
      sqlite3_step(st) == SQLITE_ROW ? static_cast<long>(sqlite3_column_int64(st, 0)) : -1;
  sqlite3_finalize(st);
  sqlite3_close(db);
  return id;
}
}  // namespace

// Another program's SQLite database named as the store is refused before anything is written
// (issue 24: it grew from 8 192 to 24 576 bytes, switched to WAL, with magrig's tables added):
// byte for byte the same afterwards, no WAL beside it, the message naming what it holds. One
// with a jobs table of its own, one with other tables beside magrig's, one that says by its
// application_id that it is another program's.
TEST(Store, AnotherProgramsDatabaseIsRefusedUntouched) {
  TempDir dir;
  const std::pair<const char*, const char*> cases[] = {
      {"jobs.db",
       "CREATE TABLE jobs(id INTEGER PRIMARY KEY, name TEXT, due REAL);"
       "INSERT INTO jobs(name, due) VALUES('print', 1), ('scan', 2);"},
      {"mixed.db",
       "CREATE TABLE jobs(id INTEGER PRIMARY KEY AUTOINCREMENT, spec TEXT NOT NULL, state TEXT "
       "NOT NULL, reason TEXT NOT NULL DEFAULT '', created REAL NOT NULL, updated REAL NOT NULL, "
       "result TEXT NOT NULL DEFAULT '');"
       "CREATE TABLE invoices(n INTEGER, amount REAL); INSERT INTO invoices VALUES(1, 9.5);"},
      {"claimed.db",
       "PRAGMA application_id = 305419896;"  // 0x12345678
       "CREATE TABLE jobs(id INTEGER PRIMARY KEY AUTOINCREMENT, spec TEXT NOT NULL, "
       "state TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '', created REAL NOT "
       "NULL, updated REAL NOT NULL, result TEXT NOT NULL DEFAULT '');"}};
  for (const auto& [name, sql] : cases) {
    const std::string path = dir.path + "/" + name;
    {
      sqlite3* db = nullptr;
      ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
      exec(db, sql);
      sqlite3_close(db);
    }
    const std::string before = file_bytes(path);
    ASSERT_GT(before.size(), 0u);
    auto opened = daemon::Store::open(path);
    ASSERT_FALSE(opened) << name << " was opened as a store";
    EXPECT_NE(opened.error().find("not a magrig store"), std::string::npos) << opened.error();
    EXPECT_NE(opened.error().find(path), std::string::npos) << opened.error();
    EXPECT_EQ(file_bytes(path), before) << name << " was changed";
    EXPECT_FALSE(std::ifstream(path + "-wal").good()) << name << ": a WAL was created";
    if (std::string(name) == "mixed.db") {
      EXPECT_NE(opened.error().find("invoices"), std::string::npos) << opened.error();
    }
    if (std::string(name) == "claimed.db") {
      EXPECT_NE(opened.error().find("0x12345678"), std::string::npos) << opened.error();
    }
  }
}

// magrig marks what it creates, and a store made before it did is recognised and marked.
TEST(Store, NewAndEarlierStoresCarryMagrigsApplicationId) {
  TempDir dir;
  const std::string fresh = dir.path + "/fresh.db";
  ASSERT_TRUE(daemon::Store::open(fresh).ok());
  EXPECT_EQ(application_id(fresh), 0x4D475247);  // "MGRG"
  const std::string earlier = dir.path + "/earlier.db";
  {
    auto s = daemon::Store::open(earlier);
    ASSERT_TRUE(s) << s.error();
    ASSERT_TRUE((*s)->create_job("{}", "x"));
  }
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(earlier.c_str(), &db), SQLITE_OK);
    exec(db, "PRAGMA application_id = 0;");  // as stores were before the id
    sqlite3_close(db);
  }
  ASSERT_EQ(application_id(earlier), 0);
  auto again = daemon::Store::open(earlier);
  ASSERT_TRUE(again) << again.error();
  EXPECT_EQ((*again)->jobs().size(), 1u);
  again->reset();
  EXPECT_EQ(application_id(earlier), 0x4D475247);
}

// A state this magrigd does not know (a newer magrig's, a damaged row) is read as failed with a
// reason saying what the store holds; the row is not rewritten.
TEST(Store, AnUnknownStateIsReadAsFailedSayingSoAndTheRowIsLeft) {
  TempDir dir;
  const std::string path = dir.path + "/magrigd.db";
  {
    auto opened = daemon::Store::open(path);
    ASSERT_TRUE(opened) << opened.error();
    ASSERT_TRUE((*opened)->create_job("{}", "explicit"));
    ASSERT_TRUE((*opened)->set_state(1, daemon::JobState::done, "all good"));
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  exec(db, "UPDATE jobs SET state = 'paused_by_v9' WHERE id = 1");
  sqlite3_close(db);
  auto opened = daemon::Store::open(path);
  ASSERT_TRUE(opened) << opened.error();
  const auto rec = (*opened)->job(1);
  ASSERT_TRUE(rec);
  EXPECT_EQ(rec->state, daemon::JobState::failed);
  EXPECT_EQ(rec->reason,
            "the store holds state 'paused_by_v9', which this magrigd does not know; all good");
  EXPECT_EQ((*opened)->jobs().at(0).state, daemon::JobState::failed);
  opened->reset();
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db, "SELECT state FROM jobs WHERE id = 1", -1, &st, nullptr),
            SQLITE_OK);
  ASSERT_EQ(sqlite3_step(st), SQLITE_ROW);
  EXPECT_STREQ(reinterpret_cast<const char*>(sqlite3_column_text(st, 0)), "paused_by_v9");
  sqlite3_finalize(st);
  sqlite3_close(db);
}

// A store a magrigd of schema 1 wrote (tests/data/store-schema1.db: magrigd of 09c6d87 running
// the demo's rig step against magrig-sim, seed 2026 — paper-18 and paper-validation in both
// sessions, 54 poses, 540 readings; no sensor column) opens and is
// migrated in place: every job, pose and reading is there as it was, now sensor m0's, each
// reading under its own rowid (EXPORT raw's cursor); opening it again changes nothing; a second
// sensor's pose of the same session, phase and number sits beside m0's without touching it.
TEST(Store, ASchemaOneStoreMigratesInPlaceLosingNothing) {
  TempDir dir;
  const std::string path = dir.path + "/old.db";
  std::filesystem::copy_file(std::string(MAGRIG_SOURCE_DIR) + "/tests/data/store-schema1.db", path);
  const std::string kPoseColumns =
      "job, session, phase, pose, target_yaw, target_pitch, target_roll, yaw, pitch, roll, bx, "
      "by, bz, spread, n, rejected, t_start, t_end, flags";
  const std::string kSampleColumns = "rowid, job, session, phase, pose, t, bx, by, bz, rejected";
  const auto jobs_before = rows(path, "SELECT * FROM jobs ORDER BY id");
  const auto poses_before = rows(path, "SELECT " + kPoseColumns + " FROM poses ORDER BY rowid");
  const auto samples_before =
      rows(path, "SELECT " + kSampleColumns + " FROM samples ORDER BY rowid");
  ASSERT_EQ(rows(path, "PRAGMA user_version"), std::vector<std::string>{"0"});
  ASSERT_EQ(poses_before.size(), 54u);
  ASSERT_EQ(samples_before.size(), 540u);
  ASSERT_NE(rows(path, "SELECT sensor FROM poses").at(0).find("error"), std::string::npos);

  {
    auto store = daemon::Store::open(path);
    ASSERT_TRUE(store) << store.error();
    EXPECT_FALSE((*store)->read_only());
  }
  EXPECT_EQ(rows(path, "PRAGMA user_version"), std::vector<std::string>{"2"});
  EXPECT_EQ(rows(path, "SELECT * FROM jobs ORDER BY id"), jobs_before);
  std::vector<std::string> poses_m0, samples_m0;
  for (const auto& r : poses_before) poses_m0.push_back(r + "|m0");
  for (const auto& r : samples_before) samples_m0.push_back(r + "|m0");
  const auto poses_after = rows(
      path, "SELECT " + kPoseColumns + ", sensor FROM poses ORDER BY job, session, phase, pose");
  auto sorted = [&](std::vector<std::string> v) {
    std::sort(v.begin(), v.end());
    return v;
  };
  EXPECT_EQ(sorted(poses_after), sorted(poses_m0));
  EXPECT_EQ(rows(path, "SELECT " + kSampleColumns + ", sensor FROM samples ORDER BY rowid"),
            samples_m0);
  EXPECT_EQ(rows(path,
                 "SELECT name FROM sqlite_master WHERE type = 'index' AND name LIKE "
                 "'samples%'"),
            std::vector<std::string>{"samples_by_sensor_pose"});

  {
    auto store = daemon::Store::open(path);
    ASSERT_TRUE(store) << store.error();
    const auto job = (*store)->job(1);
    ASSERT_TRUE(job);
    EXPECT_EQ(job->state, daemon::JobState::done);
    const auto poses = (*store)->poses(1);
    ASSERT_EQ(poses.size(), 54u);
    for (const auto& p : poses) EXPECT_EQ(p.sensor, "m0");
    long after = 0, served = 0;
    for (auto page = (*store)->readings(1, after, 100); !page.empty();
         page = (*store)->readings(1, after, 100)) {
      served += static_cast<long>(page.size());
      after = page.back().rowid;
      EXPECT_EQ(page.back().sensor, "m0");
    }
    EXPECT_EQ(served, 540);
    EXPECT_EQ((*store)->samples(1, poses[0].session, poses[0].phase, poses[0].pose).size(),
              static_cast<size_t>(poses[0].num_samples + poses[0].num_rejected));

    // Another sensor's pose with the same session, phase and number: beside m0's, not over it.
    daemon::PoseRecord other = poses[0];
    other.sensor = "m1";
    other.mean_nT = Vec3(1, 2, 3);
    ASSERT_TRUE((*store)->add_pose(other, {{1.0, other.mean_nT, false}}));
    EXPECT_EQ((*store)->poses(1).size(), 55u);
    EXPECT_EQ((*store)->samples(1, other.session, other.phase, other.pose, "m1").size(), 1u);
    EXPECT_EQ((*store)->samples(1, other.session, other.phase, other.pose).size(),
              static_cast<size_t>(poses[0].num_samples + poses[0].num_rejected));
  }
  EXPECT_EQ(rows(path, "SELECT count(*) FROM poses WHERE sensor = 'm0'"),
            std::vector<std::string>{"54"});
}

// A store of a schema newer than this magrigd knows is refused by name and left byte for byte.
TEST(Store, ANewerSchemaIsRefusedByNameAndLeftAsItIs) {
  TempDir dir;
  const std::string path = dir.path + "/newer.db";
  { ASSERT_TRUE(daemon::Store::open(path)); }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  exec(db, "PRAGMA user_version = 3;");
  sqlite3_close(db);
  const std::string before = file_bytes(path);
  auto store = daemon::Store::open(path);
  ASSERT_FALSE(store);
  EXPECT_NE(store.error().find("schema 3, written by a newer magrigd (this one knows up to "
                               "schema 2)"),
            std::string::npos)
      << store.error();
  EXPECT_EQ(file_bytes(path), before);
}
