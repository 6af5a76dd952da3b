#pragma once
// A fitted calibration written in the forms its consumers read: magrig's own JSON and YAML,
// ArduPilot's COMPASS_* parameters, PX4's CAL_MAG* parameters, a C header, MATLAB's magcal
// variables. Each consumer's sign, matrix and unit convention is taken from its own source and
// stated in docs/calibration-export.md; tests apply each export as its consumer does.
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig::protocol {

enum class CalibrationFormat { json, yaml, ardupilot, px4, c_header, matlab };
std::string_view to_string(CalibrationFormat format);
std::optional<CalibrationFormat> parse_calibration_format(std::string_view text);

// Units of the offset and of the readings the exported matrix is applied to (the matrix is
// dimensionless: raw and corrected share the unit).
enum class FieldUnit { nT, uT, mG, G };
std::string_view to_string(FieldUnit unit);
std::optional<FieldUnit> parse_field_unit(std::string_view text);
double nT_per(FieldUnit unit);

// What an export carries: corrected = matrix · (raw − offset), in nT, and where it came from.
struct CalibrationForExport {
  Vec3 offset_nT = Vec3::Zero();
  Mat3 matrix = Mat3::Identity();
  double field_nT = 0;
  std::string field_convention;  // "det1" or "reference"
  std::string method;
  std::optional<Vec3> offset_sd_nT;
  double residual_rms_nT = 0;
  std::string source;                 // "magrigd job 3, session with_iron" or a file name
  nlohmann::json sensor;              // the job's sensor object, when it has one
  std::vector<std::string> warnings;  // the fit's warning codes
  // A vector fit's mounting: the firmware's preset nearest it (the API object's
  // mount.nearest), written as COMPASS_ORIENT* / CAL_MAGn_ROT with the angle left stated.
  struct Preset {
    std::string name;  // ROTATION_YAW_45
    int value = 0;
    double angle_left_deg = 0;
  };
  std::optional<Preset> ardupilot_orient, px4_rot;
};

// From the calibration object of docs/api.md (FIT replies, JOB results, `magrigctl fit --json`)
// or from magrig's own JSON export. Errors say which key is missing or malformed.
Result<CalibrationForExport> calibration_from_json(const nlohmann::json& j, std::string source);

struct ExportOptions {
  CalibrationFormat format = CalibrationFormat::json;
  // The unit of offsets (json, yaml, c-header, matlab). ArduPilot is in mG and PX4 in gauss:
  // another unit for them is refused.
  std::optional<FieldUnit> unit;
  // ArduPilot: compass 1–3 (COMPASS_OFS_X, COMPASS_OFS2_X, …); PX4: CAL_MAG0–3. Default: the
  // first of each.
  std::optional<int> instance;
  std::string c_prefix = "magrig_cal";  // the C header's identifiers
};

struct ExportedCalibration {
  std::string text;
  // What the user must know: a rotation the consumer cannot hold, a value beyond its range.
  std::vector<std::string> notes;
};

Result<ExportedCalibration> export_calibration(const CalibrationForExport& calibration,
                                               const ExportOptions& options);

}  // namespace magrig::protocol
