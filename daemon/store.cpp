#include "daemon/store.hpp"

#include <sys/stat.h>

#include <unistd.h>
#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstring>

#include <sqlite3.h>

#include <chrono>

namespace magrig::daemon {
namespace {

// A stored state by name; one this magrigd does not know is read as failed, saying so.
void read_state(const std::string& text, JobState& state, std::string& reason) {
  if (auto known = protocol::parse_job_state(text)) {
    state = *known;
    return;
  }
  state = JobState::failed;
  reason = "the store holds state '" + text + "', which this magrigd does not know" +
           (reason.empty() ? "" : "; " + reason);
}

std::string name(protocol::Phase p) {
  return std::string(protocol::to_string(p));
}

double now_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A prepared statement that finalises itself.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) {
    ok_ = sqlite3_prepare_v2(db, sql, -1, &s_, nullptr) == SQLITE_OK;
  }
  ~Stmt() { sqlite3_finalize(s_); }
  Stmt& bind(int i, long v) {
    sqlite3_bind_int64(s_, i, v);
    return *this;
  }
  Stmt& bind(int i, int v) {
    sqlite3_bind_int(s_, i, v);
    return *this;
  }
  Stmt& bind(int i, double v) {
    sqlite3_bind_double(s_, i, v);
    return *this;
  }
  Stmt& bind(int i, const std::string& v) {
    sqlite3_bind_text(s_, i, v.c_str(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  int step() { return ok_ ? sqlite3_step(s_) : SQLITE_ERROR; }
  double d(int c) const { return sqlite3_column_double(s_, c); }
  long l(int c) const { return static_cast<long>(sqlite3_column_int64(s_, c)); }
  std::string t(int c) const {
    const auto* p = sqlite3_column_text(s_, c);
    return p ? reinterpret_cast<const char*>(p) : "";
  }
  std::string error() const { return sqlite3_errmsg(db_); }

 private:
  sqlite3* db_;
  sqlite3_stmt* s_ = nullptr;
  bool ok_ = false;
};

// The tables as this magrigd writes them (schema 2: a sensor in every pose and reading). A store
// of schema 1 (before several sensors: one magnetometer, no sensor column) is migrated in place
// by migrate(); the indexes come after, as they name the columns it adds.
constexpr int kSchemaVersion = 2;
constexpr const char* kSchema = R"(
CREATE TABLE IF NOT EXISTS jobs(id INTEGER PRIMARY KEY AUTOINCREMENT, spec TEXT NOT NULL, state TEXT NOT NULL,
  reason TEXT NOT NULL DEFAULT '', created REAL NOT NULL, updated REAL NOT NULL, result TEXT NOT NULL DEFAULT '',
  schedule_name TEXT NOT NULL DEFAULT '');
CREATE TABLE IF NOT EXISTS poses(job INTEGER NOT NULL, sensor TEXT NOT NULL, session TEXT NOT NULL, phase TEXT NOT NULL,
  pose INTEGER NOT NULL, target_yaw REAL, target_pitch REAL, target_roll REAL, yaw REAL, pitch REAL, roll REAL,
  bx REAL, by REAL, bz REAL, spread REAL, n INTEGER, rejected INTEGER, t_start REAL, t_end REAL,
  flags TEXT NOT NULL DEFAULT '', PRIMARY KEY(job, sensor, session, phase, pose));
CREATE TABLE IF NOT EXISTS samples(job INTEGER NOT NULL, sensor TEXT NOT NULL, session TEXT NOT NULL, phase TEXT NOT NULL,
  pose INTEGER NOT NULL, t REAL, bx REAL, by REAL, bz REAL, rejected INTEGER);
)";
constexpr const char* kIndexes = R"(
DROP INDEX IF EXISTS samples_by_pose;
CREATE INDEX IF NOT EXISTS samples_by_sensor_pose ON samples(job, sensor, session, phase, pose);
)";
// The outbox of jobs to deliver to the fleet (replication), filled by the store itself in the
// transaction that records a final state. Made by migrate() when missing, with every job already
// in a final state in it: a rig that turns replication on delivers its whole history.
constexpr const char* kOutbox = R"(
CREATE TABLE IF NOT EXISTS outbox(job INTEGER PRIMARY KEY, state TEXT NOT NULL, queued REAL NOT NULL,
  attempts INTEGER NOT NULL DEFAULT 0, last_error TEXT NOT NULL DEFAULT '', set_aside INTEGER NOT NULL DEFAULT 0);
CREATE TRIGGER IF NOT EXISTS outbox_on_final_state AFTER UPDATE OF state ON jobs
  WHEN NEW.state IN ('done', 'failed', 'aborted')
  BEGIN
    INSERT INTO outbox(job, state, queued) VALUES (NEW.id, NEW.state, NEW.updated)
      ON CONFLICT(job) DO UPDATE SET state = excluded.state, queued = excluded.queued,
        attempts = 0, last_error = '', set_aside = 0;
  END;
INSERT OR IGNORE INTO outbox(job, state, queued)
  SELECT id, state, updated FROM jobs WHERE state IN ('done', 'failed', 'aborted');
)";
// The store's own random id, made once: the fleet knows a rig's store by it (fleet::claim_rig).
constexpr const char* kIdentity = R"(
CREATE TABLE IF NOT EXISTS store_identity(id TEXT NOT NULL);
INSERT INTO store_identity SELECT lower(hex(randomblob(16)))
  WHERE NOT EXISTS (SELECT 1 FROM store_identity);
)";
// Schema 1's poses and readings were all of its one magnetometer, which a configuration of one
// sensor calls m0 (docs/configuration.md).
constexpr const char* kFirstSensor = "m0";
constexpr const char* kPoseColumns =
    "target_yaw, target_pitch, target_roll, yaw, pitch, roll, bx, by, bz, spread, n, rejected, "
    "t_start, t_end, flags";

