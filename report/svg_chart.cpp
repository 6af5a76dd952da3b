#include "report/svg_chart.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace magrig::report {
namespace {

std::string num(double v, int decimals = 1) {
  char b[48];
  std::snprintf(b, sizeof b, "%.*f", decimals, v);
  return b;
}

// Round tick spacing: 1, 2 or 5 × 10ⁿ, about `target` ticks over the range.
double tick_step(double range, int target) {
  if (!(range > 0)) return 1;
  const double raw = range / target;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (raw <= m * mag) return m * mag;
  return 10 * mag;
}

int decimals_for(double step) {
  return step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step)));
}

}  // namespace

std::string escape_html(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string svg_chart(const std::vector<Series>& series, const ChartOptions& o) {
  const double left = 70, right = 20, top = 30, bottom = 50;
  const double w = o.width_px - left - right, h = o.height_px - top - bottom;
  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
  bool bars = false;
  for (const auto& s : series) {
    bars = bars || s.kind == Series::Kind::bars;
    for (size_t i = 0; i < s.x.size() && i < s.y.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      x0 = std::min(x0, s.x[i]);
      x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, s.y[i]);
      y1 = std::max(y1, s.y[i]);
    }
  }
  std::string out = "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"chart\" width=\"" +
                    std::to_string(o.width_px) + "\" height=\"" + std::to_string(o.height_px) +
                    "\" viewBox=\"0 0 " + std::to_string(o.width_px) + " " +
                    std::to_string(o.height_px) + "\" role=\"img\" aria-label=\"" +
                    escape_html(o.title) + "\">";
  out +=
      "<text x=\"" + num(left) + "\" y=\"18\" class=\"title\">" + escape_html(o.title) + "</text>";
  if (!std::isfinite(x0))
    return out + "<text x=\"" + num(left) + "\" y=\"60\">no data</text></svg>";
  if (bars || o.zero_line) {
    y0 = std::min(y0, 0.0);
    y1 = std::max(y1, 0.0);
  }
  if (y1 - y0 < 1e-9) {
    y0 -= 1;
    y1 += 1;
  }
  const double pad = (y1 - y0) * 0.08;
  y0 -= bars && y0 == 0 ? 0 : pad;
  y1 += pad;
  x0 -= 0.5;
  x1 += 0.5;
  auto X = [&](double x) { return left + (x - x0) / (x1 - x0) * w; };
  auto Y = [&](double y) { return top + (y1 - y) / (y1 - y0) * h; };
  // Axes and ticks.
  out += "<rect x=\"" + num(left) + "\" y=\"" + num(top) + "\" width=\"" + num(w) + "\" height=\"" +
         num(h) + "\" class=\"frame\"/>";
  const double ys = tick_step(y1 - y0, 6);
  for (double t = std::ceil(y0 / ys) * ys; t <= y1 + 1e-9 * ys; t += ys) {
    out += "<line x1=\"" + num(left) + "\" x2=\"" + num(left + w) + "\" y1=\"" + num(Y(t)) +
           "\" y2=\"" + num(Y(t)) + "\" class=\"grid\"/>";
    out += "<text x=\"" + num(left - 6) + "\" y=\"" + num(Y(t) + 4) +
           "\" class=\"tick\" text-anchor=\"end\">" + num(t, decimals_for(ys)) + "</text>";
  }
  if (!o.x_ticks.empty()) {
    const size_t every = std::max<size_t>(1, o.x_ticks.size() / 20);
    for (size_t i = 0; i < o.x_ticks.size(); i += every)
      out += "<text x=\"" + num(X(static_cast<double>(i + 1))) + "\" y=\"" + num(top + h + 16) +
             "\" class=\"tick\" text-anchor=\"middle\">" + escape_html(o.x_ticks[i]) + "</text>";
  } else {
    const double xs = std::max(1.0, tick_step(x1 - x0, 10));
    for (double t = std::ceil(x0 / xs) * xs; t <= x1; t += xs)
      out += "<text x=\"" + num(X(t)) + "\" y=\"" + num(top + h + 16) +
             "\" class=\"tick\" text-anchor=\"middle\">" + num(t, decimals_for(xs)) + "</text>";
  }
  if (o.zero_line || bars)
    out += "<line x1=\"" + num(left) + "\" x2=\"" + num(left + w) + "\" y1=\"" + num(Y(0)) +
           "\" y2=\"" + num(Y(0)) + "\" class=\"zero\"/>";
  out += "<text x=\"" + num(left + w / 2) + "\" y=\"" + num(o.height_px - 10.0) +
         "\" class=\"label\" text-anchor=\"middle\">" + escape_html(o.x_label) + "</text>";
  out += "<text transform=\"translate(16 " + num(top + h / 2) +
         ") rotate(-90)\" class=\"label\" text-anchor=\"middle\">" + escape_html(o.y_label) +
         "</text>";
  // Bars side by side when several series have them.
  int bar_series = 0, bar_index = 0;
  for (const auto& s : series) bar_series += s.kind == Series::Kind::bars;
  const double slot = w / (x1 - x0) * 0.8;
  for (const auto& s : series) {
    const std::string c = escape_html(s.colour);
    std::string path;
    for (size_t i = 0; i < s.x.size() && i < s.y.size(); ++i) {
      if (!std::isfinite(s.y[i])) continue;
      const bool hollow = i < s.hollow.size() && s.hollow[i];
      const std::string fill = hollow ? "none" : c;
      if (s.kind == Series::Kind::bars) {
        const double bw = slot / std::max(1, bar_series);
        const double bx = X(s.x[i]) - slot / 2 + bw * bar_index;
        const double ya = Y(std::max(0.0, s.y[i])), yb = Y(std::min(0.0, s.y[i]));
        out += "<rect x=\"" + num(bx) + "\" y=\"" + num(ya) + "\" width=\"" + num(bw * 0.9) +
               "\" height=\"" + num(std::max(0.5, yb - ya)) + "\" fill=\"" + fill + "\" stroke=\"" +
               c + "\"><title>" + escape_html(s.name) + " " + num(s.x[i], 0) + ": " +
               num(s.y[i], 2) + "</title></rect>";
      } else {
        out += "<circle cx=\"" + num(X(s.x[i])) + "\" cy=\"" + num(Y(s.y[i])) +
               "\" r=\"3.5\" fill=\"" + fill + "\" stroke=\"" + c + "\"><title>" +
               escape_html(s.name) + " " + num(s.x[i], 0) + ": " + num(s.y[i], 2) +
               "</title></circle>";
        path += (path.empty() ? "M" : " L") + num(X(s.x[i])) + " " + num(Y(s.y[i]));
      }
    }
    if (s.kind == Series::Kind::line_points && !path.empty())
      out += "<path d=\"" + path + "\" fill=\"none\" stroke=\"" + c + "\" stroke-width=\"1.5\"/>";
    bar_index += s.kind == Series::Kind::bars;
  }
  // Legend.
  double lx = left + 8;
  for (const auto& s : series) {
    out += "<rect x=\"" + num(lx) + "\" y=\"" + num(top + 6) +
           "\" width=\"10\" height=\"10\" fill=\"" + escape_html(s.colour) + "\"/>";
    out += "<text x=\"" + num(lx + 14) + "\" y=\"" + num(top + 15) + "\" class=\"legend\">" +
           escape_html(s.name) + "</text>";
    lx += 24 + 7.0 * static_cast<double>(s.name.size());
  }
  return out + "</svg>";
}

