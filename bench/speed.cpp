// Speed benchmarks (Google Benchmark): the one-pass direct fit of 10⁶ samples (target ≤ 30 ms on
// the 2-core machine), the robust refinement of 18 poses (target ≤ 2 ms), and planning 18 poses
// (issue 12: ≤ 1 s, three- and two-axis tables, ellipsoid and vector) and ordering them.
#include <benchmark/benchmark.h>

#include "calib/calibration.hpp"
#include "calib/direct_fit.hpp"
#include "calib/pose_order.hpp"
#include "calib/pose_planner.hpp"
#include "calib/pose_planning.hpp"
#include "sim/physics.hpp"

using namespace magrig;

namespace {

std::vector<Vec3> samples(int n) {
  std::mt19937_64 rng(1);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  std::normal_distribution<double> noise(0, 1);
  std::vector<Vec3> out;
  out.reserve(n);
  for (int i = 0; i < n; ++i)
    out.push_back(sim::true_reading(sensor, m, {yaw(rng), tilt(rng), tilt(rng)}) +
                  sim::draw_xyz([&] { return noise(rng); }));
  return out;
}

void BM_DirectFit1M(benchmark::State& state) {
  const auto data = samples(1'000'000);
  for (auto _ : state) {
    ScatterAccumulator acc;
    acc.add(data);
    auto q = li_griffiths_fit(acc.scatter());
    auto g = ellipsoid_from_quadric(*q);
    benchmark::DoNotOptimize(g);
  }
  state.SetItemsProcessed(state.iterations() * static_cast<long>(data.size()));
}
BENCHMARK(BM_DirectFit1M)->Unit(benchmark::kMillisecond);

void BM_Refine18(benchmark::State& state) {
  std::mt19937_64 rng(2);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  std::vector<Observation> obs;
  for (const auto& a : spread_attitudes(18, {60, 60}, m, 7))
    obs.push_back(sim::measure_pose(sensor, m, a, 1.0, 1, rng));
  FitOptions opt;
  opt.method = state.range(0) == 0 ? Method::ellipsoid : Method::vector;
  for (auto _ : state) {
    auto cal = fit(obs, opt);
    benchmark::DoNotOptimize(cal);
  }
}
BENCHMARK(BM_Refine18)->Arg(0)->Arg(1)->ArgName("vector")->Unit(benchmark::kMillisecond);

// The timed loop of the robust fits, with the number of poses each rejected.
void time_fits(benchmark::State& state, const std::vector<Observation>& obs,
               const FitOptions& opt) {
  for (auto _ : state) {
    auto cal = fit(obs, opt);
    if (!cal) state.SkipWithError(cal.error().message.c_str());
    benchmark::DoNotOptimize(cal);
    state.counters["rejected"] = cal ? double(cal->rejected.size()) : -1;
  }
}

// 30 and 40 poses, clean or with a fifth displaced by 10 σ radially: the best-subset search's
// null replicates (docs/method.md, robustness step 5) stop within a few on a clean set and run
// all 199 when a group of poses stands out.
void BM_Refine(benchmark::State& state) {
  std::mt19937_64 rng(3);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  const int poses = static_cast<int>(state.range(2));
  std::vector<Observation> obs;
  for (const auto& a : spread_attitudes(poses, {60, 60}, m, 7))
    obs.push_back(sim::measure_pose(sensor, m, a, 1.0, 4, rng));
  if (state.range(1) == 1)
    for (int i = 0; i < poses / 5; ++i) {
      auto& o = obs[static_cast<size_t>(5 * i + 2)];
      const Vec3 radial = (o.field_nT - sensor.offset_nT).normalized();
      o.field_nT += (i % 2 ? -10.0 : 10.0) * 0.5 * radial;  // 10 σ of a mean of 4 at 1 nT
    }
  FitOptions opt;
  opt.method = state.range(0) == 0 ? Method::ellipsoid : Method::vector;
  opt.reference_field_nT = m.norm();
  time_fits(state, obs, opt);
}
BENCHMARK(BM_Refine)
    ->ArgsProduct({{0, 1}, {0, 1}, {30, 40}})
    ->ArgNames({"vector", "displaced", "poses"})
    ->Unit(benchmark::kMillisecond);

// The slowest small fits known: 40 poses with three displaced radially by a few σ (7 σ for
// ellipsoid, 10 σ for vector), so step 5's search draws all its null replicates and only the
// members' own tests refuse the sets it tries (docs/method.md).
void BM_RefineSlowest(benchmark::State& state) {
  std::mt19937_64 rng(11);
  const auto sensor = sim::random_sensor(rng);
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  const bool vector = state.range(0) == 1;
  const double displaced_sd = vector ? 10 : 7;
  std::vector<Observation> obs;
  for (const auto& a : spread_attitudes(40, {60, 60}, m, 7))
    obs.push_back(sim::measure_pose(sensor, m, a, 1.0, 4, rng));
  for (int i = 0; i < 3; ++i) {
    auto& o = obs[static_cast<size_t>(13 * i + 1)];
    o.field_nT += displaced_sd * 0.5 * (o.field_nT - sensor.offset_nT).normalized();
  }
  FitOptions opt;
  opt.method = vector ? Method::vector : Method::ellipsoid;
  opt.reference_field_nT = m.norm();
  time_fits(state, obs, opt);
}
BENCHMARK(BM_RefineSlowest)->Arg(0)->Arg(1)->ArgName("vector")->Unit(benchmark::kMillisecond);

void BM_Plan18(benchmark::State& state) {
  PlanRequest req;
  req.model = state.range(0) == 0 ? Method::ellipsoid : Method::vector;
  if (state.range(1) == 2) req.reach.roll = {0, 0};
  for (auto _ : state) {
    auto plan = plan_attitudes(req);
    benchmark::DoNotOptimize(plan);
  }
}
BENCHMARK(BM_Plan18)
    ->ArgsProduct({{0, 1}, {3, 2}})
    ->ArgNames({"vector", "axes"})
    ->Unit(benchmark::kMillisecond);

// Ordering: exact (Held–Karp) at 18 poses, the heuristic at 60.
void BM_Order(benchmark::State& state) {
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> yaw(0, 360), tilt(-60, 60);
  std::vector<Attitude> att;
  for (int i = 0; i < state.range(0); ++i) att.push_back({yaw(rng), tilt(rng), tilt(rng)});
  for (auto _ : state) {
    auto order = order_attitudes(att, RigMotion{});
    benchmark::DoNotOptimize(order);
  }
}
BENCHMARK(BM_Order)->Arg(18)->Arg(60)->ArgName("poses")->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
