#include "fleet/replicate.hpp"

#include <nlohmann/json.hpp>

#include "protocol/messages.hpp"

namespace magrig::fleet {
namespace {

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::optional<double> number_at(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? std::optional<double>(it->get<double>()) : std::nullopt;
}

void maybe_number(CopyRow& row, std::optional<double> v) {
  if (v)
    row.number(*v);
  else
    row.null();
}

// x, y, z of a 3-vector at j[key] (or j[key][sub]); NULLs when it is not one.
void vector3(CopyRow& row, const nlohmann::json& j, const char* key, const char* sub = nullptr) {
  const nlohmann::json* v = nullptr;
  if (const auto it = j.find(key); it != j.end()) {
    v = &*it;
    if (sub) {
      const auto s = v->find(sub);
      v = s != v->end() ? &*s : nullptr;
    }
  }
  for (int k = 0; k < 3; ++k)
    if (v && v->is_array() && v->size() == 3 && (*v)[k].is_number())
      row.number((*v)[k].get<double>());
    else
      row.null();
}

}  // namespace

PgResultOr<Delivery> replicate(PgConnection& db, const FleetJob& job) {
  Delivery d;
  if (auto r = db.exec("BEGIN"); !r) return r.error();
  auto fail = [&](const std::string& why) -> PgResultOr<Delivery> {
    (void)db.exec("ROLLBACK");
    return "job " + std::to_string(job.job) + ": " + why;
  };
  const std::string id = std::to_string(job.job);
  const std::optional<std::string> result =
      job.result_json.empty() ? std::nullopt : std::optional<std::string>(job.result_json);
  auto up = db.exec(
      "INSERT INTO jobs(rig_id, job_id, state, reason, created, updated, schedule_name, spec, "
      "result, num_poses, num_readings) VALUES ($1, $2, $3, $4, to_timestamp($5), "
      "to_timestamp($6), $7, $8::jsonb, $9::jsonb, $10, $11) ON CONFLICT (rig_id, job_id) DO "
      "UPDATE SET state = excluded.state, reason = excluded.reason, created = excluded.created, "
      "updated = excluded.updated, schedule_name = excluded.schedule_name, spec = excluded.spec, "
      "result = excluded.result, num_poses = excluded.num_poses, "
      "num_readings = excluded.num_readings, replicated_at = now(), "
      "deliveries = jobs.deliveries + 1 RETURNING deliveries",
      {job.rig_id, id, job.state, job.reason, num(job.created_s), num(job.updated_s),
       job.schedule_name, job.spec_json, result, std::to_string(job.poses.size()),
       std::to_string(job.num_readings)});
  if (!up) return fail(up.error());
  d.deliveries = std::stoi(up.value().text(0, 0));
  // Replaced whole: an earlier delivery's rows (the job was resumed, or this is a redelivery)
  // go, in the same transaction.
  for (const char* table : {"poses", "readings", "calibrations", "comparisons"})
    if (auto r = db.exec(std::string("DELETE FROM ") + table + " WHERE rig_id = $1 AND job_id = $2",
                         {job.rig_id, id});
        !r)
      return fail(r.error());

  std::string pose_rows;
  {
    CopyRow row;
    for (const auto& p : job.poses) {
      row.text(job.rig_id).integer(job.job).text(p.sensor).text(p.session).text(p.phase);
      row.integer(p.pose);
      for (double v : p.target_deg) row.number(v);
      for (double v : p.actual_deg) row.number(v);
      for (double v : p.mean_nT) row.number(v);
      row.number(p.spread_nT).integer(p.samples).integer(p.rejected);
      row.number(p.t_start_s).number(p.t_end_s).text(p.flags).end(pose_rows);
    }
  }
  auto poses = db.copy_in(
      "COPY poses(rig_id, job_id, sensor, session, phase, pose, target_yaw_deg, "
      "target_pitch_deg, target_roll_deg, yaw_deg, pitch_deg, roll_deg, x_nt, y_nt, z_nt, "
      "spread_nt, samples, rejected, t_start_s, t_end_s, flags) FROM STDIN",
      pose_rows);
  if (!poses) return fail(poses.error());
  d.poses = poses.value();

  long after = 0;
  constexpr long kPage = 20000;
  auto readings = db.copy_in(
      "COPY readings(rig_id, job_id, seq, sensor, session, phase, pose, t_s, x_nt, y_nt, z_nt, "
      "rejected) FROM STDIN",
      [&](std::string& rows) {
        if (!job.readings) return false;
        const auto page = job.readings(after, kPage);
        CopyRow row;
        for (const auto& r : page) {
          row.text(job.rig_id).integer(job.job).integer(r.seq).text(r.sensor).text(r.session);
          row.text(r.phase).integer(r.pose).number(r.t_s);
          for (double v : r.field_nT) row.number(v);
          row.boolean(r.rejected).end(rows);
          after = r.seq;
        }
        return static_cast<long>(page.size()) == kPage;
      });
  if (!readings) return fail(readings.error());
  d.readings = readings.value();

  // Each sensor's calibrations (one row per session) and its Table 5.
  const auto parsed =
      nlohmann::json::parse(job.result_json.empty() ? "{}" : job.result_json, nullptr, false);
  std::string cal_rows;
  {
    CopyRow row;
    for (const auto& one : protocol::sensor_results(parsed, job.lone_sensor)) {
      const auto sessions = one.result->find("sessions");
      if (sessions == one.result->end() || !sessions->is_object()) continue;
      for (auto it = sessions->begin(); it != sessions->end(); ++it) {
        const nlohmann::json& fit = *it;
        if (!fit.is_object()) continue;
        row.text(job.rig_id).integer(job.job).text(one.sensor).text(it.key());
        if (one.serial.empty())
          row.null();
        else
          row.text(one.serial);
        const auto source = one.result->find("serial_source");
        if (source != one.result->end() && source->is_string())
          row.text(source->get<std::string>());
        else
          row.null();
        row.text(fit.value("method", ""));
        maybe_number(row, number_at(fit, "field_nT"));
        maybe_number(row, number_at(fit, "noise_nT"));
        maybe_number(row, number_at(fit, "residual_rms_nT"));
        maybe_number(row, number_at(fit, "poses"));
        const auto summary = fit.find("summary");
        if (summary != fit.end() && summary->contains("usable") &&
            (*summary)["usable"].is_boolean())
          row.boolean((*summary)["usable"].get<bool>());
        else
          row.null();
        vector3(row, fit, "offset_nT");
        vector3(row, fit, "sd", "offset_nT");
        if (fit.contains("matrix"))
          row.text(fit["matrix"].dump());
        else
          row.null();
        const auto sd = fit.find("sd");
        if (sd != fit.end() && sd->contains("matrix"))
          row.text((*sd)["matrix"].dump());
        else
          row.null();
        row.text(fit.dump()).end(cal_rows);
      }
    }
  }
  auto cals = db.copy_in(
      "COPY calibrations(rig_id, job_id, sensor, session, serial, serial_source, method, "
      "field_nt, noise_nt, residual_rms_nt, poses, usable, offset_x_nt, offset_y_nt, offset_z_nt, "
      "offset_sd_x_nt, offset_sd_y_nt, offset_sd_z_nt, matrix, matrix_sd, fit) FROM STDIN",
      cal_rows);
  if (!cals) return fail(cals.error());
  d.calibrations = cals.value();

  std::string comparison_rows;
  {
    CopyRow row;
    for (const auto& one : protocol::sensor_results(parsed, job.lone_sensor)) {
      const auto c = one.result->find("comparison");
      if (c == one.result->end() || !c->is_object()) continue;
      row.text(job.rig_id).integer(job.job).text(one.sensor);
      if (one.serial.empty())
        row.null();
      else
        row.text(one.serial);
      row.text(c->dump()).end(comparison_rows);
    }
  }
  auto comparisons = db.copy_in(
      "COPY comparisons(rig_id, job_id, sensor, serial, comparison) FROM STDIN", comparison_rows);
  if (!comparisons) return fail(comparisons.error());
  if (auto r = db.exec("COMMIT"); !r) return fail(r.error());
  return d;
}

}  // namespace magrig::fleet