// Written into the database header when magrig creates a store ("MGRG"), so that another
// program's SQLite file is recognised before anything is written to it.
constexpr long kApplicationId = 0x4D475247;

}  // namespace

// Whether the open database is magrig's, read only: ours by its application_id; new when it
// holds nothing at all; an earlier magrig's (made before the id was set) when it holds only
// magrig's tables and a jobs table with magrig's columns. Anything else is refused, naming what
// it holds.
Store::Identity Store::identify() {
  {
    Stmt id(db_, "PRAGMA application_id;");
    if (id.step() != SQLITE_ROW) return {Identity::unreadable, id.error()};
    if (id.l(0) == kApplicationId) return {Identity::ours, ""};
    if (id.l(0) != 0) {
      char hex[16];
      std::snprintf(hex, sizeof hex, "0x%08lX", static_cast<unsigned long>(id.l(0)));
      return {Identity::foreign, std::string("application_id ") + hex + ", not magrig's"};
    }
  }
  std::vector<std::string> tables;
  {
    Stmt list(db_, "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name;");
    int rc;
    while ((rc = list.step()) == SQLITE_ROW) tables.push_back(list.t(0));
    if (rc != SQLITE_DONE) return {Identity::unreadable, list.error()};
  }
  if (tables.empty()) return {Identity::empty, ""};
  // Only magrig's tables, and its jobs table with its key columns (the first stores had no
  // others).
  bool ours = std::all_of(tables.begin(), tables.end(), [](const std::string& t) {
    return t == "jobs" || t == "poses" || t == "samples" || t == "outbox" ||
           t == "store_identity" || t == "sqlite_sequence";
  });
  if (ours) {
    Stmt st(db_, "SELECT id, spec, state, reason, created, updated, result FROM jobs LIMIT 0");
    ours = st.step() == SQLITE_DONE;
  }
  if (ours) return {Identity::earlier, ""};
  std::string names;
  for (size_t i = 0; i < tables.size() && i < 8; ++i) names += (i ? ", " : "") + tables[i];
  if (tables.size() > 8) names += ", …";
  return {Identity::foreign, "tables " + names + ", not magrig's"};
}