std::string svg_coverage(const std::vector<DirectionSet>& sets, const std::string& title) {
  const double r = 110, cx[2] = {140, 400}, cy = 150;
  std::string out =
      "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"chart\" width=\"560\" height=\"320\" "
      "viewBox=\"0 0 560 320\" role=\"img\" aria-label=\"" +
      escape_html(title) + "\"><text x=\"20\" y=\"18\" class=\"title\">" + escape_html(title) +
      "</text>";
  const char* names[2] = {"z ≥ 0 (sensor axes)", "z &lt; 0"};
  for (int d = 0; d < 2; ++d) {
    out += "<circle cx=\"" + num(cx[d]) + "\" cy=\"" + num(cy) + "\" r=\"" + num(r) +
           "\" class=\"frame\"/>";
    for (double ring : {30.0, 60.0}) {  // polar angle rings, equal-area radius
      const double rr = r * std::sqrt(2.0) * std::sin(ring * M_PI / 360);
      out += "<circle cx=\"" + num(cx[d]) + "\" cy=\"" + num(cy) + "\" r=\"" + num(rr) +
             "\" class=\"grid\" fill=\"none\"/>";
    }
    out += "<text x=\"" + num(cx[d]) + "\" y=\"" + num(cy + r + 22) +
           "\" class=\"label\" text-anchor=\"middle\">" + names[d] + "</text>";
    out +=
        "<text x=\"" + num(cx[d] + r + 4) + "\" y=\"" + num(cy + 4) + "\" class=\"tick\">x</text>";
    out +=
        "<text x=\"" + num(cx[d] - 3) + "\" y=\"" + num(cy - r - 4) + "\" class=\"tick\">y</text>";
  }
  double lx = 20;
  for (const auto& s : sets) {
    const std::string c = escape_html(s.colour);
    for (size_t i = 0; i < s.x.size(); ++i) {
      const int d = s.z[i] >= 0 ? 0 : 1;
      // Lambert azimuthal equal-area about ±z: radius ∝ sin(θ/2), θ from the pole.
      const double theta = std::acos(std::clamp(std::abs(s.z[i]), 0.0, 1.0));
      const double rho = r * std::sqrt(2.0) * std::sin(theta / 2);
      const double phi = std::atan2(s.y[i], s.x[i]);
      out += "<circle cx=\"" + num(cx[d] + rho * std::cos(phi)) + "\" cy=\"" +
             num(cy - rho * std::sin(phi)) + "\" r=\"4\" fill=\"" + c +
             "\" fill-opacity=\"0.7\"><title>" + escape_html(s.name) + "</title></circle>";
    }
    out += "<rect x=\"" + num(lx) + "\" y=\"302\" width=\"10\" height=\"10\" fill=\"" + c +
           "\"/><text x=\"" + num(lx + 14) + "\" y=\"311\" class=\"legend\">" +
           escape_html(s.name) + "</text>";
    lx += 28 + 7.0 * static_cast<double>(s.name.size());
  }
  return out + "</svg>";
}

}  // namespace magrig::report
