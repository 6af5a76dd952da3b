// Adaptive sessions (spec.stop_when, issue 12): after the start, a fit after each pose of the
// calibration phase, on the runner's thread (never the socket's); the next attitude is the one
// that most reduces the offset's variance given the attitudes measured so far; the session
// stops when every axis' offset sd is at most the target or the pose budget is spent.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>

#include "calib/adaptive_design.hpp"
#include "daemon/runner.hpp"
#include "daemon/session_time.hpp"

namespace magrig::daemon {

Runner::AdaptiveStep Runner::adaptive_step(long id, const std::string& session,
                                           const JobSpec& spec) {
  // The first sensor still answering decides (every sensor is measured at the attitudes it
  // chooses).
  std::vector<Observation> obs;
  for (const auto& p : store_.poses(id, sensors_[lead_sensor()]->id()))
    if (p.session == session && p.phase == Phase::calibration) obs.push_back(observation_of(p));
  PlanRequest planning = rig_plan_request(config_);
  planning.model = spec.method;
  liveness_.busy_for(std::chrono::seconds(60));  // a fit of the session's poses is bounded
  const auto d =
      adaptive_decision(obs, fit_options(spec), planning,
                        StopRule{spec.stop_when->offset_sd_nT, spec.stop_when->max_poses});
  liveness_.beat();
  AdaptiveStep step;
  step.next = d.next;
  nlohmann::json& o = step.outcome;
  o = {{"poses", obs.size()},
       {"target_offset_sd_nT", spec.stop_when->offset_sd_nT},
       {"max_poses", spec.stop_when->max_poses},
       {"reason", d.reason}};
  if (d.offset_sd_nT) {
    o["offset_sd_nT"] = protocol::vec_json(*d.offset_sd_nT);
    o["noise_nT"] = d.noise_nT;
  } else {
    o["offset_sd_nT"] = nullptr;
  }
  if (!d.fit_note.empty()) o["note"] = d.fit_note;
  return step;
}

void Runner::note_adaptive_stop(const std::string& session, const nlohmann::json& outcome,
                                const JobSpec& spec) {
  adaptive_outcomes_[session] = outcome;
  // The job's pose count held the budget until now: it holds the poses measured from here.
  std::lock_guard lock(mutex_);
  progress_.poses_total -= spec.stop_when->max_poses - outcome["poses"].get<int>();
}

std::optional<Runner::JobFailure> Runner::run_adaptive(long id, const std::string& session,
                                                       const JobSpec& spec, int first_pose) {
  int k = first_pose;
  for (const auto& p : store_.poses(id))  // a resumed session goes on after its last pose
    if (p.session == session && p.phase == Phase::calibration) k = std::max(k, p.pose + 1);
  while (true) {
    auto step = adaptive_step(id, session, spec);
    nlohmann::json event = step.outcome;
    event["event"] = "adaptive";
    event["job"] = id;
    event["session"] = session;
    if (step.next) event["next_attitude_deg"] = protocol::attitude_json(*step.next);
    emit(event);
    if (!step.next) {
      spdlog::info("{}: adaptive calibration stopped after {} poses: {}", session,
                   step.outcome["poses"].get<int>(), step.outcome["reason"].get<std::string>());
      note_adaptive_stop(session, step.outcome, spec);
      return std::nullopt;
    }
    set_progress([&](Progress& p) {
      p.state = JobState::running;
      p.session = session;
      p.prompt.clear();
      p.phase = Phase::calibration;
      p.pose = k + 1;
      p.num_poses = spec.stop_when->max_poses;
    });
    if (auto f =
            measure_pose(id, session, Phase::calibration, k, *step.next, spec, active_sensors()))
      return f;
    {
      std::lock_guard lock(mutex_);
      ++progress_.poses_done;
      ++progress_.measured_this_run;
    }
    if (abort_) return aborted();
    ++k;
  }
}

}  // namespace magrig::daemon
