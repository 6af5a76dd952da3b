#include "report/job_report.hpp"

#include <cmath>
#include <cstdio>
#include <ctime>
#include <map>

#include "protocol/phase.hpp"
#include "report/svg_chart.hpp"

namespace magrig::report {
namespace {

using nlohmann::json;

const char* const kSessions[] = {"without_iron", "with_iron"};

struct Colours {
  const char* raw;
  const char* corrected;
};
Colours colours(const std::string& session) {
  return session == "with_iron" ? Colours{"#f4a261", "#c2410c"} : Colours{"#8ecae6", "#1d4ed8"};
}

std::string f(double v, int decimals) {
  if (!std::isfinite(v)) return "–";
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", decimals, v);
  return b;
}

std::string utc(double unix_s) {
  if (!(unix_s > 0)) return "–";
  const std::time_t t = static_cast<std::time_t>(unix_s);
  std::tm tm{};
  ::gmtime_r(&t, &tm);
  char b[40];
  std::strftime(b, sizeof b, "%Y-%m-%d %H:%M:%S UTC", &tm);
  return b;
}

double num(const json& j, const char* key, double otherwise = NAN) {
  return j.is_object() && j.contains(key) && j[key].is_number() ? j[key].get<double>() : otherwise;
}
// Element k of an `…_deg` [yaw, pitch, roll] (or of any number list), NaN if it is not one.
double element(const json& j, std::size_t k) {
  return j.is_array() && j.size() > k && j[k].is_number() ? j[k].get<double>() : NAN;
}
std::string str(const json& j, const char* key) {
  return j.is_object() && j.contains(key) && j[key].is_string() ? j[key].get<std::string>() : "";
}

bool read_vec(const json& a, Vec3& v) {
  if (!a.is_array() || a.size() != 3) return false;
  for (int k = 0; k < 3; ++k) {
    if (!a[k].is_number()) return false;
    v[k] = a[k].get<double>();
  }
  return true;
}

struct Fit {
  Vec3 offset_nT = Vec3::Zero();
  Mat3 matrix = Mat3::Identity();
  double field_nT = 0;
  bool ok = false;
  Vec3 apply(const Vec3& raw) const { return matrix * (raw - offset_nT); }
};

Fit fit_of(const json& cal) {
  Fit fit;
  if (!cal.is_object() || !read_vec(cal.value("offset_nT", json()), fit.offset_nT)) return fit;
  const auto m = cal.value("matrix", json());
  if (!m.is_array() || m.size() != 3) return fit;
  for (int r = 0; r < 3; ++r) {
    Vec3 row;
    if (!read_vec(m[r], row)) return fit;
    fit.matrix.row(r) = row.transpose();
  }
  fit.field_nT = num(cal, "field_nT", 0);
  fit.ok = fit.field_nT > 0;
  return fit;
}

std::string row(const std::string& name, const std::string& value) {
  return "<tr><th>" + escape_html(name) + "</th><td>" + value + "</td></tr>";
}

// The parameters of one session's fit, with their sd, the summary and the warnings.
std::string session_section(const std::string& session, const json& cal) {
  std::string out = "<section class=\"session\"><h2>Session " + escape_html(session) + "</h2>";
  const json sd = cal.value("sd", json::object());
  const bool have_sd = sd.value("available", false);
  out += "<table class=\"params\">";
  out += row("method", escape_html(str(cal, "method")) +
                           (cal.contains("model_choice")
                                ? " <span class=\"note\">(" +
                                      escape_html(str(cal, "model_choice")) + ")</span>"
                                : ""));
  out += row("total field", f(num(cal, "field_nT"), 2) + " nT" +
                                (have_sd && str(cal, "field_convention") != "reference"
                                     ? " ± " + f(num(sd, "field_nT"), 2)
                                     : "") +
                                " <span class=\"note\">(" +
                                escape_html(str(cal, "field_convention")) + ")</span>");
  std::string offset;
  const json o = cal.value("offset_nT", json::array());
  const json osd = sd.value("offset_nT", json::array());
  const char* axes = "xyz";
  for (int k = 0; k < 3 && k < static_cast<int>(o.size()); ++k)
    offset +=
        std::string(k ? "<br>" : "") + axes[k] + ": " + f(o[k].get<double>(), 2) +
        (have_sd && static_cast<int>(osd.size()) > k ? " ± " + f(osd[k].get<double>(), 2) : "") +
        " nT";
  out += row("offset b", offset);
  std::string matrix = "<table class=\"matrix\">";
  const json m = cal.value("matrix", json::array());
  const json msd = sd.value("matrix", json::array());
  for (size_t r = 0; r < m.size(); ++r) {
    matrix += "<tr>";
    for (size_t c = 0; c < m[r].size(); ++c)
      matrix += "<td>" + f(m[r][c].get<double>(), 6) +
                (have_sd && r < msd.size() && c < msd[r].size()
                     ? " <span class=\"sd\">± " + f(msd[r][c].get<double>(), 6) + "</span>"
                     : "") +
                "</td>";
    matrix += "</tr>";
  }
  matrix += "</table>";
  out += row("matrix W (corrected = W·(raw − b))", matrix);
  if (cal.contains("inclination_deg"))
    out += row("inclination", f(num(cal, "inclination_deg"), 4) + "°" +
                                  (have_sd ? " ± " + f(num(sd, "inclination_deg"), 4) : ""));
  if (cal.contains("misalignment_deg")) {
    Vec3 mis;
    if (read_vec(cal["misalignment_deg"], mis))
      out += row("misalignment", f(mis[0], 3) + "°, " + f(mis[1], 3) + "°, " + f(mis[2], 3) +
                                     "° <span class=\"note\">(about sensor x, y, z)</span>");
  }
  out += row("residual", "rms " + f(num(cal, "residual_rms_nT"), 2) + " nT, max " +
                             f(num(cal, "residual_max_nT"), 2) + " nT");
  out += row("noise of one reading", f(num(cal, "noise_nT"), 2) + " nT per axis (" +
                                         escape_html(str(cal, "noise_source")) + ")");
  std::string rejected;
  for (const auto& r : cal.value("rejected", json::array()))
    if (r.is_number_integer())
      rejected += (rejected.empty() ? "" : ", ") + std::to_string(r.get<int>() + 1);
  out += row("poses", std::to_string(cal.value("poses", 0)) + " used, " +
                          std::to_string(cal.value("samples", 0)) + " readings" +
                          (rejected.empty() ? "" : "; rejected as outliers: poses " + rejected));
  const json s = cal.value("summary", json::object());
  std::string usable = s.value("usable", true) ? "<span class=\"ok\">usable</span>"
                                               : "<span class=\"bad\">NOT usable</span>";
  for (const auto& why : s.value("reasons", json::array()))
    if (why.is_string()) usable += "<br>" + escape_html(why.get<std::string>());
  out += row("result", usable);
  out += row("solver", escape_html(str(s, "termination")) + ", " +
                           std::to_string(s.value("iterations", 0)) + " iterations, " +
                           f(num(s, "time_s") * 1e3, 1) + " ms");
  out += "</table>";
  const json warnings = cal.value("warnings", json::array());
  if (!warnings.empty()) {
    out += "<h3>Warnings</h3><ul class=\"warnings\">";
    for (const auto& w : warnings)
      out += w.is_string() ? "<li>" + escape_html(w.get<std::string>()) + "</li>"
                           : "<li><code>" + escape_html(str(w, "code")) + "</code> " +
                                 escape_html(str(w, "message")) + "</li>";
    out += "</ul>";
  }
  return out + "</section>";
}

// Each session's time, the model's beside the clock's, and how an adaptive session ended.
std::string timing_section(const json& result) {
  const json times = result.value("session_time_s", json::object());
  const json adaptive = result.value("adaptive", json::object());
  if (times.empty() && adaptive.empty()) return "";
  std::string out =
      "<section><h2>Session times</h2><table><tr><th>session</th><th>poses</th><th>predicted "
      "(moves + in position + settle + readings)</th><th>measured</th><th>measured / "
      "predicted</th></tr>";
  for (const char* s : kSessions) {
    if (!times.contains(s)) continue;
    const json& t = times[s];
    const json p = t.value("predicted", json::object());
    out += "<tr><td>" + std::string(s) + "</td><td>" + std::to_string(t.value("poses", 0)) +
           "</td><td>" + f(num(p, "total"), 1) + " s (" + f(num(p, "moves"), 1) + " + " +
           f(num(p, "in_position"), 1) + " + " + f(num(p, "settle"), 1) + " + " +
           f(num(p, "readings"), 1) + ")</td><td>" +
           (t.contains("measured") && t["measured"].is_number()
                ? f(num(t, "measured"), 1) + " s</td><td>" + f(num(t, "measured_over_predicted"), 3)
                : escape_html(str(t, "why_not_measured")) + "</td><td>") +
           "</td></tr>";
  }
  out += "</table>";
  for (const char* s : kSessions) {
    if (!adaptive.contains(s)) continue;
    const json& a = adaptive[s];
    std::string sd;
    if (a.contains("offset_sd_nT") && a["offset_sd_nT"].is_array())
      for (const auto& v : a["offset_sd_nT"])
        sd += (sd.empty() ? "" : ", ") + (v.is_number() ? f(v.get<double>(), 2) : "?");
    out += "<p>Adaptive " + std::string(s) + " session: " + std::to_string(a.value("poses", 0)) +
           " calibration poses of at most " + std::to_string(a.value("max_poses", 0)) +
           ", stopped: <code>" + escape_html(str(a, "reason")) + "</code>; offset sd (" + sd +
           ") nT against the target " + f(num(a, "target_offset_sd_nT"), 2) + " nT.</p>";
  }
  return out + "</section>";
}

std::string comparison_section(const json& c) {
  std::string out =
      "<section><h2>Validation (the paper's Table 5)</h2><table class=\"t5\"><tr><th>yaw</th>"
      "<th>pitch</th><th>roll</th><th>without iron</th><th>with iron</th><th>error</th>"
      "<th>corrected w/o</th><th>corrected with</th><th>error</th></tr>";
  Series wo{"without iron", "#8ecae6", {}, {}, Series::Kind::line_points, {}};
  Series wi{"with iron", "#f4a261", {}, {}, Series::Kind::line_points, {}};
  Series cwo{"corrected, without iron", "#1d4ed8", {}, {}, Series::Kind::line_points, {}};
  Series cwi{"corrected, with iron", "#c2410c", {}, {}, Series::Kind::line_points, {}};
  std::vector<std::string> ticks;
  int k = 0;
  for (const auto& r : c.value("rows", json::array())) {
    ++k;
    const json a = r.value("attitude_deg", json::array());
    out += "<tr><td>" + f(element(a, 0), 1) + "</td><td>" + f(element(a, 1), 1) + "</td><td>" +
           f(element(a, 2), 1) + "</td><td>" + f(num(r, "without_iron_total_nT"), 1) + "</td><td>" +
           f(num(r, "with_iron_total_nT"), 1) + "</td><td>" + f(num(r, "error_before_nT"), 1) +
           "</td><td>" + f(num(r, "without_iron_corrected_nT"), 1) + "</td><td>" +
           f(num(r, "with_iron_corrected_nT"), 1) + "</td><td>" + f(num(r, "error_after_nT"), 1) +
           "</td></tr>";
    for (auto [s, key] :
         {std::pair{&wo, "without_iron_total_nT"}, std::pair{&wi, "with_iron_total_nT"},
          std::pair{&cwo, "without_iron_corrected_nT"},
          std::pair{&cwi, "with_iron_corrected_nT"}}) {
      s->x.push_back(k);
      s->y.push_back(num(r, key));
    }
    ticks.push_back(std::to_string(k));
  }
  out += "</table><p>Largest error " + f(num(c, "max_abs_error_before_nT"), 1) +
         " nT before correction, " + f(num(c, "max_abs_error_after_nT"), 1) + " nT after.</p>";
  ChartOptions o;
  o.title = "Total field per validation attitude, before and after correction";
  o.x_label = "validation attitude (row of the table)";
  o.y_label = "total field (nT)";
  o.x_ticks = ticks;
  return out + svg_chart({wo, wi, cwo, cwi}, o) + "</section>";
}

// Per calibration pose of each session: the residual, and |B| raw and corrected.
std::string pose_plots(const json& job, const json& sessions) {
  std::vector<Series> residuals, totals;
  for (const char* session : kSessions) {
    if (!sessions.contains(session)) continue;
    const json& cal = sessions[session];
    const Fit fit = fit_of(cal);
    Series r{std::string(session), colours(session).corrected, {}, {}, Series::Kind::bars, {}};
    const auto rej = cal.value("rejected", json::array());
    const auto res = cal.value("residuals_nT", json::array());
    for (size_t i = 0; i < res.size(); ++i) {
      if (!res[i].is_number()) continue;
      r.x.push_back(static_cast<double>(i + 1));
      r.y.push_back(res[i].get<double>());
      bool out = false;
      for (const auto& x : rej) out = out || (x.is_number_integer() && x.get<size_t>() == i);
      r.hollow.push_back(out);
    }
    residuals.push_back(r);
    Series raw{
        std::string(session) + " raw", colours(session).raw, {}, {}, Series::Kind::points, {}};
    Series cor{std::string(session) + " corrected",
               colours(session).corrected,
               {},
               {},
               Series::Kind::points,
               {}};
    for (const auto& p : job.value("poses", json::array())) {
      if (str(p, "session") != session ||
          str(p, "phase") != protocol::to_string(protocol::Phase::calibration))
        continue;
      Vec3 b;
      if (!read_vec(p.value("field_nT", json()), b)) continue;
      raw.x.push_back(num(p, "pose", 0));
      raw.y.push_back(b.norm());
      if (fit.ok) {
        cor.x.push_back(num(p, "pose", 0));
        cor.y.push_back(fit.apply(b).norm());
      }
    }
    totals.push_back(raw);
    if (fit.ok) totals.push_back(cor);
  }
  ChartOptions ro;
  ro.title = "Residual per calibration pose (hollow: rejected as an outlier)";
  ro.x_label = "pose";
  ro.y_label = "residual (nT)";
  ro.zero_line = true;
  ChartOptions to;
  to.title = "Total field per calibration pose: raw readings and corrected";
  to.x_label = "pose";
  to.y_label = "total field (nT)";
  return "<section><h2>Poses</h2>" + svg_chart(residuals, ro) + svg_chart(totals, to) +
         "</section>";
}

// Where the field pointed in the sensor's axes at each pose (corrected when there is a fit).
std::string coverage_plot(const json& job, const json& sessions) {
  std::vector<DirectionSet> sets;
  for (const char* session : kSessions) {
    const Fit fit = sessions.contains(session) ? fit_of(sessions[session]) : Fit{};
    DirectionSet d{session, colours(session).corrected, {}, {}, {}};
    for (const auto& p : job.value("poses", json::array())) {
      if (str(p, "session") != session) continue;
      Vec3 b;
      if (!read_vec(p.value("field_nT", json()), b)) continue;
      Vec3 u = fit.ok ? fit.apply(b) : b;
      if (!(u.norm() > 0)) continue;
      u.normalize();
      d.x.push_back(u.x());
      d.y.push_back(u.y());
      d.z.push_back(u.z());
    }
    if (!d.x.empty()) sets.push_back(d);
  }
  return "<section><h2>Coverage of attitudes</h2>" +
         svg_coverage(sets, "Field directions in the sensor's axes (equal-area, two hemispheres)") +
         "</section>";
}

// The readings (or, without them, the pose means) for the 3-D view, scaled by the field so that
// the corrected ones lie on the unit sphere: the lead sensor's (`lead`, "" for every reading of
// a job of one sensor).
json view_data(const ReportInput& in, const json& sessions, const std::string& lead) {
  json out = json::array();
  std::map<std::string, std::vector<Vec3>> by_session;
  if (!in.readings.empty()) {
    const size_t step = (in.readings.size() + kMaxReportPoints - 1) / kMaxReportPoints;
    for (size_t i = 0; i < in.readings.size(); i += step)
      if (!in.readings[i].rejected && (lead.empty() || in.readings[i].sensor == lead))
        by_session[in.readings[i].session].push_back(in.readings[i].field_nT);
  } else {
    for (const auto& p : in.job.value("poses", json::array())) {
      Vec3 b;
      if ((lead.empty() || str(p, "sensor") == lead) && read_vec(p.value("field_nT", json()), b))
        by_session[str(p, "session")].push_back(b);
    }
  }
  for (const char* session : kSessions) {
    auto it = by_session.find(session);
    if (it == by_session.end()) continue;
    const Fit fit = sessions.contains(session) ? fit_of(sessions[session]) : Fit{};
    double scale = fit.ok ? fit.field_nT : 0;
    if (!(scale > 0)) {
      for (const auto& b : it->second) scale += b.norm() / static_cast<double>(it->second.size());
    }
    auto flat = [&](bool corrected) {
      std::vector<float> v;
      for (const auto& b : it->second) {
        const Vec3 p = (corrected ? fit.apply(b) : b) / scale;
        for (int k = 0; k < 3; ++k) v.push_back(static_cast<float>(std::round(p[k] * 1e5) / 1e5));
      }
      return v;
    };
    out.push_back({{"name", std::string(session) + " raw"},
                   {"colour", colours(session).raw},
                   {"points", flat(false)}});
    if (fit.ok)
      out.push_back({{"name", std::string(session) + " corrected"},
                     {"colour", colours(session).corrected},
                     {"points", flat(true)}});
  }
  return out;
}

// Text inside <script>: "</" would end the element.
std::string script_safe(std::string s) {
  for (size_t at = 0; (at = s.find("</", at)) != std::string::npos; at += 3)
    s.replace(at, 2, "<\\/");
  return s;
}

constexpr const char* kStyle = R"(
body { font: 14px/1.45 system-ui, sans-serif; color: #111; max-width: 980px; margin: 24px auto; padding: 0 16px; }
h1 { font-size: 22px; margin-bottom: 4px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ccc; }
h3 { font-size: 15px; }
table { border-collapse: collapse; margin: 8px 0; } th, td { padding: 3px 8px; text-align: left; vertical-align: top; }
table.meta th, table.params th { color: #444; font-weight: 600; width: 230px; }
table.t5 td, table.t5 th { text-align: right; border-bottom: 1px solid #eee; }
table.matrix td { font-family: ui-monospace, monospace; padding: 1px 8px 1px 0; }
.sd, .note { color: #666; font-size: 12px; } .ok { color: #166534; font-weight: 600; } .bad { color: #b91c1c; font-weight: 700; }
.warnings li { margin: 3px 0; } .error { color: #b91c1c; }
svg.chart { display: block; margin: 12px 0; max-width: 100%; height: auto; }
svg .title { font-weight: 600; font-size: 13px; } svg .tick, svg .legend { font-size: 11px; fill: #333; }
svg .label { font-size: 12px; fill: #333; } svg .frame { fill: none; stroke: #999; } svg .grid { stroke: #e5e5e5; }
svg .zero { stroke: #666; }
#view3d { width: 100%; height: 520px; border: 1px solid #ccc; position: relative; touch-action: none; }
#view3d-legend label { margin-right: 14px; font-size: 13px; }
@media print { #view3d, #view3d-legend, .screen-only { display: none; } body { margin: 0; max-width: none; }
  section { break-inside: avoid; } }
)";

constexpr const char* kViewer = R"(
(function () {
  var status = document.getElementById('view3d-status');
  var box = document.getElementById('view3d');
  var legend = document.getElementById('view3d-legend');
  var errors = 0;
  window.addEventListener('error', function () { errors++; status.dataset.errors = errors; });
  function say(state, text) { status.dataset.state = state; status.textContent = text; }
  if (typeof THREE === 'undefined') { say('unavailable', 'The 3-D view needs three.js: ' + MAGRIG_THREE_MISSING); return; }
  var renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    say('unavailable', 'The 3-D view needs WebGL, which this browser does not offer; the plots above show the same readings.');
    return;
  }
  var w = box.clientWidth, h = box.clientHeight;
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(w, h);
  box.appendChild(renderer.domElement);
  var scene = new THREE.Scene();
  scene.background = new THREE.Color(0xffffff);
  var camera = new THREE.PerspectiveCamera(40, w / h, 0.01, 100);
  camera.position.set(0, 0, 4.2);
  var group = new THREE.Group();
  group.rotation.set(-0.5, 0.6, 0);
  scene.add(group);
  var SphereG = THREE.SphereBufferGeometry || THREE.SphereGeometry;
  group.add(new THREE.LineSegments(new THREE.WireframeGeometry(new SphereG(1, 24, 12)),
                                   new THREE.LineBasicMaterial({ color: 0xdddddd })));
  group.add(new THREE.AxesHelper(1.4));
  var total = 0;
  MAGRIG_VIEW.forEach(function (s, i) {
    var g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(s.points, 3));
    var p = new THREE.Points(g, new THREE.PointsMaterial({ color: s.colour, size: 5, sizeAttenuation: false }));
    group.add(p);
    total += s.points.length / 3;
    var label = document.createElement('label');
    var box2 = document.createElement('input');
    box2.type = 'checkbox'; box2.checked = true;
    box2.addEventListener('change', function () { p.visible = box2.checked; render(); });
    label.appendChild(box2);
    var swatch = document.createElement('span');
    swatch.textContent = ' \u25CF ';
    swatch.style.color = s.colour;
    label.appendChild(swatch);
    label.appendChild(document.createTextNode(s.name + ' (' + s.points.length / 3 + ')'));
    legend.appendChild(label);
  });
  function render() { renderer.render(scene, camera); }
  var drag = null;
  box.addEventListener('pointerdown', function (e) { drag = { x: e.clientX, y: e.clientY }; box.setPointerCapture(e.pointerId); });
  box.addEventListener('pointermove', function (e) {
    if (!drag) return;
    group.rotation.y += (e.clientX - drag.x) * 0.01;
    group.rotation.x += (e.clientY - drag.y) * 0.01;
    drag = { x: e.clientX, y: e.clientY };
    render();
  });
  box.addEventListener('pointerup', function () { drag = null; });
  box.addEventListener('wheel', function (e) {
    e.preventDefault();
    camera.position.z = Math.min(20, Math.max(1.5, camera.position.z * (e.deltaY > 0 ? 1.1 : 0.9)));
    render();
  }, { passive: false });
  render();
  status.dataset.points = total;
  say('ready', total + ' readings, scaled by the fitted field (the corrected ones on the unit sphere; axes x red, y green, z blue): drag to turn, wheel to zoom.');
})();
)";

}  // namespace

// One sensor's fits (or why a session has none) and its Table 5.
std::string sensor_fits(const json& part) {
  std::string h;
  const json sessions = part.value("sessions", json::object());
  for (const char* s : kSessions) {
    if (part.contains("fit_errors") && part["fit_errors"].contains(s))
      h += "<p class=\"error\">Session " + std::string(s) + ": the fit failed: <code>" +
           escape_html(str(part["fit_errors"][s], "code")) + "</code> " +
           escape_html(str(part["fit_errors"][s], "message")) + "</p>";
    if (sessions.contains(s)) h += session_section(s, sessions[s]);
  }
  if (part.contains("comparison")) h += comparison_section(part["comparison"]);
  return h;
}

std::string render_report(const ReportInput& in) {
  const json& j = in.job;
  const json spec = j.value("spec", json::object());
  const json result = j.value("result", json::object());
  const json sessions = result.value("sessions", json::object());
  const std::string id = j.contains("job") ? j["job"].dump() : "?";
  std::string h = "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">";
  h += "<meta name=\"generator\" content=\"" + escape_html(in.generator) + "\">";
  h += "<title>magrig calibration report — job " + escape_html(id) + "</title><style>" +
       std::string(kStyle) + "</style></head><body>";
  h += "<h1>Calibration report — job " + escape_html(id) + "</h1>";
  // The job, the sensor, the site, the people and the times.
  const json sensor = spec.value("sensor", json::object());
  std::string state = escape_html(str(j, "state"));
  if (!str(j, "reason").empty())
    state += " <span class=\"note\">(" + escape_html(str(j, "reason")) + ")</span>";
  h += "<table class=\"meta\">";
  h += row("state", state);
  h += row("sensor", sensor.empty()
                         ? "<span class=\"note\">not named in the job spec (spec.sensor)</span>"
                         : escape_html(str(sensor, "model")) +
                               (str(sensor, "serial").empty()
                                    ? ""
                                    : ", serial " + escape_html(str(sensor, "serial"))));
  if (!str(sensor, "notes").empty()) h += row("sensor notes", escape_html(str(sensor, "notes")));
  h += row("operator", str(spec, "operator").empty()
                           ? "<span class=\"note\">not named (spec.operator)</span>"
                           : escape_html(str(spec, "operator")));
  const json site = in.site;
  std::string site_text = "inclination " + f(num(site, "inclination_deg"), 2) + "°, declination " +
                          f(num(site, "declination_deg"), 2) + "° (from the turntable's yaw zero)";
  if (site.contains("field_nT"))
    site_text = "total field " + f(num(site, "field_nT"), 0) + " nT, " + site_text;
  h += row("site", site_text);
  h += row("schedule", escape_html(str(spec, "schedule_name")) + ": " +
                           std::to_string(spec.value("schedule", json::array()).size()) +
                           " calibration and " +
                           std::to_string(spec.value("validation", json::array()).size()) +
                           " validation attitudes");
  std::string sessions_text;
  for (const auto& s : spec.value("sessions", json::array()))
    if (s.is_string())
      sessions_text += (sessions_text.empty() ? "" : ", ") + escape_html(s.get<std::string>());
  h += row("sessions", sessions_text);
  h += row("readings", std::to_string(spec.value("samples_per_pose", 0)) + " per pose (" +
                           std::to_string(spec.value("discard_per_pose", 0)) +
                           " discarded after each move), settle " + f(num(spec, "settle_s"), 2) +
                           " s; " + std::to_string(j.value("samples_stored", 0L)) + " stored");
  h += row("method requested", escape_html(str(spec, "method")));
  h += row("submitted", utc(num(j, "created", 0)));
  h += row("last change", utc(num(j, "updated", 0)));
  h += row("report", "made by " + escape_html(in.generator) + " at " + utc(in.generated_unix_s));
  h += "</table>";
  if (sessions.empty() && !result.contains("fit_errors"))
    h += "<p class=\"error\">This job has no result yet (it is " + escape_html(str(j, "state")) +
         "): the report shows what it has measured.</p>";
  const json sensors = result.value("sensors", json::object());
  std::string lead;  // the sensor the top level is (the one of a single `magnetometer`)
  if (sensors.is_object() && !sensors.empty()) {
    // A fixture of several: a section each, with its own fits, Table 5 and plots of its poses.
    for (const auto& [sensor, part] : sensors.items())
      if (lead.empty() && part.value("sessions", json::object()) == sessions) lead = sensor;
    for (const auto& [sensor, part] : sensors.items()) {
      json own = j;
      own["poses"] = json::array();
      for (const auto& p : j.value("poses", json::array()))
        if (str(p, "sensor") == sensor) own["poses"].push_back(p);
      h += "<section class=\"sensor\" id=\"sensor-" + escape_html(sensor) + "\"><h2>Sensor " +
           escape_html(sensor) + "</h2>";
      if (!str(part, "serial").empty())
        h += "<p>Serial " + escape_html(str(part, "serial")) + " (from the " +
             escape_html(str(part, "serial_source")) + ")</p>";
      if (!str(part, "failed").empty())
        h +=
            "<p class=\"error\">It stopped answering: " + escape_html(str(part, "failed")) + "</p>";
      h += sensor_fits(part) + pose_plots(own, part.value("sessions", json::object())) +
           coverage_plot(own, part.value("sessions", json::object())) + "</section>";
    }
    h += timing_section(result);
  } else {
    h += sensor_fits(result);
    h += timing_section(result);
    h += pose_plots(j, sessions);
    h += coverage_plot(j, sessions);
  }
  h += "<section><h2>Readings in 3-D" +
       (lead.empty() ? std::string() : " — sensor " + escape_html(lead)) +
       "</h2><p id=\"view3d-status\" data-state=\"loading\" "
       "data-errors=\"0\">The 3-D view needs JavaScript.</p><div id=\"view3d-legend\"></div>"
       "<div id=\"view3d\"></div><p class=\"note screen-only\">On screen only; the plots above "
       "print.</p></section>";
  h += "<script>var MAGRIG_VIEW = " + script_safe(view_data(in, sessions, lead).dump()) +
       ";\nvar MAGRIG_THREE_MISSING = " + script_safe(json(in.three_js_missing).dump()) +
       ";</script>";
  if (!in.three_js.empty()) h += "<script>" + script_safe(in.three_js) + "</script>";
  h += "<script>" + std::string(kViewer) + "</script>";
  return h + "</body></html>\n";
}

}  // namespace magrig::report
