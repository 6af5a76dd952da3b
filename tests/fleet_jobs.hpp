#pragma once
// Finished jobs written straight into a store, for the fleet's tests and benchmark: poses of
// random fields with their readings, a result of one sensor (its serial, one session's
// calibration with sd, a Table 5 row), then the final state (which puts it in the outbox).
#include <nlohmann/json.hpp>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "daemon/store.hpp"

namespace magrig::testing {

using daemon::JobState;
using daemon::PoseRecord;
using daemon::SampleRecord;
using daemon::Store;
using nlohmann::json;

// A finished job in the store: `poses` poses of `readings` readings each (random fields), a
// result of one sensor with its serial and one session's calibration, then its final state.
inline long add_finished_job(Store& store, std::mt19937_64& rng, int poses, int readings,
                             JobState final_state, const std::string& serial = "UNIT-1") {
  std::normal_distribution<double> field(0, 30000);
  auto id = store.create_job(R"({"schedule_name":"paper-18"})", "paper-18");
  if (!id) throw std::runtime_error(id.error());
  for (int p = 0; p < poses; ++p) {
    PoseRecord rec;
    rec.job = id.value();
    rec.session = "without_iron";
    rec.pose = p;
    rec.target = rec.actual = Attitude{10.0 * p, 5.0, -5.0};
    rec.mean_nT = Vec3(field(rng), field(rng), field(rng));
    rec.spread_nT = 1.25;
    rec.num_samples = readings;
    rec.t_start = 1.8e9 + p;
    rec.t_end = rec.t_start + 0.5;
    std::vector<SampleRecord> samples;
    for (int k = 0; k < readings; ++k)
      samples.push_back({rec.t_start + k * 1e-3 + 1.0 / 3,
                         rec.mean_nT + Vec3(field(rng), field(rng), field(rng)) * 1e-4, k == 0});
    if (auto s = store.add_pose(rec, samples); !s) throw std::runtime_error(s.error());
  }
  const json result{
      {"serial", serial},
      {"serial_source", "spec"},
      {"serials", {{"m0", serial}}},
      {"sessions",
       {{"without_iron",
         {{"method", "ellipsoid"},
          {"offset_nT", {112.5, -821.0, 269.8}},
          {"sd", {{"offset_nT", {0.31, 0.35, 2.0}}, {"matrix", {{1e-5}}}}},
          {"matrix", {{1.0, 0, 0}, {0, 1.0, 0}, {0, 0, 1.0}}},
          {"noise_nT", 1.02},
          {"field_nT", 46520.0},
          {"residual_rms_nT", 0.98},
          {"poses", poses},
          {"summary", {{"usable", true}}}}}}},
      {"comparison", {{"rows", {{{"pose", 1}, {"without_iron_corrected_nT", 46521.5}}}}}}};
  if (auto s = store.set_result(id.value(), result.dump()); !s) throw std::runtime_error(s.error());
  if (auto s = store.set_state(id.value(), final_state, final_state == JobState::done ? "" : "x");
      !s)
    throw std::runtime_error(s.error());
  return id.value();
}

}  // namespace magrig::testing
