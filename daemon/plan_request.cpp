#include "daemon/plan_request.hpp"

#include "calib/schedule_forecast.hpp"
#include "daemon/job_spec.hpp"
#include "daemon/session_time.hpp"
#include "protocol/api.hpp"
#include "protocol/json_reader.hpp"
#include "protocol/plan_json.hpp"

namespace magrig::daemon {

namespace {
constexpr int kMaxPlanPoses = 100;  // as a job spec's {"plan": …}
constexpr int kMaxRestarts = 50;
// PLAN's cost grows with count × restarts (each restart an exchange over every pose): capped so
// that one read-only client's PLAN is seconds, not the minute that 100 poses × 50 restarts of
// the vector model took. 800 is the largest count at the default 8 restarts.
constexpr int kMaxPlanCost = 800;
}  // namespace

Result<nlohmann::json, PlanRefusal> plan_reply(const nlohmann::json& body,
                                               const config::DaemonConfig& config,
                                               double delivered_hz) {
  protocol::Reader r(body, "PLAN");
  r.known("class");
  r.known("id");
  PlanRequest req = rig_plan_request(config);
  r.integer("count", req.count, 1, kMaxPlanPoses);
  std::string criterion = "d", model = "ellipsoid";
  r.choice("criterion", criterion, {"d", "a", "offset"});
  r.choice("model", model, {"ellipsoid", "vector"});
  r.integer("restarts", req.restarts, 1, kMaxRestarts);
  double seed = 1;
  r.number("seed", seed, 0, 9007199254740992.0);
  SessionTiming timing{
      0.5, config.magnetometers.front().discard_per_pose,
      config.magnetometers.front().samples_per_pose, sample_rate_hz(config, delivered_hz),
      std::chrono::duration<double>(config.turntable.rig().in_position_time).count()};
  r.number("settle_s", timing.settle_s, 0, 600);
  r.integer("samples_per_pose", timing.readings, 1, 10000);
  r.integer("discard_per_pose", timing.discard, 0, 10000);
  if (auto e = r.finish()) return PlanRefusal{protocol::errc::bad_request, *e};
  if (req.count * req.restarts > kMaxPlanCost)
    return PlanRefusal{protocol::errc::bad_request,
                       "PLAN: count × restarts is at most " + std::to_string(kMaxPlanCost) +
                           " (e.g. 100 poses × 8 restarts, 18 × 44); got " +
                           std::to_string(req.count) + " × " + std::to_string(req.restarts) +
                           " = " + std::to_string(req.count * req.restarts)};
  req.criterion = *parse_plan_criterion(criterion);
  req.model = *parse_method(model);
  req.seed = static_cast<std::uint64_t>(seed);
  auto c = plan_and_compare(req, rig_motion(config), timing);
  if (!c)
    return PlanRefusal{c.error().code == Errc::degenerate ? protocol::errc::unplannable
                                                          : protocol::errc::bad_request,
                       "PLAN: " + c.error().message};
  auto j = protocol::to_json(*c);
  j["request"] = protocol::to_json(req, timing);
  return j;
}

}  // namespace magrig::daemon