Result<std::unique_ptr<Store>, std::string> Store::open(const std::string& path) {
  // An existing store that is empty or damaged is refused, never opened as an empty history.
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode) && st.st_size == 0)
    return "store " + path +
           ": the file exists but is empty (0 bytes), as a truncated store would be; refusing to "
           "start an empty history over it (move it away to start anew)";
  sqlite3* db = nullptr;
  std::string why;
  if (sqlite3_open_v2(path.c_str(), &db,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) == SQLITE_OK) {
    std::unique_ptr<Store> s(new Store(db));
    s->path_ = path;
    sqlite3_busy_timeout(db, 2000);
    // WAL survives a killed process; synchronous=FULL survives a power cut too.
    std::optional<std::string> failed;
    const auto integrity = s->check_integrity();
    if (!integrity.damaged.empty()) return "store " + path + ": damaged: " + integrity.damaged;
    // Recognised before anything is written: another program's database stays byte for byte.
    const Identity identity = integrity.error.empty() ? s->identify() : Identity{};
    if (identity.kind == Identity::foreign)
      return "store " + path + ": an SQLite database that is not a magrig store (" +
             identity.detail + "); refusing to change it (name another store.path)";
    if (identity.kind == Identity::unreadable) failed = identity.detail;
    if (auto newer = s->newer_schema()) return "store " + path + ": " + *newer;
    const std::string schema = std::string("BEGIN IMMEDIATE;") + kSchema +
                               "PRAGMA application_id = " + std::to_string(kApplicationId) +
                               ";COMMIT;";
    if (!failed && integrity.error.empty())
      for (const std::string& sql : {std::string("PRAGMA journal_mode=WAL;"),
                                     std::string("PRAGMA synchronous=FULL;"), schema})
        if (auto r = s->exec(sql); !r) {
          (void)s->exec("ROLLBACK;");
          failed = r.error();
          break;
        }
    if (!failed && integrity.error.empty()) {
      if (auto r = s->migrate(); !r) return "store " + path + ": cannot upgrade: " + r.error();
      return s;
    }
    why = failed ? *failed : integrity.error;
  } else {
    why = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
  }
  if (::access(path.c_str(), F_OK) == 0) return open_read_only(path, why);
  return "store " + path + ": cannot open: " + why;
}

Result<std::unique_ptr<Store>, std::string> Store::open_read_only(
    const std::string& path, const std::string& why_not_writable) {
  // A WAL database on a read-only filesystem can be opened only as immutable (its -shm file
  // cannot be created); nothing can change it there anyway.
  std::string uri = "file:";
  for (unsigned char ch : path) {
    if (std::isalnum(ch) || std::strchr("/-._~", ch)) {
      uri += static_cast<char>(ch);
    } else {
      char hex[4];
      std::snprintf(hex, sizeof hex, "%%%02X", ch);
      uri += hex;
    }
  }
  uri += "?immutable=1";
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(uri.c_str(), &db,
                      SQLITE_OPEN_READONLY | SQLITE_OPEN_FULLMUTEX | SQLITE_OPEN_URI,
                      nullptr) != SQLITE_OK) {
    std::string why = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return "store " + path + ": cannot open (" + why_not_writable + "; read-only: " + why + ")";
  }
  std::unique_ptr<Store> s(new Store(db));
  s->path_ = path;
  s->read_only_ = true;
  s->read_only_reason_ = why_not_writable;
  sqlite3_busy_timeout(db, 2000);
  const auto integrity = s->check_integrity();
  if (!integrity.damaged.empty()) return "store " + path + ": damaged: " + integrity.damaged;
  if (const Identity identity = s->identify(); identity.kind == Identity::foreign)
    return "store " + path + ": an SQLite database that is not a magrig store (" + identity.detail +
           "); refusing it (name another store.path)";
  if (auto newer = s->newer_schema()) return "store " + path + ": " + *newer;
  // A schema-1 store that cannot be migrated is read through views that give its one sensor its
  // name (temporary objects are found before the file's own and are never written to it).
  if (!s->has_sensor_column()) {
    const std::string m0 = std::string("'") + kFirstSensor + "' AS sensor";
    if (auto r = s->exec("CREATE TEMP VIEW poses AS SELECT *, " + m0 + " FROM main.poses;" +
                         "CREATE TEMP VIEW samples AS SELECT rowid AS rowid, *, " + m0 +
                         " FROM main.samples;");
        !r)
      return "store " + path + ": cannot read schema 1 read-only: " + r.error();
  }
  if (auto r = s->exec("SELECT count(*) FROM jobs;"); !r)
    return "store " + path + ": cannot open (" + why_not_writable + "; read-only: " + r.error() +
           ")";
  return s;
}

