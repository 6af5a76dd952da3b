#include "cli/fit_command.hpp"

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <set>

#include "calib/calibration.hpp"
#include "calib/large_buffer.hpp"
#include "calib/mount_presets.hpp"
#include "calib/pose_grouping.hpp"
#include "calib/sample_csv.hpp"
#include "protocol/fit_json.hpp"

namespace magrig::cli {
namespace {

constexpr int kExitInput = 2;
constexpr int kExitUnfittable = 3;
constexpr int kExitNotUsable = 4;  // fitted, printed, but a sanity bound failed

std::string f(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

std::string vec(const Vec3& v, const char* format = "%10.2f") {
  // Appended one by one: GCC 12 at -O2 reports a false -Wrestrict for "[" + f(…) + ….
  std::string out = "[";
  for (int k = 0; k < 3; ++k) out += f(format, v[k]);
  out += " ]";
  return out;
}

void print_table(const Calibration& c, std::ostream& out) {
  out << "method            " << to_string(c.method) << "\n";
  if (!c.model_choice.empty()) out << "model_choice      " << c.model_choice << "\n";
  out << "poses / samples   " << c.num_poses << " / " << c.num_samples << "\n";
  out << "offset_nT         " << vec(c.offset_nT);
  if (c.sd.available) out << "  sd " << vec(c.sd.offset_nT, "%7.2f");
  out << "\n";
  for (int r = 0; r < 3; ++r)
    out << (r == 0 ? "matrix            " : "                  ")
        << vec(c.matrix.row(r).transpose(), "%10.6f") << "\n";
  out << "field_nT          " << f("%.2f", c.field_nT);
  if (c.field_convention == FieldConvention::reference)
    out << "  (reference: the magnitude was supplied, not measured)\n";
  else
    out << (c.sd.available ? "  sd " + f("%.2f", c.sd.field_nT) : std::string()) +
               "  (det1: det W = 1, the geometric mean of the semi-axes; a convention, not a "
               "measurement)\n";
  if (c.vector) {
    out << "field_vector_nT   " << vec(c.vector->field_vector_nT)
        << "  (lab: x north, y east, z down)\n";
    out << "inclination_deg   " << f("%.4f", c.vector->inclination_deg);
    if (c.sd.available) out << "  sd " << f("%.4f", c.sd.inclination_deg);
    out << "\ndeclination_deg   " << f("%.3f", c.vector->declination_deg)
        << "  (from the turntable's yaw zero)\n";
    out << "misalignment_deg  " << vec(c.vector->misalignment_deg, "%8.3f")
        << "  (about sensor x, y, z)\n";
    const auto mount = zyx_angles_deg(c.vector->mount_rotation.transpose());
    out << "mount_deg         yaw " << f("%.3f", mount.yaw_deg) << ", pitch "
        << f("%.3f", mount.pitch_deg) << ", roll " << f("%.3f", mount.roll_deg) << "  sd "
        << vec(c.vector->mount_sd_deg, " %.4f") << "  (v_table = R·v_sensor)\n";
  }
  out << "residual_nT       rms " << f("%.2f", c.residual_rms_nT) << ", max "
      << f("%.2f", c.residual_max_nT) << "\n";
  out << "noise_nT          " << f("%.2f", c.noise_nT) << " per axis (" << c.noise_source << ")\n";
  out << "summary           " << c.summary.brief() << "\n";
  for (const auto& w : c.warnings) out << "warning [" << w.code << "]: " << w.message << "\n";
}

}  // namespace

int run_fit(const FitArgs& args, std::ostream& out, std::ostream& err) {
  const auto method = parse_method(args.method);
  if (!method) {
    err << "magrigctl fit: --method " << args.method
        << ": unknown (use paper, sphere, diagonal, ellipsoid, vector or auto)\n";
    return kExitInput;
  }
  std::optional<SessionKind> session;
  if (args.session) {
    session = parse_session(*args.session);
    if (!session) {
      err << "magrigctl fit: --session " << *args.session << ": use without_iron or with_iron\n";
      return kExitInput;
    }
  }
  std::vector<std::pair<std::string, std::string>> filters;
  for (const auto& s : args.selections) {
    const auto eq = s.find('=');
    if (eq == std::string::npos || eq == 0) {
      err << "magrigctl fit: --select " << s << ": expected COLUMN=VALUE\n";
      return kExitInput;
    }
    filters.emplace_back(s.substr(0, eq), s.substr(eq + 1));
  }
  if (args.sensor) filters.emplace_back("sensor", *args.sensor);
  std::ifstream in(args.file, std::ios::binary);
  if (!in) {
    err << "magrigctl fit: " << args.file << ": cannot open: " << std::strerror(errno) << "\n";
    return kExitInput;
  }
  // Read a line at a time: memory in proportion to the poses, not the readings, when rows name
  // their pose (the rows of one pose become one observation); else one observation per row.
  SampleCsvParser parser(args.file);
  PoseGrouper grouper;
  std::vector<Observation> obs;
  {
    // Room for a row of every 16 bytes of the file, reserved and not touched: a vector that
    // doubled as it grew would hold two copies of 10⁶ readings at the moment it moved them.
    std::error_code ec;
    const auto bytes = std::filesystem::file_size(args.file, ec);
    if (!ec)
      reserve_large(obs, static_cast<size_t>(std::min<std::uintmax_t>(bytes / 16, 1u << 26)));
  }
  std::set<std::string> sessions_seen, phases_seen, sensors_seen;
  bool filters_checked = false, grouped = false;
  std::string line, key;
  while (std::getline(in, line)) {
    auto row = parser.line(line);
    if (!row) {
      err << "magrigctl fit: " << row.error().message << "\n";
      return kExitInput;
    }
    if (!*row) continue;
    if (!filters_checked) {
      for (const auto& [column, value] : filters)
        if (!parser.cell(column)) {
          err << "magrigctl fit: "
              << (args.sensor && column == "sensor" ? "--sensor" : "--select " + column)
              << ": the file has no " << (column == "sensor" ? "sensor" : "such") << " column\n";
          return kExitInput;
        }
      if (*method == Method::vector && parser.scalar_form()) {
        err << "magrigctl fit: " << args.file
            << ": the vector method needs field vectors and attitudes; this file has total "
               "field only\n";
        return kExitInput;
      }
      grouped = parser.cell("pose").has_value();
      filters_checked = true;
    }
    bool keep = true;
    for (const auto& [column, value] : filters) keep = keep && *parser.cell(column) == value;
    if (session && (*row)->session != session) keep = false;
    if (!keep) continue;
    const std::string_view session_text =
        (*row)->session ? to_string(*(*row)->session) : std::string_view();
    if ((*row)->session && sessions_seen.size() < 2) sessions_seen.emplace(session_text);
    const auto phase = parser.cell("phase");
    if (phase && phases_seen.size() < 2) phases_seen.emplace(*phase);
    const auto sensor = parser.cell("sensor");
    if (sensor && sensors_seen.size() < 2) sensors_seen.emplace(*sensor);
    if (!grouped) {
      obs.push_back((*row)->observation);
      continue;
    }
    key.assign(session_text);
    key += '\x1f';
    if (phase) key += *phase;
    key += '\x1f';
    key += std::to_string((*row)->observation.pose);
    if (sensor) (key += '\x1f') += *sensor;
    if (auto why = grouper.add(key, (*row)->observation, (*row)->line)) {
      err << "magrigctl fit: " << args.file << ":" << (*row)->line << ": " << *why << "\n";
      return kExitInput;
    }
  }
  if (in.bad()) {
    err << "magrigctl fit: " << args.file << ": read error: " << std::strerror(errno) << "\n";
    return kExitInput;
  }
  if (auto e = parser.finish()) {
    err << "magrigctl fit: " << e->message << "\n";
    return kExitInput;
  }
  if (grouped) obs = grouper.poses();
  if (sessions_seen.size() > 1) {
    err << "magrigctl fit: " << args.file
        << ": the rows hold both sessions (without_iron and with_iron); choose one with "
           "--session\n";
    return kExitInput;
  }
  if (sensors_seen.size() > 1) {
    err << "magrigctl fit: " << args.file << ": the rows hold more than one sensor (at least "
        << *sensors_seen.begin() << " and " << *sensors_seen.rbegin()
        << "; each has errors of its own); choose one with --sensor ID\n";
    return kExitInput;
  }
  if (phases_seen.size() > 1) {
    err << "magrigctl fit: " << args.file
        << ": the rows hold more than one phase (calibration and validation poses share pose "
           "numbers); choose one with --select phase=calibration\n";
    return kExitInput;
  }
  if (obs.empty()) {
    err << "magrigctl fit: " << args.file << ": no rows "
        << (filters.empty() && !session ? "" : "match the selection ") << "to fit\n";
    return kExitInput;
  }
  FitOptions options;
  options.method = *method;
  options.reference_field_nT = args.reference_field_nT;
  options.resolution_nT = args.resolution_nT;
  options.expected_field_nT = args.site_field_nT;
  if (args.reach_deg) options.reachable = AttitudeLimits{*args.reach_deg, *args.reach_deg};
  options.site_inclination_deg = args.inclination_deg;
  if (auto why = options.validate()) {
    err << "magrigctl fit: " << *why << "\n";
    return kExitInput;
  }
  auto cal = fit(obs, options);
  if (!cal) {
    const bool input = cal.error().code == Errc::bad_input || cal.error().code == Errc::unsupported;
    err << "magrigctl fit: " << args.file << ": " << cal.error().message << "\n";
    return input ? kExitInput : kExitUnfittable;
  }
  if (args.json)
    out << protocol::to_json(*cal).dump() << "\n";
  else
    print_table(*cal, out);
  if (!cal->summary.usable) {
    for (const auto& why : cal->summary.reasons)
      err << "magrigctl fit: " << args.file << ": not usable: " << why << "\n";
    return kExitNotUsable;
  }
  return 0;
}

}  // namespace magrig::cli
