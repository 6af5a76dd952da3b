#pragma once
// `magrigctl plan`: optimal attitudes for a rig, ordered, with their predicted sd and session
// time beside paper-18's and today's generated set's. Offline the rig is described by options;
// with --daemon, magrigd's PLAN answers for the rig in its configuration.
#include <iosfwd>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace magrig::cli {

struct PlanArgs {
  int count = 18;
  std::string criterion = "d";
  std::string model = "ellipsoid";
  std::string yaw = "0:360", pitch = "-60:60", roll = "-60:60";  // MIN:MAX, degrees
  double inclination_deg = 57.4, declination_deg = -6.5;         // the seed's laboratory
  double rate_deg_per_s = 10, acceleration_deg_per_s2 = 20;      // every axis
  // Per pose; unset: 0.5 s, 10 readings, none discarded offline, the daemon's own with --daemon.
  std::optional<double> settle_s;
  std::optional<int> samples;
  std::optional<int> discard;
  double sample_rate_hz = 10;
  double in_position_s = 0;  // the controller's, after each move
  int restarts = 8;
  bool json = false;
  bool daemon = false;  // ask magrigd (PLAN) for the rig in its configuration
};

// Offline. Exit status: 0 planned, 2 usage or input error, 3 the reach cannot determine the model.
int run_plan(const PlanArgs& args, std::ostream& out, std::ostream& err);

// The PLAN request for these arguments (count, criterion, model, restarts, and the per-pose
// timing when given).
nlohmann::json plan_message(const PlanArgs& args);
// A PLAN reply (or run_plan's JSON), as the table people read.
void print_plan(const nlohmann::json& reply, std::ostream& out);

}  // namespace magrig::cli
