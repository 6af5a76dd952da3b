#pragma once
// Reading calibration samples from CSV text (parsing only; the caller reads the file).
// Vector form: bx_nT,by_nT,bz_nT [,yaw_deg,pitch_deg,roll_deg] [,session] [,pose] [,num_samples]
// [,spread_nT]. Scalar form as in the seed's tables: phi_deg,theta_deg,total_nT, decomposed by the
// paper's eq. (1). Columns in any order, unknown columns ignored, `#` lines are comments. A column
// `iron` (0/1, as in the seed's tables) stands for session.
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig {

struct SampleRow {
  Observation observation;
  std::optional<SessionKind> session;
  int line = 0;                               // 1-based line in the text
  std::map<std::string, std::string> fields;  // every column's text, for --select filters
};

struct SampleTable {
  std::vector<SampleRow> rows;
  bool scalar_form = false;    // total field only (phi/theta/total)
  bool has_attitudes = false;  // every row has yaw/pitch/roll
};

// source: the name used in messages ("data.csv"). Errors are bad_input and say where and why:
// "data.csv:12: column by_nT: cannot read 'abc' as a number".
Result<SampleTable> parse_sample_csv(std::string_view text, std::string_view source);

// Writes rows in the vector form that parse_sample_csv reads back.
std::string write_sample_csv(const std::vector<SampleRow>& rows);

}  // namespace magrig
