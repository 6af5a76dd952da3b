#include "cli/calibration_command.hpp"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <sstream>

#include "calib/sample_csv.hpp"
#include "cli/output_file.hpp"
#include "protocol/calibration_formats.hpp"

namespace magrig::cli {
namespace {

constexpr int kExitInput = 2, kExitUnsupported = 3;

std::optional<std::string> read_file(const std::string& path, std::string& text) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return path + ": cannot open: " + std::strerror(errno);
  std::stringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return path + ": read error: " + std::strerror(errno);
  text = ss.str();
  return std::nullopt;
}

// A JSON file for `command`; nullopt after saying why on err.
std::optional<nlohmann::json> read_json(const std::string& path, const char* command,
                                        std::ostream& err) {
  std::string text;
  if (auto e = read_file(path, text)) {
    err << "magrigctl " << command << ": " << *e << "\n";
    return std::nullopt;
  }
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    err << "magrigctl " << command << ": " << path << ": not JSON: " << e.what() << "\n";
    return std::nullopt;
  }
}

std::optional<protocol::CalibrationForExport> load_calibration(const std::string& path,
                                                               const char* command,
                                                               std::ostream& err) {
  const auto j = read_json(path, command, err);
  if (!j) return std::nullopt;
  auto c = protocol::calibration_from_json(*j, path);
  if (!c) {
    err << "magrigctl " << command << ": " << c.error().message << "\n";
    return std::nullopt;
  }
  return *c;
}

}  // namespace

int write_calibration(const nlohmann::json& fit, const std::string& source,
                      const CalibrationArgs& args, std::ostream& out, std::ostream& err) {
  const auto format = protocol::parse_calibration_format(args.format);
  if (!format) {
    err << "magrigctl calibration: --format " << args.format
        << ": use json, yaml, ardupilot, px4, c-header or matlab\n";
    return kExitInput;
  }
  protocol::ExportOptions options;
  options.format = *format;
  options.instance = args.instance;
  options.c_prefix = args.name;
  if (args.units) {
    options.unit = protocol::parse_field_unit(*args.units);
    if (!options.unit) {
      err << "magrigctl calibration: --units " << *args.units << ": use nT, uT, mG or G\n";
      return kExitInput;
    }
  }
  auto calibration = protocol::calibration_from_json(fit, source);
  if (!calibration) {
    err << "magrigctl calibration: " << calibration.error().message << "\n";
    return kExitInput;
  }
  auto exported = protocol::export_calibration(*calibration, options);
  if (!exported) {
    err << "magrigctl calibration: " << exported.error().message << "\n";
    return exported.error().code == Errc::unsupported ? kExitUnsupported : kExitInput;
  }
  Output o(args.output, out);
  if (auto e = o.open_error()) {
    err << "magrigctl calibration: " << *e << "\n";
    return kExitInput;
  }
  o.stream() << exported->text;
  if (auto e = o.commit()) {
    err << "magrigctl calibration: " << *e << "\n";
    return kExitInput;
  }
  for (const auto& note : exported->notes) err << "magrigctl calibration: note: " << note << "\n";
  return 0;
}

int run_calibration_file(const CalibrationArgs& args, std::ostream& out, std::ostream& err) {
  const auto j = read_json(args.fit_file, "calibration", err);
  if (!j) return kExitInput;
  return write_calibration(*j, args.fit_file, args, out, err);
}

int write_job_calibration(long job, const std::string& sensor, const nlohmann::json& result,
                          const CalibrationArgs& args, std::ostream& out, std::ostream& err) {
  const auto sessions = result.value("sessions", nlohmann::json::object());
  if (!sessions.is_object())  // magrigd's reply, not the user's input: an unusable daemon
    throw nlohmann::json::type_error::create(
        302, std::string("the result's sessions are ") + sessions.type_name() + ", not an object",
        &sessions);
  std::string session = args.session;
  if (session.empty()) {
    if (sessions.size() > 1) {
      err << "magrigctl calibration: job " << job
          << " has fits of both sessions; choose one with --session without_iron or "
             "--session with_iron\n";
      return kExitInput;
    }
    if (sessions.size() == 1) session = sessions.begin().key();
  }
  if (session.empty() || !sessions.contains(session)) {
    err << "magrigctl calibration: job " << job << " has no fit"
        << (session.empty() ? "" : " of session " + session);
    const auto errors = result.value("fit_errors", nlohmann::json::object());
    if (!session.empty() && errors.contains(session))
      err << " (" << errors[session].value("code", "") << ": "
          << errors[session].value("message", "") << ")";
    err << "\n";
    return kExitInput;
  }
  // Where it came from, with the unit it is for: the sensor's id in the job and its serial.
  std::string source = "magrigd job " + std::to_string(job);
  if (!sensor.empty()) source += ", sensor " + sensor;
  if (result.contains("serial") && result["serial"].is_string())
    source += ", serial " + result["serial"].get<std::string>();
  return write_calibration(sessions[session], source + ", session " + session, args, out, err);
}

int run_apply(const ApplyArgs& args, std::ostream& out, std::ostream& err) {
  const auto cal = load_calibration(args.calibration, "apply", err);
  if (!cal) return kExitInput;
  std::ifstream in(args.file, std::ios::binary);
  if (!in) {
    err << "magrigctl apply: " << args.file << ": cannot open: " << std::strerror(errno) << "\n";
    return kExitInput;
  }
  Output o(args.output, out);
  if (auto e = o.open_error()) {
    err << "magrigctl apply: " << *e << "\n";
    return kExitInput;
  }
  SampleCsvParser parser(args.file);
  std::string line;
  char buf[160];
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const bool had_header = parser.has_header();
    auto row = parser.line(line);
    if (!row) {
      err << "magrigctl apply: " << row.error().message << "\n";
      return kExitInput;
    }
    if (!*row) {
      if (!had_header && parser.has_header()) {
        if (parser.scalar_form()) {
          err << "magrigctl apply: " << args.file
              << ": needs the readings as vectors (columns bx_nT, by_nT, bz_nT); this file has "
                 "total field only\n";
          return kExitInput;
        }
        o.stream() << line
                   << ",corrected_bx_nT,corrected_by_nT,corrected_bz_nT,corrected_total_nT\n";
      } else {
        o.stream() << line << "\n";  // comments and blank lines as they were
      }
      continue;
    }
    const Vec3 c = cal->matrix * ((*row)->observation.field_nT - cal->offset_nT);
    std::snprintf(buf, sizeof buf, ",%.3f,%.3f,%.3f,%.3f", c[0], c[1], c[2], c.norm());
    o.stream() << line << buf << "\n";
  }
  if (in.bad()) {
    err << "magrigctl apply: " << args.file << ": read error: " << std::strerror(errno) << "\n";
    return kExitInput;
  }
  if (auto e = parser.finish()) {
    err << "magrigctl apply: " << e->message << "\n";
    return kExitInput;
  }
  if (auto e = o.commit()) {
    err << "magrigctl apply: " << *e << "\n";
    return kExitInput;
  }
  return 0;
}

}  // namespace magrig::cli
