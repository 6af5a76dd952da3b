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

// The same text a line at a time, so that a file of any length is read in memory bounded by
// its longest line: the caller reads the lines and keeps what it needs of each row.
class SampleCsvParser {
 public:
  struct Row {
    Observation observation;
    std::optional<SessionKind> session;
    int line = 0;  // 1-based
  };
  explicit SampleCsvParser(std::string source) : source_(std::move(source)) {}

  // One line without its newline: a row, std::nullopt for the header, a comment or a blank
  // line, or an error that says where and why ("data.csv:12: column by_nT: cannot read 'abc'
  // as a number").
  Result<std::optional<Row>> line(std::string_view text);
  // After the last line: the error of a text without a header.
  std::optional<Error> finish() const;

  bool has_header() const { return !header_.empty(); }
  bool scalar_form() const { return !has_vector_; }
  bool has_attitudes() const { return has_vector_ && attitude_columns_ == 3; }
  const std::vector<std::string>& columns() const { return header_; }
  // The last row's text in a column; std::nullopt when there is no such column.
  std::optional<std::string_view> cell(std::string_view column) const;

 private:
  std::string source_;
  std::vector<std::string> header_;
  std::map<std::string, int, std::less<>> column_;
  // The columns a row is read from, by their place in the header (−1: absent), found once at
  // the header rather than by name in every row (their names: kKnownNames in the .cpp).
  enum Known {
    bx,
    by,
    bz,
    yaw,
    pitch,
    roll,
    phi,
    theta,
    total,
    pose,
    samples,
    spread,
    session,
    iron,
    kKnown
  };
  int at_[kKnown] = {};
  bool has_vector_ = false;
  int attitude_columns_ = 0;
  int line_no_ = 0;
  std::string text_;                     // the last line, which cells_ point into
  std::vector<std::string_view> cells_;  // the last row's cells
};

// source: the name used in messages ("data.csv"). Errors are bad_input and say where and why:
// "data.csv:12: column by_nT: cannot read 'abc' as a number".
Result<SampleTable> parse_sample_csv(std::string_view text, std::string_view source);

// Writes rows in the vector form that parse_sample_csv reads back.
std::string write_sample_csv(const std::vector<SampleRow>& rows);

}  // namespace magrig