// SQLite's own check of the b-trees and pages (quick_check: linear in the file's size, without
// the index cross-checks of integrity_check). `damaged` is what it found (or "file is not a
// database"); an error that says nothing of the data (the file cannot be opened for WAL on a
// read-only filesystem, I/O) is only `error`.
Store::Integrity Store::check_integrity() {
  Integrity out;
  sqlite3_stmt* st = nullptr;
  int rc = sqlite3_prepare_v2(db_, "PRAGMA quick_check(5);", -1, &st, nullptr);
  if (rc == SQLITE_OK)
    while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
      const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
      std::string line = text ? text : "";
      std::replace(line.begin(), line.end(), '\n', ' ');  // one line in the log
      if (line != "ok") out.damaged += (out.damaged.empty() ? "" : "; ") + line;
    }
  if (rc != SQLITE_DONE) {
    const int code = sqlite3_extended_errcode(db_) & 0xFF;
    (code == SQLITE_NOTADB || code == SQLITE_CORRUPT ? out.damaged : out.error) =
        sqlite3_errmsg(db_);
  }
  sqlite3_finalize(st);
  return out;
}

// A store written by an older magrigd gets what this one keeps beside each job and pose: each
// column it lacks, added in a transaction of its own.
StoreStatus Store::migrate() {
  const std::pair<const char*, const char*> steps[] = {
      {"SELECT schedule_name FROM jobs LIMIT 0",
       "ALTER TABLE jobs ADD COLUMN schedule_name TEXT NOT NULL DEFAULT '';"
       "UPDATE jobs SET schedule_name = coalesce(json_extract(spec, '$.schedule_name'), '');"},
      {"SELECT flags FROM poses LIMIT 0",
       "ALTER TABLE poses ADD COLUMN flags TEXT NOT NULL DEFAULT '';"},
      {"SELECT job FROM outbox LIMIT 0", kOutbox},
      {"SELECT id FROM store_identity LIMIT 0", kIdentity}};
  for (const auto& [probe_sql, change] : steps) {
    {
      Stmt probe(db_, probe_sql);
      if (probe.step() == SQLITE_DONE) continue;
    }
    if (auto r = exec(std::string("BEGIN IMMEDIATE;") + change + "COMMIT;"); !r) {
      (void)exec("ROLLBACK;");
      return r;
    }
  }
  // Schema 1 → 2: a sensor in every pose and reading, part of the pose's key. SQLite cannot
  // change a key in place: the poses are copied into the new table, in one transaction with
  // the readings' new column, so a crash leaves schema 1 whole or schema 2 whole.
  std::string change;
  if (!has_sensor_column()) {
    const std::string m0 = std::string("'") + kFirstSensor + "'";
    change += std::string("ALTER TABLE poses RENAME TO poses_schema1;") + kSchema +
              "INSERT INTO poses(job, sensor, session, phase, pose, " + kPoseColumns +
              ") SELECT job, " + m0 + ", session, phase, pose, " + kPoseColumns +
              " FROM poses_schema1;"
              "DROP TABLE poses_schema1;"
              "ALTER TABLE samples ADD COLUMN sensor TEXT NOT NULL DEFAULT " +
              m0 + ";";
  }
  change += std::string(kIndexes) + "PRAGMA user_version = " + std::to_string(kSchemaVersion) + ";";
  if (auto r = exec("BEGIN IMMEDIATE;" + change + "COMMIT;"); !r) {
    (void)exec("ROLLBACK;");
    return r;
  }
  return std::monostate{};
}

bool Store::has_sensor_column() {
  Stmt probe(db_, "SELECT sensor FROM poses LIMIT 0");
  return probe.step() == SQLITE_DONE;
}

// A store a newer magrigd wrote (a schema this one does not know) is refused, never guessed at:
// its rows may mean what this magrigd cannot say.
std::optional<std::string> Store::newer_schema() {
  Stmt v(db_, "PRAGMA user_version;");
  if (v.step() != SQLITE_ROW) return std::nullopt;  // identify() reports an unreadable file
  if (v.l(0) <= kSchemaVersion) return std::nullopt;
  return "schema " + std::to_string(v.l(0)) +
         ", written by a newer magrigd (this one knows up "
         "to schema " +
         std::to_string(kSchemaVersion) + "); refusing to change it";
}

Store::~Store() {
  sqlite3_close(db_);
}

StoreStatus Store::exec(const std::string& sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
    std::string why = err ? err : sqlite3_errmsg(db_);
    sqlite3_free(err);
    return why;
  }
  return std::monostate{};
}

