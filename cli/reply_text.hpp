#pragma once
// magrigctl's text for people: a job, its result (fits and Table 5) and events, from magrigd's
// replies. A reply whose fields have other types than docs/api.md's throws nlohmann's
// type_error, which run_daemon_command turns into "unusable daemon" (exit 4).
#include <iosfwd>
#include <nlohmann/json.hpp>
#include <string>

namespace magrig::cli {

// The fits, each session's fit error, and Table 5 of a job's result.
void print_result(const nlohmann::json& result, std::ostream& out);
// A JOB reply: state, schedule, poses and readings stored, and the result when there is one.
void print_job(const nlohmann::json& job, std::ostream& out);
// One event as a line (magrigctl watch without --json).
std::string human_event(const nlohmann::json& event);

}  // namespace magrig::cli
