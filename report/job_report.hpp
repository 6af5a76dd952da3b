#pragma once
// The calibration report of a job: one self-contained HTML file that opens offline and prints —
// the job, sensor, site, operator and times; per session the parameters with their sd, the fit
// summary and warnings; the paper's Table 5; SVG plots of the residual per pose, the total field
// per pose before and after correction, the total field per validation attitude, the coverage
// of attitudes; and a rotatable 3-D view of the readings raw and corrected (three.js, inlined).
// Pure: the caller gathers the job and reads three.js.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "calib/types.hpp"

namespace magrig::report {

struct Reading {
  std::string session, phase;
  std::string sensor = "m0";  // its sensor's id (a fixture of several)
  Vec3 field_nT = Vec3::Zero();
  bool rejected = false;
};

struct ReportInput {
  nlohmann::json job;             // the JOB reply's body: job, state, spec, poses, result, …
  std::vector<Reading> readings;  // every stored reading (or a subsample), for the 3-D view
  nlohmann::json site;            // {field_nT?, inclination_deg, declination_deg}
  std::string three_js;           // three.min.js's text; empty: no 3-D view, and it says why
  std::string three_js_missing;   // why it is empty ("/usr/share/…: not found")
  std::string generator;          // "magrigd 0.1.0"
  double generated_unix_s = 0;
};

// At most this many readings go into the 3-D view (a subsample of every k-th beyond it): the file
// stays a few MB and the view responsive.
inline constexpr std::size_t kMaxReportPoints = 20000;

std::string render_report(const ReportInput& input);

}  // namespace magrig::report
