#include "fleet/schema.hpp"

#include <string>

namespace magrig::fleet {
namespace {

// Any constant of ours: the key of the transaction-level lock the migration holds.
constexpr const char* kMigrationLock = "SELECT pg_advisory_xact_lock(4675282471)";

// Version 1. Names are lower case (PostgreSQL folds unquoted ones), units in them (_nt, _deg,
// _s); times as timestamptz in the tables people query, a reading's time as Unix seconds
// (double precision, as the rig stores it, so each compares equal to the rig's).
constexpr const char* kVersion1 = R"(
CREATE TABLE jobs(
  rig_id text NOT NULL, job_id bigint NOT NULL,
  state text NOT NULL, reason text NOT NULL DEFAULT '',
  created timestamptz NOT NULL, updated timestamptz NOT NULL,
  schedule_name text NOT NULL DEFAULT '',
  spec jsonb NOT NULL, result jsonb,
  num_poses integer NOT NULL, num_readings bigint NOT NULL,
  replicated_at timestamptz NOT NULL DEFAULT now(),
  deliveries integer NOT NULL DEFAULT 1,
  PRIMARY KEY(rig_id, job_id));
CREATE TABLE poses(
  rig_id text NOT NULL, job_id bigint NOT NULL, sensor text NOT NULL, session text NOT NULL,
  phase text NOT NULL, pose integer NOT NULL,
  target_yaw_deg double precision, target_pitch_deg double precision, target_roll_deg double precision,
  yaw_deg double precision, pitch_deg double precision, roll_deg double precision,
  x_nt double precision, y_nt double precision, z_nt double precision, spread_nt double precision,
  samples integer, rejected integer, t_start_s double precision, t_end_s double precision,
  flags text NOT NULL DEFAULT '',
  PRIMARY KEY(rig_id, job_id, sensor, session, phase, pose),
  FOREIGN KEY(rig_id, job_id) REFERENCES jobs ON DELETE CASCADE);
CREATE TABLE readings(
  rig_id text NOT NULL, job_id bigint NOT NULL, seq bigint NOT NULL,
  sensor text NOT NULL, session text NOT NULL, phase text NOT NULL, pose integer NOT NULL,
  t_s double precision NOT NULL, x_nt double precision, y_nt double precision, z_nt double precision,
  rejected boolean NOT NULL,
  PRIMARY KEY(rig_id, job_id, seq),
  FOREIGN KEY(rig_id, job_id) REFERENCES jobs ON DELETE CASCADE);
CREATE TABLE calibrations(
  rig_id text NOT NULL, job_id bigint NOT NULL, sensor text NOT NULL, session text NOT NULL,
  serial text, serial_source text, method text NOT NULL,
  field_nt double precision, noise_nt double precision, residual_rms_nt double precision,
  poses integer, usable boolean,
  offset_x_nt double precision, offset_y_nt double precision, offset_z_nt double precision,
  offset_sd_x_nt double precision, offset_sd_y_nt double precision, offset_sd_z_nt double precision,
  matrix jsonb, matrix_sd jsonb, fit jsonb NOT NULL,
  PRIMARY KEY(rig_id, job_id, sensor, session),
  FOREIGN KEY(rig_id, job_id) REFERENCES jobs ON DELETE CASCADE);
CREATE TABLE comparisons(
  rig_id text NOT NULL, job_id bigint NOT NULL, sensor text NOT NULL, serial text,
  comparison jsonb NOT NULL,
  PRIMARY KEY(rig_id, job_id, sensor),
  FOREIGN KEY(rig_id, job_id) REFERENCES jobs ON DELETE CASCADE);
CREATE TABLE rigs(
  rig_id text PRIMARY KEY, store_id text NOT NULL, host text NOT NULL DEFAULT '',
  first_seen timestamptz NOT NULL DEFAULT now(), last_seen timestamptz NOT NULL DEFAULT now());
CREATE INDEX calibrations_by_serial ON calibrations(serial);
CREATE INDEX jobs_by_updated ON jobs(updated);

-- For QA tools: one row per job; one per sensor, session and job with its calibration and
-- uncertainty; one per row of Table 5.
CREATE VIEW fleet_jobs AS
  SELECT rig_id, job_id, state, reason, created, updated, schedule_name, num_poses, num_readings,
         replicated_at, deliveries
  FROM jobs;
CREATE VIEW fleet_calibrations AS
  SELECT c.rig_id, c.job_id, j.state, j.updated, c.sensor, c.serial, c.serial_source, c.session,
         c.method, c.field_nt, c.noise_nt, c.residual_rms_nt, c.poses, c.usable,
         c.offset_x_nt, c.offset_y_nt, c.offset_z_nt,
         c.offset_sd_x_nt, c.offset_sd_y_nt, c.offset_sd_z_nt, c.matrix, c.matrix_sd
  FROM calibrations c JOIN jobs j USING (rig_id, job_id);
CREATE VIEW fleet_table5 AS
  SELECT c.rig_id, c.job_id, c.sensor, c.serial, r.ordinality AS row_number, r.value AS row
  FROM comparisons c, jsonb_array_elements(c.comparison->'rows') WITH ORDINALITY r;
)";

// Each version's statements, in order: kMigrations[v - 1] takes the schema from v - 1 to v.
constexpr const char* kMigrations[] = {kVersion1};
static_assert(std::size(kMigrations) == kFleetSchemaVersion);

}  // namespace

