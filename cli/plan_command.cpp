#include "cli/plan_command.hpp"

#include <cstdio>
#include <iostream>

#include "calib/attitude.hpp"
#include "calib/pose_planning.hpp"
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

}  // namespace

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
  if (!(args.rate_deg_per_s > 0) || !(args.acceleration_deg_per_s2 > 0) || args.settle_s < 0 ||
      args.samples < 1 || args.discard < 0 || !(args.sample_rate_hz > 0)) {
    err << "magrigctl plan: rates, acceleration and sample rate must be > 0, settle ≥ 0, "
           "samples ≥ 1, discard ≥ 0\n";
    return kExitInput;
  }
  RigMotion motion;
  for (auto& a : motion) a = {args.rate_deg_per_s, args.acceleration_deg_per_s2, false};
  const SessionTiming timing{args.settle_s, args.discard, args.samples, args.sample_rate_hz};

  auto plan = plan_attitudes(req);
  if (!plan) {
    err << "magrigctl plan: " << plan.error().message << "\n";
    return plan.error().code == Errc::degenerate ? kExitUnplannable : kExitInput;
  }
  // A schedule with its predicted sd (the plan's own, computed as it was planned; the others'
  // evaluated here), ordered and timed.
  const auto forecast = [&](std::string name,
                            const Result<Plan>& e) -> std::optional<protocol::ScheduleForecast> {
    if (!e) return std::nullopt;
    const auto& att = e->attitudes;
    protocol::ScheduleForecast f;
    f.name = std::move(name);
    f.sd_per_noise = e->sd_per_noise;
    f.log_det = e->log_det;
    std::vector<int> given(att.size());
    for (size_t i = 0; i < att.size(); ++i) given[i] = static_cast<int>(i);
    f.travel_as_given_s = travel_s(att, given, motion);
    f.order = order_attitudes(att, motion);
    for (int i : f.order.order) f.attitudes.push_back(att[static_cast<size_t>(i)]);
    f.time = predict_session_time(att, f.order.order, motion, timing);
    return f;
  };
  std::vector<protocol::ScheduleForecast> all;
  all.push_back(*forecast("plan " + std::to_string(req.count) + " (" +
                              std::string(to_string(req.criterion)) + ", " + args.model + ")",
                          plan));
  const AttitudeLimits limits{
      std::min(std::abs(req.reach.pitch.min_deg), std::abs(req.reach.pitch.max_deg)),
      std::min(std::abs(req.reach.roll.min_deg), std::abs(req.reach.roll.max_deg))};
  const Vec3 u = field_vector_lab(1, req.inclination_deg, req.declination_deg);
  if (auto g = forecast("generated " + std::to_string(req.count),
                        evaluate_attitudes(spread_attitudes(req.count, limits, u, 1), req)))
    all.push_back(*g);
  if (auto p = forecast("paper-18", evaluate_attitudes(paper_18_attitudes(), req)))
    all.push_back(*p);

  if (args.json) {
    nlohmann::json j = {{"plan", protocol::to_json(all[0])}, {"compare", nlohmann::json::array()}};
    for (size_t i = 1; i < all.size(); ++i) j["compare"].push_back(protocol::to_json(all[i]));
    out << j.dump() << "\n";
    return 0;
  }
  out << "plan: " << req.count << " poses for the " << args.model << " model, criterion "
      << to_string(req.criterion) << "; reach yaw " << args.yaw << ", pitch " << args.pitch
      << ", roll " << args.roll << " deg; site inclination " << fmt("%.1f", req.inclination_deg)
      << ", declination " << fmt("%.1f", req.declination_deg) << " deg\n";
  out << "   # yaw_deg pitch_deg roll_deg   (in visiting order)\n";
  for (size_t i = 0; i < all[0].attitudes.size(); ++i) {
    const auto& a = all[0].attitudes[i];
    out << fmt("%4.0f", double(i + 1)) << fmt("%8.1f", a.yaw_deg) << fmt("%10.1f", a.pitch_deg)
        << fmt("%9.1f", a.roll_deg) << "\n";
  }
  out << "predicted offset sd per nT of noise (one reading per pose), and session time\n"
      << "(moves + settle + readings; operator steps excluded):\n";
  out << "  schedule                      sd x     sd y     sd z   time_s  (moves as given)\n";
  for (const auto& f : all) {
    std::string name = f.name;
    name.resize(28, ' ');
    out << "  " << name << fmt("%8.3f", f.sd_per_noise.offset_nT.x())
        << fmt("%9.3f", f.sd_per_noise.offset_nT.y()) << fmt("%9.3f", f.sd_per_noise.offset_nT.z())
        << fmt("%9.1f", f.time.total_s()) << "  (" << fmt("%.1f", f.time.moves_s) << " s of moves; "
        << fmt("%.1f", f.travel_as_given_s) << " as given)\n";
  }
  return 0;
}

}  // namespace magrig::cli
