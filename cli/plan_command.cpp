#include "cli/plan_command.hpp"

#include <cstdio>
#include <iostream>

#include "calib/schedule_forecast.hpp"
#include "cli/reply_fields.hpp"
#include "protocol/plan_json.hpp"

namespace magrig::cli {
namespace {

constexpr int kExitInput = 2;
constexpr int kExitUnplannable = 3;

std::optional<AxisReach> parse_reach(const std::string& s) {
  const auto colon = s.find(':');
  if (colon == std::string::npos) return std::nullopt;
  try {
    size_t used = 0;
    const double lo = std::stod(s.substr(0, colon), &used);
    if (used != colon) return std::nullopt;
    const std::string hi_text = s.substr(colon + 1);
    const double hi = std::stod(hi_text, &used);
    if (used != hi_text.size()) return std::nullopt;
    return AxisReach{lo, hi};
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

std::string range_text(const nlohmann::json& r) {
  return fmt("%g", r.at(0).get<double>()) + ":" + fmt("%g", r.at(1).get<double>());
}

}  // namespace

nlohmann::json plan_message(const PlanArgs& args) {
  nlohmann::json m = {{"class", "PLAN"},
                      {"count", args.count},
                      {"criterion", args.criterion},
                      {"model", args.model},
                      {"restarts", args.restarts}};
  if (args.settle_s) m["settle_s"] = *args.settle_s;
  if (args.samples) m["samples_per_pose"] = *args.samples;
  if (args.discard) m["discard_per_pose"] = *args.discard;
  return m;
}

void print_plan(const nlohmann::json& j, std::ostream& out) {
  const auto& q = j.at("request");
  out << "plan: " << whole_number_at(q, "count") << " poses for the "
      << q.at("model").get<std::string>() << " model, criterion "
      << q.at("criterion").get<std::string>() << "; reach yaw "
      << range_text(q.at("reach").at("yaw_deg")) << ", pitch "
      << range_text(q.at("reach").at("pitch_deg")) << ", roll "
      << range_text(q.at("reach").at("roll_deg")) << " deg; site inclination "
      << fmt("%.1f", q.at("site").at("inclination_deg").get<double>()) << ", declination "
      << fmt("%.1f", q.at("site").at("declination_deg").get<double>()) << " deg\n";
  out << "   # yaw_deg pitch_deg roll_deg   (in visiting order)\n";
  const auto& att = j.at("plan").at("attitudes");
  for (size_t i = 0; i < att.size(); ++i)
    out << fmt("%4.0f", double(i + 1)) << fmt("%8.1f", att.at(i).at(0).get<double>())
        << fmt("%10.1f", att.at(i).at(1).get<double>())
        << fmt("%9.1f", att.at(i).at(2).get<double>()) << "\n";
  const auto& t = q.at("timing");
  out << "predicted offset sd per nT of noise (one reading per pose), and session time\n"
      << "(moves + in position " << fmt("%g", t.at("in_position_s").get<double>()) << " s + settle "
      << fmt("%g", t.at("settle_s").get<double>()) << " s + " << whole_number_at(t, "discard")
      << " discarded and " << whole_number_at(t, "readings") << " readings at "
      << fmt("%g", t.at("sample_rate_hz").get<double>())
      << " Hz per pose; operator steps excluded):\n";
  out << "  schedule                      sd x     sd y     sd z   time_s  (moves as given)\n";
  std::vector<nlohmann::json> all{j.at("plan")};
  for (const auto& c : j.at("compare")) all.push_back(c);
  for (const auto& f : all) {
    std::string name = f.at("name");
    name.resize(28, ' ');
    const auto& sd = f.at("sd_per_nT_noise").at("offset_nT");
    out << "  " << name << fmt("%8.3f", sd.at(0).get<double>())
        << fmt("%9.3f", sd.at(1).get<double>()) << fmt("%9.3f", sd.at(2).get<double>())
        << fmt("%9.1f", f.at("session_time_s").at("total").get<double>()) << "  ("
        << fmt("%.1f", f.at("session_time_s").at("moves").get<double>()) << " s of moves; "
        << fmt("%.1f", f.at("travel_as_given_s").get<double>()) << " as given)\n";
  }
}

int run_plan(const PlanArgs& args, std::ostream& out, std::ostream& err) {
  PlanRequest req;
  req.count = args.count;
  req.inclination_deg = args.inclination_deg;
  req.declination_deg = args.declination_deg;
  req.restarts = args.restarts;
  const auto model = parse_method(args.model);
  if (!model || (*model != Method::ellipsoid && *model != Method::vector)) {
    err << "magrigctl plan: --model " << args.model << ": plans are for ellipsoid or vector\n";
    return kExitInput;
  }
  req.model = *model;
  const auto criterion = parse_plan_criterion(args.criterion);
  if (!criterion) {
    err << "magrigctl plan: --criterion " << args.criterion << ": one of d, a, offset\n";
    return kExitInput;
  }
  req.criterion = *criterion;
  const std::pair<const char*, const std::string*> axes[] = {
      {"--yaw", &args.yaw}, {"--pitch", &args.pitch}, {"--roll", &args.roll}};
  AxisReach* reach[] = {&req.reach.yaw, &req.reach.pitch, &req.reach.roll};
  for (int k = 0; k < 3; ++k) {
    const auto r = parse_reach(*axes[k].second);
    if (!r) {
      err << "magrigctl plan: " << axes[k].first << " " << *axes[k].second
          << ": expected MIN:MAX in degrees, e.g. -60:60 (or 0:0 for a fixed axis)\n";
      return kExitInput;
    }
    *reach[k] = *r;
  }
  const SessionTiming timing{args.settle_s.value_or(0.5), args.discard.value_or(0),
                             args.samples.value_or(10), args.sample_rate_hz, args.in_position_s};
  if (!(args.rate_deg_per_s > 0) || !(args.acceleration_deg_per_s2 > 0) ||
      !(timing.settle_s >= 0) || !(timing.in_position_s >= 0) || timing.readings < 1 ||
      timing.discard < 0 || !(timing.sample_rate_hz > 0)) {
    err << "magrigctl plan: rates, acceleration and sample rate must be > 0, settle ≥ 0, "
           "samples ≥ 1, discard ≥ 0\n";
    return kExitInput;
  }
  RigMotion motion;
  for (auto& a : motion) a = {args.rate_deg_per_s, args.acceleration_deg_per_s2, false};
  auto c = plan_and_compare(req, motion, timing);
  if (!c) {
    err << "magrigctl plan: " << c.error().message << "\n";
    return c.error().code == Errc::degenerate ? kExitUnplannable : kExitInput;
  }
  nlohmann::json j = protocol::to_json(*c);
  j["request"] = protocol::to_json(req, timing);
  if (args.json)
    out << j.dump() << "\n";
  else
    print_plan(j, out);
  return 0;
}

}  // namespace magrig::cli
