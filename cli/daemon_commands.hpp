#pragma once
// magrigctl's commands that talk to magrigd. Exit statuses (docs/api.md): 0 success; 1 the job
// ended failed / aborted / interrupted, or magrigd answered with an ERROR (code and message on
// stderr); 2 usage; 3 data that cannot be fitted (`fit`); 4 magrigd unreachable; 5 `wait` timed
// out.
#include <iosfwd>
#include <optional>
#include <string>
#include <vector>

#include "cli/calibration_command.hpp"
#include "cli/plan_command.hpp"

namespace magrig::cli {

struct SubmitArgs {
  std::string spec_file;
  std::string schedule;
  int count = 0;
  std::string validation;
  std::string sessions;  // comma-separated
  std::optional<int> samples_per_pose;
  std::optional<double> settle_s;
  std::string method;
  std::optional<double> reference_field_nT;
};

struct DaemonArgs {
  std::string socket;
  std::string tcp;         // HOST:PORT: the TCP listener instead of the socket
  std::string token_file;  // control over TCP: the token's file (api.tcp.token_file)
  bool json = false;
  long job = 0;
  double timeout_s = 0;  // wait: 0 = forever
  std::string session, phase;
  std::string sensor;  // result, calibration JOB, export: one sensor's (a job of several)
  bool raw = false;    // export: every reading instead of the pose means
  std::string output;  // report: -o FILE (else stdout)
  std::string serial;  // history: the unit's serial number
  SubmitArgs submit;
  CalibrationArgs calibration;  // `calibration JOB`
  PlanArgs plan;                // `plan --daemon`
};

int run_daemon_command(const std::string& command, const DaemonArgs& args, std::ostream& out,
                       std::ostream& err);

}  // namespace magrig::cli