Result<long, std::string> Store::create_job(const std::string& spec,
                                            const std::string& schedule_name) {
  if (read_only_)
    return "store " + path_ + " is read-only (" + read_only_reason_ +
           "): stored jobs can be read, no job can be run";
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "INSERT INTO jobs(spec, state, created, updated, schedule_name) "
         "VALUES(?, ?, ?, ?, ?)");
  const double t = now_s();
  s.bind(1, spec)
      .bind(2, std::string(protocol::to_string(JobState::queued)))
      .bind(3, t)
      .bind(4, t)
      .bind(5, schedule_name);
  if (s.step() != SQLITE_DONE) return "store: cannot create the job: " + s.error();
  return static_cast<long>(sqlite3_last_insert_rowid(db_));
}

StoreStatus Store::set_state(long job, JobState state_enum, const std::string& reason) {
  const std::string state(protocol::to_string(state_enum));
  std::lock_guard lock(mutex_);
  Stmt s(db_, "UPDATE jobs SET state = ?, reason = ?, updated = ? WHERE id = ?");
  s.bind(1, state).bind(2, reason).bind(3, now_s()).bind(4, job);
  if (s.step() != SQLITE_DONE)
    return "store: cannot record state " + state + " of job " + std::to_string(job) + ": " +
           s.error();
  return std::monostate{};
}

StoreStatus Store::set_result(long job, const std::string& result) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "UPDATE jobs SET result = ?, updated = ? WHERE id = ?");
  s.bind(1, result).bind(2, now_s()).bind(3, job);
  if (s.step() != SQLITE_DONE)
    return "store: cannot record the result of job " + std::to_string(job) + ": " + s.error();
  return std::monostate{};
}

StoreStatus Store::set_spec(long job, const std::string& spec) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "UPDATE jobs SET spec = ? WHERE id = ?");
  s.bind(1, spec).bind(2, job);
  if (s.step() != SQLITE_DONE)
    return "store: cannot record the spec of job " + std::to_string(job) + ": " + s.error();
  return std::monostate{};
}

StoreStatus Store::add_pose(const PoseRecord& p, const std::vector<SampleRecord>& samples) {
  std::lock_guard lock(mutex_);
  if (auto r = exec("BEGIN IMMEDIATE"); !r) return "store: " + r.error();
  auto fail = [&](const std::string& why) -> StoreStatus {
    (void)exec("ROLLBACK");
    return "store: cannot record pose " + std::to_string(p.pose) + " of job " +
           std::to_string(p.job) + ": " + why;
  };
  {
    const std::string sql = std::string(
                                "INSERT OR REPLACE INTO poses(job, sensor, session, phase, "
                                "pose, ") +
                            kPoseColumns +
                            ") VALUES(?,?,?,?,?, ?,?,?, ?,?,?, ?,?,?, ?,?,?, ?,?, ?)";
    Stmt s(db_, sql.c_str());
    s.bind(1, p.job).bind(2, p.sensor).bind(3, p.session).bind(4, name(p.phase)).bind(5, p.pose);
    s.bind(6, p.target.yaw_deg).bind(7, p.target.pitch_deg).bind(8, p.target.roll_deg);
    s.bind(9, p.actual.yaw_deg).bind(10, p.actual.pitch_deg).bind(11, p.actual.roll_deg);
    s.bind(12, p.mean_nT.x()).bind(13, p.mean_nT.y()).bind(14, p.mean_nT.z());
    s.bind(15, p.spread_nT)
        .bind(16, p.num_samples)
        .bind(17, p.num_rejected)
        .bind(18, p.t_start)
        .bind(19, p.t_end)
        .bind(20, p.flags);
    if (s.step() != SQLITE_DONE) return fail(s.error());
  }
  {
    Stmt del(db_,
             "DELETE FROM samples WHERE job = ? AND sensor = ? AND session = ? AND phase = ? AND "
             "pose = ?");
    del.bind(1, p.job).bind(2, p.sensor).bind(3, p.session).bind(4, name(p.phase)).bind(5, p.pose);
    if (del.step() != SQLITE_DONE) return fail(del.error());
  }
  for (const auto& r : samples) {
    Stmt s(db_,
           "INSERT INTO samples(job, sensor, session, phase, pose, t, bx, by, bz, rejected) "
           "VALUES(?,?,?,?,?, ?,?,?,?, ?)");
    s.bind(1, p.job).bind(2, p.sensor).bind(3, p.session).bind(4, name(p.phase)).bind(5, p.pose);
    s.bind(6, r.t)
        .bind(7, r.field_nT.x())
        .bind(8, r.field_nT.y())
        .bind(9, r.field_nT.z())
        .bind(10, r.rejected ? 1 : 0);
    if (s.step() != SQLITE_DONE) return fail(s.error());
  }
  if (auto r = exec("COMMIT"); !r) return fail(r.error());
  if (pose_observer_) pose_observer_(p, samples.size());
  return std::monostate{};
}

