#include "fleet/queries.hpp"

namespace magrig::fleet {

PgResultOr<nlohmann::json> fleet_jobs(PgConnection& db, const std::optional<std::string>& rig,
                                      const std::optional<std::string>& since) {
  auto r = db.exec(
      "SELECT json_build_object('rig', rig_id, 'job', job_id, 'state', state, 'reason', reason, "
      "'created', to_char(created AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"'), "
      "'updated', to_char(updated AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"'), "
      "'schedule_name', schedule_name, 'poses', num_poses, 'readings', num_readings, "
      "'deliveries', deliveries)::text FROM fleet_jobs "
      "WHERE ($1::text IS NULL OR rig_id = $1) AND ($2::timestamptz IS NULL OR updated >= $2) "
      "ORDER BY updated, rig_id, job_id",
      {rig, since});
  if (!r) return r.error();
  nlohmann::json out = nlohmann::json::array();
  for (int i = 0; i < r.value().rows(); ++i)
    out.push_back(nlohmann::json::parse(r.value().text(i, 0)));
  return out;
}

PgResultOr<nlohmann::json> fleet_sensor(PgConnection& db, const std::string& serial) {
  auto r = db.exec(
      "SELECT json_build_object('rig', c.rig_id, 'job', c.job_id, 'sensor', c.sensor, "
      "'serial', c.serial, 'state', min(c.state), "
      "'updated', to_char(min(c.updated) AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"'), "
      "'sessions', json_object_agg(c.session, json_build_object('method', c.method, "
      "'offset_nT', json_build_array(c.offset_x_nt, c.offset_y_nt, c.offset_z_nt), "
      "'offset_sd_nT', json_build_array(c.offset_sd_x_nt, c.offset_sd_y_nt, c.offset_sd_z_nt), "
      "'field_nT', c.field_nt, 'noise_nT', c.noise_nt, 'residual_rms_nT', c.residual_rms_nt, "
      "'usable', c.usable)), "
      "'table5', (SELECT coalesce(json_agg(t.row ORDER BY t.row_number), '[]'::json) "
      "FROM fleet_table5 t WHERE t.rig_id = c.rig_id AND t.job_id = c.job_id "
      "AND t.sensor = c.sensor))::text "
      "FROM fleet_calibrations c WHERE c.serial = $1 "
      "GROUP BY c.rig_id, c.job_id, c.sensor, c.serial ORDER BY min(c.updated), c.rig_id, c.job_id",
      {serial});
  if (!r) return r.error();
  nlohmann::json out = nlohmann::json::array();
  for (int i = 0; i < r.value().rows(); ++i)
    out.push_back(nlohmann::json::parse(r.value().text(i, 0)));
  return out;
}

}  // namespace magrig::fleet
