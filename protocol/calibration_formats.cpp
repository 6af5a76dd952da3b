#include "protocol/calibration_formats.hpp"

#include <cctype>
#include <cmath>
#include <cstdio>

#include "calib/polar.hpp"

namespace magrig::protocol {
namespace {

using nlohmann::json;

constexpr std::string_view kFormatName = "magrig-calibration";
constexpr int kFormatVersion = 1;

// A real number that every consumer reads as one: always a point (YAML 1.1, as PyYAML reads it,
// takes "1e-05" for a string; C takes "1f" for an error), `digits` significant digits.
std::string real(double v, int digits) {
  char b[48];
  std::snprintf(b, sizeof b, "%.*g", digits, v);
  std::string s = b;
  if (s.find('.') == std::string::npos) {
    const auto e = s.find('e');
    s.insert(e == std::string::npos ? s.size() : e, ".0");
  }
  return s;
}
constexpr int kDouble = 17, kFloat = 9;  // digits that keep a double, a float exactly

std::string list(const Vec3& v, int digits, const char* sep = ", ") {
  return real(v[0], digits) + sep + real(v[1], digits) + sep + real(v[2], digits);
}

std::string unit_key(const char* stem, FieldUnit u) {
  return std::string(stem) + "_" + std::string(to_string(u));
}

// The lines every text form starts with, for a comment leader.
std::string preamble(const CalibrationForExport& c, std::string_view lead) {
  std::string out;
  auto line = [&](const std::string& text) {
    out += lead;
    out += text;
    out += "\n";
  };
  line("magrig calibration: " + c.source);
  line("method " + c.method + ", field " + real(c.field_nT, 8) + " nT (" + c.field_convention +
       "), residual rms " + real(c.residual_rms_nT, 4) + " nT");
  if (!c.warnings.empty()) {
    std::string w = "fit warnings:";
    for (const auto& code : c.warnings) w += " " + code;
    line(w);
  }
  return out;
}

Result<Vec3> vec3(const json& j, const std::string& key, const std::string& source) {
  if (!j.contains(key)) return make_error(Errc::bad_input, source + ": no `" + key + "`");
  const auto& a = j[key];
  if (!a.is_array() || a.size() != 3)
    return make_error(Errc::bad_input, source + ": `" + key + "` must be an array of 3 numbers");
  Vec3 v;
  for (int k = 0; k < 3; ++k) {
    if (!a[k].is_number())
      return make_error(Errc::bad_input,
                        source + ": `" + key + "`[" + std::to_string(k) + "] is not a number");
    v[k] = a[k].get<double>();
  }
  if (!v.allFinite()) return make_error(Errc::bad_input, source + ": `" + key + "` is not finite");
  return v;
}

Result<Mat3> mat3(const json& j, const std::string& source) {
  if (!j.contains("matrix") || !j["matrix"].is_array() || j["matrix"].size() != 3)
    return make_error(Errc::bad_input, source + ": `matrix` must be 3 rows of 3 numbers");
  Mat3 m;
  for (int r = 0; r < 3; ++r) {
    const auto& a = j["matrix"][r];
    if (!a.is_array() || a.size() != 3)
      return make_error(Errc::bad_input,
                        source + ": `matrix`[" + std::to_string(r) + "] must be 3 numbers");
    for (int k = 0; k < 3; ++k) {
      if (!a[k].is_number())
        return make_error(Errc::bad_input, source + ": `matrix`[" + std::to_string(r) + "][" +
                                               std::to_string(k) + "] is not a number");
      m(r, k) = a[k].get<double>();
    }
  }
  if (!m.allFinite()) return make_error(Errc::bad_input, source + ": `matrix` is not finite");
  return m;
}

std::string with_unit(FieldUnit u) {
  return "corrected = matrix * (raw - offset), raw and offset in " + std::string(to_string(u));
}

json as_json(const CalibrationForExport& c, FieldUnit u) {
  const double s = nT_per(u);  // divided by: x / 1000 is rounded once, x · 0.001 twice
  json j{{"format", kFormatName},
         {"version", kFormatVersion},
         {"source", c.source},
         {"method", c.method},
         {"unit", to_string(u)},
         {"formula", with_unit(u)},
         {unit_key("offset", u), {c.offset_nT[0] / s, c.offset_nT[1] / s, c.offset_nT[2] / s}},
         {"matrix", json::array()},
         {unit_key("field", u), c.field_nT / s},
         {"field_convention", c.field_convention},
         {"residual_rms_nT", c.residual_rms_nT},
         {"warnings", c.warnings}};
  for (int r = 0; r < 3; ++r)
    j["matrix"].push_back({c.matrix(r, 0), c.matrix(r, 1), c.matrix(r, 2)});
  if (c.offset_sd_nT)
    j[unit_key("offset_sd", u)] = {(*c.offset_sd_nT)[0] / s, (*c.offset_sd_nT)[1] / s,
                                   (*c.offset_sd_nT)[2] / s};
  if (!c.sensor.is_null()) j["sensor"] = c.sensor;
  return j;
}

std::string as_yaml(const CalibrationForExport& c, FieldUnit u) {
  const double s = nT_per(u);
  std::string out = preamble(c, "# ");
  // Strings as JSON strings: YAML's double-quoted scalars read them the same.
  auto str = [](const std::string& t) { return json(t).dump(); };
  out += "format: " + std::string(kFormatName) + "\n";
  out += "version: " + std::to_string(kFormatVersion) + "\n";
  out += "source: " + str(c.source) + "\n";
  out += "method: " + c.method + "\n";
  out += "unit: " + std::string(to_string(u)) + "\n";
  out += "formula: " + str(with_unit(u)) + "\n";
  out += unit_key("offset", u) + ": [" + list(c.offset_nT / s, kDouble) + "]\n";
  if (c.offset_sd_nT)
    out += unit_key("offset_sd", u) + ": [" + list(*c.offset_sd_nT / s, kDouble) + "]\n";
  out += "matrix:\n";
  for (int r = 0; r < 3; ++r) out += "  - [" + list(c.matrix.row(r).transpose(), kDouble) + "]\n";
  out += unit_key("field", u) + ": " + real(c.field_nT / s, kDouble) + "\n";
  out += "field_convention: " + c.field_convention + "\n";
  out += "residual_rms_nT: " + real(c.residual_rms_nT, kDouble) + "\n";
  out += "warnings: " + json(c.warnings).dump() + "\n";
  if (!c.sensor.is_null()) out += "sensor: " + c.sensor.dump() + "\n";
  return out;
}

// ArduPilot and PX4 hold a symmetric matrix: the symmetric factor of W, and a note when that
// drops a rotation that matters.
Result<Mat3> symmetric_for(const CalibrationForExport& c, std::string_view consumer,
                           std::vector<std::string>& notes) {
  const auto polar = polar_decomposition(c.matrix);
  if (!polar)
    return make_error(Errc::unsupported, std::string(consumer) +
                                             " needs a matrix with a positive determinant; "
                                             "this one has det " +
                                             real(c.matrix.determinant(), 6));
  if (polar->rotation_deg > 0.01) {
    char deg[32];
    std::snprintf(deg, sizeof deg, "%.2f", polar->rotation_deg);
    notes.push_back(std::string(consumer) + " holds a symmetric matrix: the fit's rotation of " +
                    deg +
                    "° (the sensor axes against the turntable) is left out; the total field "
                    "is unchanged, the corrected vector is turned by that rotation");
  }
  return polar->symmetric;
}

// The mounting a vector fit measured, as the firmware's nearest preset: a comment line saying
// what is left over, and a note when that is more than the fit can call zero.
void mounting_note(const CalibrationForExport::Preset& preset, const std::string& parameter,
                   ExportedCalibration& e) {
  char left[32];
  std::snprintf(left, sizeof left, "%.2f", preset.angle_left_deg);
  e.text += "# The mounting the vector fit measured is " + std::string(left) + "° from " +
            preset.name + ", the preset nearest it: " + parameter + " " +
            std::to_string(preset.value) + "\n";
  if (preset.angle_left_deg > 0.5)
    e.notes.push_back(parameter + " " + std::to_string(preset.value) + " (" + preset.name +
                      ") is " + left +
                      "° from the mounting the fit measured: the firmware turns the field by the "
                      "preset only, and the rest stays in its heading");
}

Result<ExportedCalibration> as_ardupilot(const CalibrationForExport& c, int instance) {
  ExportedCalibration e;
  auto m = symmetric_for(c, "ArduPilot", e.notes);
  if (!m) return m.error();
  const Vec3 ofs_mG = -c.offset_nT / nT_per(FieldUnit::mG);  // ArduPilot adds its offsets
  const std::string n = instance == 1 ? "" : std::to_string(instance);
  e.text = preamble(c, "# ");
  e.text +=
      "# ArduPilot (AP_Compass_Backend::correct_field): field = M * (COMPASS_SCALE" + n +
      " * (raw + COMPASS_OFS" + n +
      ")), M symmetric from DIA (diagonal) and ODI (xy, xz, yz); milligauss. Offsets are added, "
      "so they are magrig's with the sign turned.\n";
  auto param = [&](const std::string& name, double v) {
    e.text += name + " " + real(v, kFloat) + "\n";
  };
  const char* axes = "XYZ";
  for (int k = 0; k < 3; ++k) param("COMPASS_OFS" + n + "_" + axes[k], ofs_mG[k]);
  for (int k = 0; k < 3; ++k) param("COMPASS_DIA" + n + "_" + axes[k], (*m)(k, k));
  param("COMPASS_ODI" + n + "_X", (*m)(0, 1));
  param("COMPASS_ODI" + n + "_Y", (*m)(0, 2));
  param("COMPASS_ODI" + n + "_Z", (*m)(1, 2));
  param("COMPASS_SCALE" + n, 1.0);
  if (c.ardupilot_orient) {
    mounting_note(*c.ardupilot_orient, "COMPASS_ORIENT" + n, e);
    e.text += "COMPASS_ORIENT" + n + " " + std::to_string(c.ardupilot_orient->value) + "\n";
  }
  // The ranges ArduPilot's own calibrator and arming checks accept (COMPASS_OFFS_MAX's default,
  // the parameters' documented ranges).
  if (ofs_mG.cwiseAbs().maxCoeff() > 1800)
    e.notes.push_back(
        "an offset beyond 1800 mG: ArduPilot's arming check fails it unless "
        "COMPASS_OFFS_MAX is raised");
  for (int k = 0; k < 3; ++k)
    if ((*m)(k, k) < 0.8 || (*m)(k, k) > 1.2) {
      e.notes.push_back(
          "a diagonal term outside 0.8–1.2, the range ArduPilot documents for "
          "COMPASS_DIA (with field_convention reference, the matrix also scales the "
          "sensor to the site's field)");
      break;
    }
  return e;
}

Result<ExportedCalibration> as_px4(const CalibrationForExport& c, int instance) {
  ExportedCalibration e;
  auto m = symmetric_for(c, "PX4", e.notes);
  if (!m) return m.error();
  const Vec3 off_G = c.offset_nT / nT_per(FieldUnit::G);
  const std::string p = "CAL_MAG" + std::to_string(instance) + "_";
  e.text = preamble(c, "# ");
  e.text +=
      "# PX4 (calibration::Magnetometer::Correct): corrected = S * (raw - OFF), S symmetric from "
      "SCALE (diagonal) and ODIAG (xy, xz, yz); gauss.\n"
      "# QGroundControl's parameter file: Vehicle-Id Component-Id Name Value Type (9: float).\n"
      "# Keep the vehicle's own " +
      p + "ID" + (c.px4_rot ? "" : " and " + p + "ROT") + ".\n";
  auto param = [&](const std::string& name, double v) {
    e.text += "1\t1\t" + name + "\t" + real(v, kFloat) + "\t9\n";
  };
  const char* axes = "XYZ";
  for (int k = 0; k < 3; ++k) param(p + axes[k] + "OFF", off_G[k]);
  for (int k = 0; k < 3; ++k) param(p + axes[k] + "SCALE", (*m)(k, k));
  param(p + "XODIAG", (*m)(0, 1));
  param(p + "YODIAG", (*m)(0, 2));
  param(p + "ZODIAG", (*m)(1, 2));
  if (c.px4_rot) {
    mounting_note(*c.px4_rot, p + "ROT", e);
    e.text += "1\t1\t" + p + "ROT\t" + std::to_string(c.px4_rot->value) + "\t6\n";  // int32
  }
  for (int k = 0; k < 3; ++k)
    if ((*m)(k, k) < 0.1 || (*m)(k, k) > 3.0) {
      e.notes.push_back(
          "a diagonal term outside 0.1–3.0, the range PX4 documents for "
          "CAL_MAGn_xSCALE");
      break;
    }
  return e;
}

bool c_identifier(const std::string& s) {
  if (s.empty() || std::isdigit(static_cast<unsigned char>(s[0]))) return false;
  for (char ch : s)
    if (!std::isalnum(static_cast<unsigned char>(ch)) && ch != '_') return false;
  return true;
}

std::string as_c_header(const CalibrationForExport& c, FieldUnit u, const std::string& prefix) {
  const double s = nT_per(u);
  std::string upper = prefix;
  for (auto& ch : upper) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
  std::string out = "/*\n" + preamble(c, " * ");
  out += " * " + with_unit(u) + "; the matrix by rows.\n */\n";
  out += "#ifndef " + upper + "_H\n#define " + upper + "_H\n\n";
  out += "#define " + upper + "_UNIT \"" + std::string(to_string(u)) + "\"\n\n";
  const Vec3 b = c.offset_nT / s;
  auto f = [](double v) { return real(v, kFloat) + "f"; };
  out += "static const float " + prefix + "_offset[3] = {" + f(b[0]) + ", " + f(b[1]) + ", " +
         f(b[2]) + "};\n";
  out += "static const float " + prefix + "_matrix[3][3] = {\n";
  for (int r = 0; r < 3; ++r)
    out += "    {" + f(c.matrix(r, 0)) + ", " + f(c.matrix(r, 1)) + ", " + f(c.matrix(r, 2)) +
           (r < 2 ? "},\n" : "}};\n");
  out += "\n/* corrected = matrix * (raw - offset) */\n";
  out += "static inline void " + prefix + "_apply(const float raw[3], float corrected[3]) {\n";
  out += "  float d[3];\n  int i, j;\n";
  out += "  for (i = 0; i < 3; ++i) d[i] = raw[i] - " + prefix + "_offset[i];\n";
  out += "  for (i = 0; i < 3; ++i) {\n    corrected[i] = 0.0f;\n";
  out +=
      "    for (j = 0; j < 3; ++j) corrected[i] += " + prefix + "_matrix[i][j] * d[j];\n  }\n}\n";
  out += "\n#endif /* " + upper + "_H */\n";
  return out;
}

std::string as_matlab(const CalibrationForExport& c, FieldUnit u) {
  const double s = nT_per(u);
  std::string out = preamble(c, "% ");
  out += "% MATLAB magcal's convention: C = (D - b) * A, with D one reading per row, in " +
         std::string(to_string(u)) +
         ".\n% (The same as corrected = matrix * (raw - offset): A = matrix', b = offset'.)\n";
  out += "A = [";
  for (int r = 0; r < 3; ++r)  // A = Wᵀ: A's row r is W's column r
    out += list(c.matrix.col(r), kDouble, " ") + (r < 2 ? "; " : "];\n");
  out += "b = [" + list(c.offset_nT / s, kDouble, " ") + "];\n";
  out += "expmfs = " + real(c.field_nT / s, kDouble) + ";\n";
  out += "unit = '" + std::string(to_string(u)) + "';\n";
  return out;
}

}  // namespace

std::string_view to_string(CalibrationFormat format) {
  switch (format) {
    case CalibrationFormat::json:
      return "json";
    case CalibrationFormat::yaml:
      return "yaml";
    case CalibrationFormat::ardupilot:
      return "ardupilot";
    case CalibrationFormat::px4:
      return "px4";
    case CalibrationFormat::c_header:
      return "c-header";
    case CalibrationFormat::matlab:
      return "matlab";
  }
  return "?";
}

std::optional<CalibrationFormat> parse_calibration_format(std::string_view text) {
  for (auto f : {CalibrationFormat::json, CalibrationFormat::yaml, CalibrationFormat::ardupilot,
                 CalibrationFormat::px4, CalibrationFormat::c_header, CalibrationFormat::matlab})
    if (to_string(f) == text) return f;
  return std::nullopt;
}

std::string_view to_string(FieldUnit unit) {
  switch (unit) {
    case FieldUnit::nT:
      return "nT";
    case FieldUnit::uT:
      return "uT";
    case FieldUnit::mG:
      return "mG";
    case FieldUnit::G:
      return "G";
  }
  return "?";
}

std::optional<FieldUnit> parse_field_unit(std::string_view text) {
  for (auto u : {FieldUnit::nT, FieldUnit::uT, FieldUnit::mG, FieldUnit::G})
    if (to_string(u) == text) return u;
  return std::nullopt;
}

double nT_per(FieldUnit unit) {
  switch (unit) {
    case FieldUnit::nT:
      return 1;
    case FieldUnit::uT:
      return 1e3;
    case FieldUnit::mG:
      return 100;  // 1 G = 10⁻⁴ T = 10⁵ nT
    case FieldUnit::G:
      return 1e5;
  }
  return 1;
}

Result<CalibrationForExport> calibration_from_json(const json& j, std::string source) {
  if (!j.is_object()) return make_error(Errc::bad_input, source + ": not a JSON object");
  CalibrationForExport c;
  c.source = source;
  FieldUnit u = FieldUnit::nT;
  const bool ours = j.value("format", "") == kFormatName;
  if (ours) {
    if (j.value("version", 0) != kFormatVersion)
      return make_error(Errc::bad_input, source + ": magrig-calibration version " +
                                             j.value("version", json()).dump() +
                                             ": this magrigctl reads version 1");
    const auto unit = parse_field_unit(j.value("unit", ""));
    if (!unit)
      return make_error(Errc::bad_input, source + ": `unit` " + j.value("unit", json()).dump() +
                                             ": use nT, uT, mG or G");
    u = *unit;
    c.source = j.value("source", source);
  } else if (j.contains("format")) {
    return make_error(Errc::bad_input,
                      source + ": `format` " + j["format"].dump() + ": not a magrig calibration");
  }
  const double s = nT_per(u);
  auto offset = vec3(j, unit_key("offset", u), source);
  if (!offset) return offset.error();
  c.offset_nT = *offset * s;
  auto m = mat3(j, source);
  if (!m) return m.error();
  c.matrix = *m;
  const std::string field = unit_key("field", u);
  if (!j.contains(field) || !j[field].is_number())
    return make_error(Errc::bad_input, source + ": no number `" + field + "`");
  c.field_nT = j[field].get<double>() * s;
  c.field_convention = j.value("field_convention", "");
  c.method = j.value("method", "");
  if (j.contains("residual_rms_nT") && j["residual_rms_nT"].is_number())
    c.residual_rms_nT = j["residual_rms_nT"].get<double>();
  if (ours && j.contains(unit_key("offset_sd", u))) {
    auto sd = vec3(j, unit_key("offset_sd", u), source);
    if (!sd) return sd.error();
    c.offset_sd_nT = *sd * s;
  } else if (!ours && j.contains("sd") && j["sd"].value("available", false)) {
    auto sd = vec3(j["sd"], "offset_nT", source + ": sd");
    if (!sd) return sd.error();
    c.offset_sd_nT = *sd;
  }
  // A vector fit's mounting: each firmware's nearest preset (absent from other fits).
  if (j.contains("mount") && j["mount"].is_object() && j["mount"].contains("nearest")) {
    const json& nearest = j["mount"]["nearest"];
    for (auto [key, out] :
         {std::pair{"ardupilot", &c.ardupilot_orient}, std::pair{"px4", &c.px4_rot}}) {
      if (!nearest.contains(key)) continue;
      const json& p = nearest[key];
      if (!p.is_object() || !p.contains("name") || !p["name"].is_string() || !p.contains("value") ||
          !p["value"].is_number_integer() || !p.contains("angle_left_deg") ||
          !p["angle_left_deg"].is_number())
        return make_error(Errc::bad_input, source + ": mount.nearest." + key +
                                               ": {name, value, angle_left_deg} expected");
      *out = CalibrationForExport::Preset{p["name"], p["value"], p["angle_left_deg"]};
    }
  }
  // Results stored before warnings had codes hold the message alone: "note" stands for it.
  if (j.contains("warnings") && j["warnings"].is_array()) {
    for (const auto& w : j["warnings"]) {
      if (w.is_string())
        c.warnings.push_back(ours ? w.get<std::string>() : "note");
      else if (w.is_object())
        c.warnings.push_back(w.value("code", "note"));
    }
  }
  if (j.contains("sensor")) c.sensor = j["sensor"];
  return c;
}

Result<ExportedCalibration> export_calibration(const CalibrationForExport& c,
                                               const ExportOptions& o) {
  auto fixed_unit = [&](FieldUnit only) -> std::optional<Error> {
    if (o.unit && *o.unit != only)
      return make_error(Errc::bad_input, std::string(to_string(o.format)) + " is in " +
                                             std::string(to_string(only)) + ": --units " +
                                             std::string(to_string(*o.unit)) + " does not apply");
    return std::nullopt;
  };
  const FieldUnit u = o.unit.value_or(FieldUnit::nT);
  switch (o.format) {
    case CalibrationFormat::json:
      return ExportedCalibration{as_json(c, u).dump(2) + "\n", {}};
    case CalibrationFormat::yaml:
      return ExportedCalibration{as_yaml(c, u), {}};
    case CalibrationFormat::ardupilot: {
      if (auto e = fixed_unit(FieldUnit::mG)) return *e;
      const int n = o.instance.value_or(1);
      if (n < 1 || n > 3)
        return make_error(Errc::bad_input,
                          "ardupilot: --instance " + std::to_string(n) + ": compasses are 1–3");
      return as_ardupilot(c, n);
    }
    case CalibrationFormat::px4: {
      if (auto e = fixed_unit(FieldUnit::G)) return *e;
      const int n = o.instance.value_or(0);
      if (n < 0 || n > 3)
        return make_error(Errc::bad_input,
                          "px4: --instance " + std::to_string(n) + ": CAL_MAG0–CAL_MAG3");
      return as_px4(c, n);
    }
    case CalibrationFormat::c_header:
      if (!c_identifier(o.c_prefix))
        return make_error(Errc::bad_input,
                          "c-header: --name " + o.c_prefix + ": not a C identifier");
      return ExportedCalibration{as_c_header(c, u, o.c_prefix), {}};
    case CalibrationFormat::matlab:
      return ExportedCalibration{as_matlab(c, u), {}};
  }
  return make_error(Errc::bad_input, "unknown format");
}

}  // namespace magrig::protocol
