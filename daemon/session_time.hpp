#pragma once
// The rig of the configuration as the planner and the time model see it (reach, motion, the
// instrument's rate), and a job's predicted session time: what SUBMIT, PLAN and the job's
// result report, so that the measured time can be held against it (issue 12).
#include <nlohmann/json.hpp>
#include <vector>

#include "calib/pose_order.hpp"
#include "calib/pose_planner.hpp"
#include "config/daemon_config.hpp"
#include "daemon/job_spec.hpp"

namespace magrig::daemon {

// A plan request for this rig at this site: the configured axes' reach and the site's field
// direction; count, model and criterion as PlanRequest's defaults.
PlanRequest rig_plan_request(const config::DaemonConfig& config);
RigMotion rig_motion(const config::DaemonConfig& config);
// Readings per second of the instrument: `delivered_hz` (what its bursts in this daemon took,
// Runner::delivered_rate_hz()) once known, else the configuration's (HMR2300 rate_sps; an
// ASCII-line instrument's magnetometer.sample_rate_hz), which a polled instrument can beat
// several times over.
double sample_rate_hz(const config::DaemonConfig& config, double delivered_hz = 0);
SessionTiming session_timing(const JobSpec& spec, const config::DaemonConfig& config,
                             double delivered_hz = 0);

// One session of the job from `start` (where the table stands when it begins): its
// calibration, then its validation attitudes, in the spec's order.
SessionTime predict_session_time(const JobSpec& spec, const config::DaemonConfig& config,
                                 const Attitude& start, double delivered_hz = 0);
// Every session of the job: the first from `start`, each next one from where the last ended.
// {"<session>": {moves, settle, readings, total}, ...}, seconds; operator steps excluded.
nlohmann::json predict_job_time(const JobSpec& spec, const config::DaemonConfig& config,
                                const Attitude& start, double delivered_hz = 0);

}  // namespace magrig::daemon