std::optional<JobRecord> Store::job(long id) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT id, spec, state, reason, created, updated, result FROM jobs WHERE id = ?");
  s.bind(1, id);
  if (s.step() != SQLITE_ROW) return std::nullopt;
  JobRecord rec{s.l(0), s.t(1), JobState::queued, s.t(3), s.d(4), s.d(5), s.t(6)};
  read_state(s.t(2), rec.state, rec.reason);
  mark_unknown_phases(unknown_phase_poses(id), id, rec.state, rec.reason);
  return rec;
}

std::vector<JobSummary> Store::jobs() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT id, state, reason, schedule_name, created, updated FROM jobs ORDER BY id");
  std::vector<JobSummary> out;
  while (s.step() == SQLITE_ROW) {
    out.push_back({s.l(0), JobState::queued, s.t(2), s.t(3), s.d(4), s.d(5)});
    read_state(s.t(1), out.back().state, out.back().reason);
  }
  const auto odd = unknown_phase_poses(std::nullopt);  // JOBS says what JOB says
  for (auto& j : out) mark_unknown_phases(odd, j.id, j.state, j.reason);
  return out;
}

std::vector<std::pair<JobSummary, std::string>> Store::jobs_with_result_holding(
    const std::string& text) {
  std::lock_guard lock(mutex_);
  // instr(): the text as it is, with no LIKE wildcards in it to escape.
  Stmt s(db_,
         "SELECT id, state, reason, schedule_name, created, updated, result FROM jobs "
         "WHERE instr(result, ?) > 0 ORDER BY id");
  s.bind(1, text);
  std::vector<std::pair<JobSummary, std::string>> out;
  while (s.step() == SQLITE_ROW) {
    out.push_back({{s.l(0), JobState::queued, s.t(2), s.t(3), s.d(4), s.d(5)}, s.t(6)});
    read_state(s.t(1), out.back().first.state, out.back().first.reason);
  }
  return out;
}

// Poses of a phase this magrigd does not know (a newer magrig's, a damaged row) are not served
// (poses() and readings() skip them), so their job says so, as for an unknown state; the rows
// are left as they are. One job's, or every job's (for JOBS) in one query.
std::map<long, Store::UnknownPhases> Store::unknown_phase_poses(std::optional<long> job) {
  const std::string sql =
      std::string("SELECT job, session, phase, pose FROM poses WHERE phase NOT IN (?, ?)") +
      (job ? " AND job = ?" : "") + " ORDER BY job, session, phase, pose";
  Stmt s(db_, sql.c_str());
  s.bind(1, name(Phase::calibration)).bind(2, name(Phase::validation));
  if (job) s.bind(3, *job);
  std::map<long, UnknownPhases> out;
  while (s.step() == SQLITE_ROW) {
    auto& u = out[s.l(0)];
    if (++u.count <= 3)
      u.list += (u.list.empty() ? "" : ", ") + s.t(1) + " '" + s.t(2) + "' pose " +
                std::to_string(s.l(3) + 1);
  }
  return out;
}

void Store::mark_unknown_phases(const std::map<long, UnknownPhases>& odd, long job, JobState& state,
                                std::string& reason) {
  const auto it = odd.find(job);
  if (it == odd.end()) return;
  const auto& u = it->second;
  reason = "the store holds " + std::to_string(u.count) + " pose" + (u.count > 1 ? "s" : "") +
           " of a phase this magrigd does not know (" + u.list + (u.count > 3 ? ", …" : "") +
           "), left as they are and not served" + (reason.empty() ? "" : "; " + reason);
  state = JobState::failed;
}

