#pragma once
// A job's states by name, shared by the runner, the store and magrigctl: the strings are
// docs/api.md's and the store's, written and read only through these.
#include <array>
#include <optional>
#include <string_view>

namespace magrig::protocol {

enum class JobState {
  queued,             // waiting for the runner (also after RESUME)
  running,            // moving, settling, sampling
  awaiting_operator,  // an operator step (the block mounted or removed) waits for CONFIRM
  fitting,            // every pose measured; the fits and Table 5
  done,
  failed,       // a fault or an error, named in the reason; RESUME goes on
  aborted,      // ABORT or an e-stop; RESUME goes on
  interrupted,  // magrigd stopped or died during it; RESUME goes on with the next pose
};

constexpr std::string_view to_string(JobState s) {
  switch (s) {
    case JobState::queued:
      return "queued";
    case JobState::running:
      return "running";
    case JobState::awaiting_operator:
      return "awaiting_operator";
    case JobState::fitting:
      return "fitting";
    case JobState::done:
      return "done";
    case JobState::failed:
      return "failed";
    case JobState::aborted:
      return "aborted";
    case JobState::interrupted:
      return "interrupted";
  }
  return "?";
}

inline constexpr std::array<JobState, 8> kJobStates = {
    JobState::queued, JobState::running, JobState::awaiting_operator, JobState::fitting,
    JobState::done,   JobState::failed,  JobState::aborted,           JobState::interrupted};

constexpr std::optional<JobState> parse_job_state(std::string_view name) {
  for (JobState s : kJobStates)
    if (to_string(s) == name) return s;
  return std::nullopt;
}

// This run of the job is over (it may still be resumed unless done).
constexpr bool run_ended(JobState s) {
  return s == JobState::done || s == JobState::failed || s == JobState::aborted ||
         s == JobState::interrupted;
}

}  // namespace magrig::protocol