PgResultOr<int> migrate(PgConnection& db) {
  if (auto r = db.exec("BEGIN"); !r) return r.error();
  auto fail = [&](const std::string& why) -> PgResultOr<int> {
    (void)db.exec("ROLLBACK");
    return why;
  };
  if (auto r = db.exec(kMigrationLock); !r) return fail(r.error());
  if (auto r = db.exec("CREATE TABLE IF NOT EXISTS magrig_schema(version integer NOT NULL, "
                       "migrated_at timestamptz NOT NULL DEFAULT now())");
      !r)
    return fail(r.error());
  auto v = db.exec("SELECT coalesce(max(version), 0) FROM magrig_schema");
  if (!v) return fail(v.error());
  const int found = std::stoi(v.value().text(0, 0));
  if (found > kFleetSchemaVersion)
    return fail("PostgreSQL: the database holds magrig fleet schema " + std::to_string(found) +
                ", newer than this magrig knows (" + std::to_string(kFleetSchemaVersion) +
                "): upgrade magrig on this rig; the database is left as it is");
  for (int next = found + 1; next <= kFleetSchemaVersion; ++next) {
    if (auto r = db.exec(kMigrations[next - 1]); !r)
      return fail("migrating the fleet schema to version " + std::to_string(next) + ": " +
                  r.error());
    if (auto r =
            db.exec("INSERT INTO magrig_schema(version) VALUES (" + std::to_string(next) + ")");
        !r)
      return fail(r.error());
  }
  if (auto r = db.exec("COMMIT"); !r) return fail(r.error());
  return kFleetSchemaVersion;
}

PgResultOr<long> end_orphaned_sessions(PgConnection& db, const std::string& application_name) {
  auto r = db.exec(
      "SELECT count(*) FILTER (WHERE pg_terminate_backend(pid)) FROM pg_stat_activity WHERE "
      "application_name = $1 AND pid <> pg_backend_pid() AND usename = current_user AND "
      "datname = current_database()",
      {application_name});
  if (!r) return r.error();
  return std::atol(r.value().text(0, 0).c_str());
}

PgResultOr<std::monostate> claim_rig(PgConnection& db, const std::string& rig_id,
                                     const std::string& store_id, const std::string& host) {
  auto r = db.exec(
      "INSERT INTO rigs(rig_id, store_id, host) VALUES ($1, $2, $3) ON CONFLICT (rig_id) DO "
      "UPDATE SET last_seen = now(), host = excluded.host WHERE rigs.store_id = excluded.store_id "
      "RETURNING rig_id",
      {rig_id, store_id, host});
  if (!r) return r.error();
  if (r.value().rows() == 1) return std::monostate{};
  auto other = db.exec(
      "SELECT store_id, host, to_char(last_seen AT TIME ZONE 'UTC', 'YYYY-MM-DD HH24:MI') FROM "
      "rigs WHERE rig_id = $1",
      {rig_id});
  std::string who = "another store";
  if (other && other.value().rows() == 1)
    who = "the store " + other.value().text(0, 0) + " (last from host '" +
          other.value().text(0, 1) + "', " + other.value().text(0, 2) + " UTC)";
  return "PostgreSQL: rig.id " + rig_id + " is already " + who + "'s, not this store's (" +
         store_id + "): give this rig a rig.id of its own; nothing was delivered";
}

}  // namespace magrig::fleet
