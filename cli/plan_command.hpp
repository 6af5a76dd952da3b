#pragma once
// `magrigctl plan`: optimal attitudes for a rig, ordered, with their predicted sd and session
// time beside paper-18's and today's generated set's. Offline: the rig is described by options.
#include <iosfwd>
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
  double settle_s = 0.5;
  int samples = 10;
  int discard = 0;
  double sample_rate_hz = 10;
  int restarts = 8;
  bool json = false;
};

// Exit status: 0 planned, 2 usage or input error, 3 the reach cannot determine the model.
int run_plan(const PlanArgs& args, std::ostream& out, std::ostream& err);

}  // namespace magrig::cli
