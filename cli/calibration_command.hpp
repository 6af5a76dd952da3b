#pragma once
// `magrigctl calibration`: a fitted calibration in the form a consumer reads (ArduPilot, PX4, a C
// header, MATLAB, YAML, JSON), from a job's result or from `magrigctl fit --json`'s output.
// `magrigctl apply`: a calibration applied to a CSV of readings.
#include <iosfwd>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace magrig::cli {

struct CalibrationArgs {
  std::string format = "json";
  std::optional<std::string> units;
  std::optional<int> instance;
  std::string name = "magrig_cal";  // the C header's identifiers
  std::string output;               // -o FILE; empty: stdout
  std::string fit_file;             // --fit FILE.json instead of a job
  std::string session;              // with a job that has both sessions' fits
};

// Writes `fit` (a calibration object, docs/api.md) in args.format. Exit status: 0 written
// (notes on stderr), 2 usage or input error, 3 the format cannot hold this calibration.
int write_calibration(const nlohmann::json& fit, const std::string& source,
                      const CalibrationArgs& args, std::ostream& out, std::ostream& err);
// The offline form: args.fit_file holds the calibration object.
int run_calibration_file(const CalibrationArgs& args, std::ostream& out, std::ostream& err);
// From a job's result (the JOB reply's `result`, or one sensor's of it: `sensor` its id, "" for
// the top level): picks the session; the source names the job, the sensor and its serial.
int write_job_calibration(long job, const std::string& sensor, const nlohmann::json& result,
                          const CalibrationArgs& args, std::ostream& out, std::ostream& err);

struct ApplyArgs {
  std::string calibration;  // magrig's JSON export, or a calibration object
  std::string file;         // readings: bx_nT,by_nT,bz_nT (sample CSV's vector form)
  std::string output;       // empty: stdout
};

// Copies the CSV with corrected_bx_nT, corrected_by_nT, corrected_bz_nT, corrected_total_nT
// appended to each row. Exit status: 0, 2 usage or input error.
int run_apply(const ApplyArgs& args, std::ostream& out, std::ostream& err);

}  // namespace magrig::cli
