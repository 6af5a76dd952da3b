// The calibration report as a lab engineer meets it: a real job on the simulator, `magrigctl
// report`, and the file opened offline in a real browser (Debian's headless Chromium, with every
// network request sent to a closed port): the plots are there, the 3-D view is drawn, no script
// fails, and a screenshot is taken.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>

#include "api_test_helpers.hpp"
#include "report/job_report.hpp"
#include "report/svg_chart.hpp"

using namespace magrig::testing;
using nlohmann::json;

namespace {

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

const char* chromium() {
  for (const char* p : {"/usr/bin/chromium", "/usr/bin/chromium-browser"})
    if (std::filesystem::exists(p)) return p;
  return nullptr;
}

// Headless Chromium on the file, offline: a proxy on a closed port makes any fetch fail.
// SwiftShader gives it WebGL without a GPU. Returns what `args` makes it print.
std::string browse(const std::string& file, const std::string& args, const std::string& dir,
                   std::string* log = nullptr) {
  const std::string log_file = dir + "/chromium.log";
  const std::string cmd = std::string(chromium()) +
                          " --headless=new --no-sandbox --no-first-run --disable-extensions "
                          "--proxy-server=127.0.0.1:9 --use-angle=swiftshader "
                          "--enable-unsafe-swiftshader --enable-logging=stderr --v=0 "
                          "--user-data-dir=" +
                          dir + "/chromium-profile " + args + " file://" + file + " 2>" + log_file;
  std::string out = run_command(cmd);
  if (log) *log = slurp(log_file);
  return out;
}

// A finished two-session job with validation attitudes, the operator's steps taken as a person
// takes them (the block mounted on the simulator's probe before the with-iron session).
long run_job(ApiClient& c, SimProcess& sim, const json& extra) {
  json spec = small_spec();
  spec["schedule"]["count"] = 12;
  for (auto it = extra.begin(); it != extra.end(); ++it) spec[it.key()] = it.value();
  auto sub = call(c, {{"class", "SUBMIT"}, {"spec", spec}});
  EXPECT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub.value("job", 0L);
  auto j = until(c, id, [](const json& j) { return waiting_for(j, "remove the iron block"); });
  EXPECT_EQ(call(c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  j = until(c, id, [](const json& j) { return waiting_for(j, "mount the iron block"); });
  EXPECT_EQ(sim.ctl("iron on"), "OK iron on");
  EXPECT_EQ(call(c, {{"class", "CONFIRM"}, {"job", id}})["class"], "OK");
  j = until(c, id, [](const json& j) { return j["state"] == "done" || j["state"] == "failed"; });
  EXPECT_EQ(j["state"], "done") << j.dump();
  return id;
}

}  // namespace

TEST(Report, OpensOfflineInChromiumWithItsPlotsAndA3dViewAndNoScriptError) {
  if (!chromium()) GTEST_SKIP() << "needs Debian's chromium";
  TempDir dir;
  SimProcess sim({"--seed", "12", "--magnetometer-protocol", "ascii-line"});
  DaemonProcess d(sim_daemon_config(sim, dir.path, true), dir.path);
  auto c = connect(d);
  // A sensor named by a careless script: markup in its serial must stay text.
  const long id = run_job(*c, sim,
                          {{"operator", "A. Engineer"},
                           {"sensor",
                            {{"model", "FVM-400"},
                             {"serial", "<script>document.title='pwned'</script>"},
                             {"notes", "probe 7 & spare cable"}}}});
  const std::string file = dir.path + "/report.html";
  const std::string ctl = std::string(MAGRIG_BIN_DIR) + "/magrigctl --socket " + d.socket();
  ASSERT_EQ(std::system((ctl + " report " + std::to_string(id) + " -o " + file).c_str()), 0);
  const std::string html = slurp(file);
  ASSERT_GT(html.size(), 100000u);  // three.js is inlined
  // Self-contained: the markup names nothing to fetch (the only URL is SVG's namespace name,
  // never fetched; three.js's own text mentions URLs in its comments and loaders, and the
  // browser below runs with every request refused).
  std::string markup;
  for (size_t at = 0;;) {
    const size_t open = html.find("<script>", at);
    markup += html.substr(at, open == std::string::npos ? std::string::npos : open - at);
    if (open == std::string::npos) break;
    at = html.find("</script>", open) + 9;
  }
  EXPECT_LT(markup.size(), html.size() / 4);
  EXPECT_EQ(markup.find("src="), std::string::npos);
  EXPECT_EQ(markup.find("<link"), std::string::npos);
  EXPECT_EQ(markup.find("https://"), std::string::npos);
  EXPECT_EQ(
      std::regex_replace(markup, std::regex("http://www\\.w3\\.org/2000/svg"), "").find("http://"),
      std::string::npos);
  EXPECT_EQ(html.find("<script>document.title"), std::string::npos);
  EXPECT_NE(html.find("&lt;script&gt;document.title"), std::string::npos);
  EXPECT_NE(html.find("probe 7 &amp; spare cable"), std::string::npos);
  EXPECT_NE(html.find("A. Engineer"), std::string::npos);
  EXPECT_NE(html.find("<h2>Session times</h2>"), std::string::npos);
  EXPECT_NE(html.find("measured / predicted"), std::string::npos);
  // Table 5, both sessions' parameters, the four kinds of plot.
  for (const char* text : {"Session without_iron", "Session with_iron", "Table 5",
                           "Residual per calibration pose", "Total field per calibration pose",
                           "Total field per validation attitude", "Field directions"})
    EXPECT_NE(html.find(text), std::string::npos) << text;
  size_t svgs = 0;
  for (size_t at = 0; (at = html.find("<svg", at)) != std::string::npos; ++at) ++svgs;
  EXPECT_EQ(svgs, 4u);

  std::string log;
  const std::string dom = browse(file, "--dump-dom", dir.path, &log);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(dom, m, std::regex("<p id=\"view3d-status\"[^>]*>")))
      << dom.substr(0, 2000) << log;
  const std::string status = m[0];
  EXPECT_NE(status.find("data-state=\"ready\""), std::string::npos) << status << "\n" << log;
  EXPECT_NE(status.find("data-errors=\"0\""), std::string::npos) << status;
  // Every stored reading not rejected as a spike is a point (fewer than the cap here).
  const json j = call(*c, {{"class", "JOB"}, {"job", id}});
  long kept = 0;
  for (const auto& p : j["poses"]) kept += p["samples"].get<long>();
  EXPECT_NE(status.find("data-points=\"" + std::to_string(kept * 2) + "\""), std::string::npos)
      << status << " kept " << kept;  // raw and corrected of each
  EXPECT_NE(dom.find("<canvas"), std::string::npos);
  EXPECT_NE(dom.find("<title>magrig calibration report — job " + std::to_string(id) + "</title>"),
            std::string::npos);  // the serial's markup stayed text: no script of it ran
  EXPECT_EQ(log.find("Uncaught"), std::string::npos) << log;
  EXPECT_EQ(log.find(":ERROR:CONSOLE"), std::string::npos) << log;

  const std::string png = dir.path + "/report.png";
  browse(file, "--window-size=1100,5200 --screenshot=" + png, dir.path);
  const std::string shot = slurp(png);
  ASSERT_GT(shot.size(), 24u);
  EXPECT_EQ(shot.substr(1, 3), "PNG");
  // A page of plots and a drawn view compresses far worse than a blank one (a few kB).
  EXPECT_GT(shot.size(), 100000u);
  if (const char* keep = std::getenv("MAGRIG_KEEP_REPORT"))
    std::filesystem::copy_file(png, std::string(keep) + ".png",
                               std::filesystem::copy_options::overwrite_existing),
        std::filesystem::copy_file(file, std::string(keep) + ".html",
                                   std::filesystem::copy_options::overwrite_existing);
}

TEST(Report, WithoutThreeJsTheReportSaysWhyAndTheRestWorks) {
  if (!chromium()) GTEST_SKIP() << "needs Debian's chromium";
  TempDir dir;
  SimProcess sim({"--seed", "13", "--magnetometer-protocol", "ascii-line"});
  json config = sim_daemon_config(sim, dir.path, true);
  config["report"] = {{"three_js", dir.path + "/no-three.min.js"}};
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = run_job(*c, sim, json::object());
  auto r = call(*c, {{"class", "REPORT"}, {"job", id}});
  ASSERT_EQ(r["class"], "REPORT") << r.dump().substr(0, 500);
  const std::string file = dir.path + "/report.html";
  std::ofstream(file) << r["html"].get<std::string>();
  std::string log;
  const std::string dom = browse(file, "--dump-dom", dir.path, &log);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(dom, m, std::regex("<p id=\"view3d-status\"[^>]*>[^<]*")));
  const std::string status = m[0];
  EXPECT_NE(status.find("data-state=\"unavailable\""), std::string::npos) << status;
  EXPECT_NE(status.find("no-three.min.js"), std::string::npos) << status;
  EXPECT_NE(status.find("libjs-three"), std::string::npos) << status;
  EXPECT_EQ(log.find("Uncaught"), std::string::npos) << log;
  EXPECT_NE(dom.find("Session with_iron"), std::string::npos);
  // A job that does not exist, and one without a number.
  EXPECT_EQ(call(*c, {{"class", "REPORT"}, {"job", 99}})["code"], "not_found");
  EXPECT_EQ(call(*c, {{"class", "REPORT"}})["code"], "bad_request");
}