std::vector<PoseRecord> Store::poses(long job, const std::string& sensor) {
  auto all = poses(job);
  std::erase_if(all, [&](const PoseRecord& p) { return p.sensor != sensor; });
  return all;
}

std::vector<PoseRecord> Store::poses(long job) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "SELECT session, phase, pose, target_yaw, target_pitch, target_roll, yaw, pitch, roll, "
         "bx, by, bz, spread, n, "
         "rejected, t_start, t_end, flags, sensor FROM poses WHERE job = ? "
         "ORDER BY session DESC, phase, pose, sensor");
  s.bind(1, job);
  std::vector<PoseRecord> out;
  while (s.step() == SQLITE_ROW) {
    PoseRecord p;
    p.job = job;
    p.session = s.t(0);
    const auto phase = protocol::parse_phase(s.t(1));
    if (!phase) continue;  // job() names it
    p.phase = *phase;
    p.pose = static_cast<int>(s.l(2));
    p.target = {s.d(3), s.d(4), s.d(5)};
    p.actual = {s.d(6), s.d(7), s.d(8)};
    p.mean_nT = Vec3(s.d(9), s.d(10), s.d(11));
    p.spread_nT = s.d(12);
    p.num_samples = static_cast<int>(s.l(13));
    p.num_rejected = static_cast<int>(s.l(14));
    p.t_start = s.d(15);
    p.t_end = s.d(16);
    p.flags = s.t(17);
    p.sensor = s.t(18);
    out.push_back(p);
  }
  return out;
}

std::vector<SampleRecord> Store::samples(long job, const std::string& session, Phase phase,
                                         int pose, const std::string& sensor) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "SELECT t, bx, by, bz, rejected FROM samples WHERE job = ? AND sensor = ? AND session = ? "
         "AND phase = ? AND pose = ? ORDER BY rowid");
  s.bind(1, job).bind(2, sensor).bind(3, session).bind(4, name(phase)).bind(5, pose);
  std::vector<SampleRecord> out;
  while (s.step() == SQLITE_ROW) out.push_back({s.d(0), Vec3(s.d(1), s.d(2), s.d(3)), s.l(4) != 0});
  return out;
}

std::vector<ReadingRecord> Store::readings(long job, long after, long limit) {
  std::lock_guard lock(mutex_);
  // The rowid as a cursor: each page costs its own rows, not all the rows before it (OFFSET).
  Stmt s(db_,
         "SELECT s.rowid, s.session, s.phase, s.pose, s.t, p.yaw, p.pitch, p.roll, s.bx, s.by, "
         "s.bz, s.rejected, s.sensor FROM samples s JOIN poses p ON p.job = s.job "
         "AND p.sensor = s.sensor AND p.session = s.session AND p.phase = s.phase "
         "AND p.pose = s.pose WHERE s.job = ? AND s.rowid > ? AND s.phase IN (?, ?) "
         "ORDER BY s.rowid LIMIT ?");
  // Poses of a phase this magrigd does not know are left out here, a page still full.
  s.bind(1, job).bind(2, after).bind(3, name(Phase::calibration)).bind(4, name(Phase::validation));
  s.bind(5, limit);
  std::vector<ReadingRecord> out;
  while (s.step() == SQLITE_ROW) {
    const auto phase = protocol::parse_phase(s.t(2));
    if (!phase) continue;  // not reached: the query keeps known phases only
    out.push_back({s.l(0), s.t(1), *phase, static_cast<int>(s.l(3)), s.d(4),
                   Attitude{s.d(5), s.d(6), s.d(7)}, Vec3(s.d(8), s.d(9), s.d(10)), s.l(11) != 0,
                   s.t(12)});
  }
  return out;
}

long Store::count_samples(long job) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT COUNT(*) FROM samples WHERE job = ?");
  s.bind(1, job);
  return s.step() == SQLITE_ROW ? s.l(0) : -1;
}

std::string Store::identity() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT id FROM store_identity LIMIT 1");
  return s.step() == SQLITE_ROW ? s.t(0) : "";
}

std::map<std::string, long> Store::count_jobs_by_state() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT state, count(*) FROM jobs GROUP BY state");
  std::map<std::string, long> out;
  while (s.step() == SQLITE_ROW) out[s.t(0)] = s.l(1);
  return out;
}

