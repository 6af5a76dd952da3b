#pragma once
// One finished job of one rig, copied into the fleet's PostgreSQL in one transaction: its row,
// poses, every reading, and each sensor's calibrations and Table 5 from its result. Keyed by
// (rig_id, job_id) and replaced whole, so delivering it again (after a rig died between the
// server's commit and its own note of it) stores it once: the row's `deliveries` counts them.
#include <functional>
#include <string>
#include <vector>

#include "fleet/pg.hpp"

namespace magrig::fleet {

struct FleetPose {
  std::string sensor, session, phase;
  int pose = 0;                                                 // 0-based, as the rig's store
  double target_deg[3] = {0, 0, 0}, actual_deg[3] = {0, 0, 0};  // yaw, pitch, roll
  double mean_nT[3] = {0, 0, 0};
  double spread_nT = 0;
  int samples = 0, rejected = 0;
  double t_start_s = 0, t_end_s = 0;
  std::string flags;
};

struct FleetReading {
  long seq = 0;  // the rig store's order
  std::string sensor, session, phase;
  int pose = 0;
  double t_s = 0;
  double field_nT[3] = {0, 0, 0};
  bool rejected = false;
};

struct FleetJob {
  std::string rig_id;
  long job = 0;
  std::string state, reason, schedule_name;
  double created_s = 0, updated_s = 0;  // Unix seconds
  std::string spec_json, result_json;   // result empty until fitted
  std::vector<FleetPose> poses;
  long num_readings = 0;
  // The readings after `after_seq` (0: from the first), at most `limit`, in the store's order.
  std::function<std::vector<FleetReading>(long after_seq, long limit)> readings;
  // The sensor a result of one sensor is of (its top level carries no sensor id).
  std::string lone_sensor = "m0";
};

struct Delivery {
  long poses = 0, readings = 0, calibrations = 0;
  int deliveries = 0;  // how many times this job has now been delivered (1: the first)
};

PgResultOr<Delivery> replicate(PgConnection& db, const FleetJob& job);

}  // namespace magrig::fleet
