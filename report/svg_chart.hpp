#pragma once
// Small SVG charts for the calibration report: axes with round ticks, bars, points and lines,
// a legend. Vector graphics print sharply and need no script.
#include <string>
#include <vector>

namespace magrig::report {

struct Series {
  std::string name;
  std::string colour;  // CSS colour
  std::vector<double> x, y;
  enum class Kind { bars, points, line_points } kind = Kind::points;
  std::vector<bool> hollow;  // per point: drawn hollow (a rejected pose), when given
};

struct ChartOptions {
  std::string title, x_label, y_label;
  int width_px = 640, height_px = 300;
  std::vector<std::string> x_ticks;  // labels at x = 1, 2, …; empty: numeric ticks
  bool zero_line = false;            // a line at y = 0
};

std::string svg_chart(const std::vector<Series>& series, const ChartOptions& options);

// Unit vectors on two discs (Lambert azimuthal equal-area, upper and lower hemisphere): where
// on the sphere the field came from, so gaps in the coverage of attitudes show.
struct DirectionSet {
  std::string name, colour;
  std::vector<double> x, y, z;  // unit vectors
};
std::string svg_coverage(const std::vector<DirectionSet>& sets, const std::string& title);

// Text for HTML and SVG: & < > " ' escaped.
std::string escape_html(const std::string& text);

}  // namespace magrig::report