std::vector<OutboxEntry> Store::outbox(long limit) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "SELECT job, state, queued, attempts, last_error FROM outbox WHERE set_aside = 0 "
         "ORDER BY attempts, queued, job LIMIT ?");
  s.bind(1, limit);
  std::vector<OutboxEntry> out;
  while (s.step() == SQLITE_ROW)
    out.push_back({s.l(0), s.t(1), s.d(2), static_cast<int>(s.l(3)), s.t(4)});
  return out;
}

StoreStatus Store::outbox_delivered(long job, double queued) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "DELETE FROM outbox WHERE job = ? AND queued = ?");
  s.bind(1, job).bind(2, queued);
  if (s.step() != SQLITE_DONE)
    return "store: cannot note job " + std::to_string(job) + " delivered: " + s.error();
  return std::monostate{};
}

StoreStatus Store::outbox_failed(long job, const std::string& why) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "UPDATE outbox SET attempts = attempts + 1, last_error = ? WHERE job = ?");
  s.bind(1, why).bind(2, job);
  if (s.step() != SQLITE_DONE)
    return "store: cannot note job " + std::to_string(job) + "'s delivery failing: " + s.error();
  return std::monostate{};
}

OutboxStats Store::outbox_stats() {
  std::lock_guard lock(mutex_);
  OutboxStats st;
  {
    Stmt s(db_,
           "SELECT count(*) FILTER (WHERE set_aside = 0), count(*) FILTER (WHERE set_aside) "
           "FROM outbox");
    if (s.step() == SQLITE_ROW) {
      st.pending = s.l(0);
      st.set_aside = s.l(1);
    }
  }
  {
    Stmt s(db_,
           "SELECT job, state, queued, attempts, last_error FROM outbox WHERE set_aside = 0 "
           "ORDER BY queued, job LIMIT 1");
    if (s.step() == SQLITE_ROW)
      st.oldest = OutboxEntry{s.l(0), s.t(1), s.d(2), static_cast<int>(s.l(3)), s.t(4)};
  }
  if (st.set_aside) {
    Stmt s(db_, "SELECT job FROM outbox WHERE set_aside ORDER BY queued, job LIMIT 10");
    while (s.step() == SQLITE_ROW) st.set_aside_jobs.push_back(s.l(0));
  }
  return st;
}

OutboxBound Store::outbox_bound(long max_pending) {
  std::lock_guard lock(mutex_);
  OutboxBound out;
  {
    Stmt s(db_,
           "SELECT job FROM outbox WHERE set_aside = 0 ORDER BY queued DESC, job DESC "
           "LIMIT -1 OFFSET ?");
    s.bind(1, max_pending);
    while (s.step() == SQLITE_ROW) out.set_aside.push_back(s.l(0));
  }
  std::reverse(out.set_aside.begin(), out.set_aside.end());  // oldest first
  long pending = 0;
  {
    Stmt s(db_, "SELECT count(*) FROM outbox WHERE set_aside = 0");
    if (s.step() == SQLITE_ROW) pending = s.l(0);
  }
  if (out.set_aside.empty() && pending < max_pending) {
    Stmt s(db_, "SELECT job FROM outbox WHERE set_aside ORDER BY queued, job LIMIT ?");
    s.bind(1, max_pending - pending);
    while (s.step() == SQLITE_ROW) out.readmitted.push_back(s.l(0));
  }
  for (const auto* ids : {&out.set_aside, &out.readmitted})
    for (long id : *ids) {
      Stmt s(db_, "UPDATE outbox SET set_aside = ? WHERE job = ?");
      s.bind(1, ids == &out.set_aside ? 1 : 0).bind(2, id);
      (void)s.step();
    }
  return out;
}

std::vector<long> Store::mark_interrupted(const std::string& reason) {
  std::vector<long> ids;
  {
    std::lock_guard lock(mutex_);
    Stmt s(db_, "SELECT id FROM jobs WHERE state IN (?, ?, ?)");
    s.bind(1, std::string(protocol::to_string(JobState::running)))
        .bind(2, std::string(protocol::to_string(JobState::awaiting_operator)))
        .bind(3, std::string(protocol::to_string(JobState::fitting)));
    while (s.step() == SQLITE_ROW) ids.push_back(s.l(0));
  }
  for (long id : ids) (void)set_state(id, JobState::interrupted, reason);
  return ids;
}

}  // namespace magrig::daemon