TEST(ReportCharts, EscapeAndTicksAndEmptyData) {
  using namespace magrig::report;
  EXPECT_EQ(escape_html("<a href=\"x\">&'</a>"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;&lt;/a&gt;");
  ChartOptions o;
  o.title = "t <1>";
  const std::string empty = svg_chart({}, o);
  EXPECT_NE(empty.find("no data"), std::string::npos);
  EXPECT_NE(empty.find("t &lt;1&gt;"), std::string::npos);
  Series s{"r", "#000", {1, 2, 3}, {-2.5, 0.5, 7.25}, Series::Kind::bars, {false, true, false}};
  const std::string bars = svg_chart({s}, o);
  EXPECT_EQ(std::count(bars.begin(), bars.end(), '\n'), 0);
  size_t rects = 0;
  for (size_t at = 0; (at = bars.find("<rect", at)) != std::string::npos; ++at) ++rects;
  EXPECT_EQ(rects, 1u + 3u + 1u);  // the frame, three bars, the legend's swatch
  EXPECT_NE(bars.find("fill=\"none\" stroke=\"#000\""), std::string::npos);  // the hollow one
  // Round ticks cover the range: −2.5 … 7.25 with a step of 2 from −2 to 6 at least.
  for (const char* t : {">-2<", ">0<", ">2<", ">4<", ">6<"})
    EXPECT_NE(bars.find(t), std::string::npos) << t;
}
