// Accuracy benchmark (Monte Carlo): the ellipsoid fit's offset scatter against the library's own
// Cramér–Rao figure, its bias, and the corrected total-field RMS at held-out attitudes, for 18
// well-spread attitudes within pitch and roll ±60° and for the seed paper's 18 attitudes.
// Prints a table; exits 1 if the well-spread targets are missed (registered in CTest).
//   sd(offset) ≤ 1.2 × CRB, |bias| < 0.2 sd, held-out corrected RMS ≤ 1.1 σ.
// Held-out attitudes are single noisy readings, so their corrected total field carries the
// reading's own radial noise (σ) plus the calibration's error at that attitude. With one reading
// per calibration pose the latter is about σ·sqrt(p/N) = 0.7σ for p = 9, N = 18, so the RMS is
// about 1.22σ whatever the method; averaging 4 readings per pose (the rig's practice) gives
// about 1.06σ. The target is checked for 4 readings; the 1-reading row is printed to show it.
#include <cstdio>
#include <cstdlib>
#include <string>

#include "calib/attitude.hpp"
#include "calib/cramer_rao.hpp"
#include "calib/pose_planning.hpp"
#include "sim/physics.hpp"

using namespace magrig;

namespace {

struct Row {
  Vec3 sd_ratio, bias_in_sd, crb;
  double held_out_rms_sigma = 0;
  int failures = 0;
};

Row monte_carlo(const std::vector<Attitude>& attitudes, int trials, double sigma, int readings,
                std::uint64_t seed) {
  const sim::SiteField site;
  const Vec3 m = site.vector_lab_nT();
  std::mt19937_64 rng(seed);
  const auto sensor = sim::random_sensor(rng);  // one truth, many noise draws
  PoseSetTruth truth{m, sensor.sensor_matrix, sensor.offset_nT, sigma, readings};
  const auto crb = predict_uncertainty(attitudes, truth, Method::ellipsoid, m.norm());
  const auto held_out = spread_attitudes(36, {60, 60}, m, seed + 1000);
  Vec3 sum = Vec3::Zero(), sum_sq = Vec3::Zero();
  double held_ss = 0;
  int held_n = 0, ok = 0;
  Row row;
  for (int t = 0; t < trials; ++t) {
    std::vector<Observation> obs;
    for (size_t i = 0; i < attitudes.size(); ++i)
      obs.push_back(
          sim::measure_pose(sensor, m, attitudes[i], sigma, readings, rng, static_cast<int>(i)));
    FitOptions opt;
    opt.reference_field_nT = m.norm();
    auto cal = fit(obs, opt);
    if (!cal) {
      ++row.failures;
      continue;
    }
    ++ok;
    const Vec3 e = cal->offset_nT - sensor.offset_nT;
    sum += e;
    sum_sq += e.cwiseProduct(e);
    for (const auto& a : held_out) {
      const auto o = sim::measure_pose(sensor, m, a, sigma, 1, rng);
      held_ss += std::pow(cal->apply(o.field_nT).norm() - m.norm(), 2);
      ++held_n;
    }
  }
  const Vec3 mean = sum / ok;
  const Vec3 sd = (sum_sq / ok - mean.cwiseProduct(mean)).cwiseSqrt();
  row.crb = crb ? crb->offset_nT : Vec3::Constant(NAN);
  row.sd_ratio = sd.cwiseQuotient(row.crb);
  row.bias_in_sd = mean.cwiseQuotient(sd);
  row.held_out_rms_sigma = std::sqrt(held_ss / held_n) / sigma;
  return row;
}

void print(const char* name, const Row& r) {
  std::printf("%-26s %7.2f %7.2f %7.2f | %5.2f %5.2f %5.2f | %6.2f %6.2f %6.2f | %6.3f | %d\n",
              name, r.crb.x(), r.crb.y(), r.crb.z(), r.sd_ratio.x(), r.sd_ratio.y(), r.sd_ratio.z(),
              r.bias_in_sd.x(), r.bias_in_sd.y(), r.bias_in_sd.z(), r.held_out_rms_sigma,
              r.failures);
}

}  // namespace

int main(int argc, char** argv) {
  const int trials = argc > 1 ? std::atoi(argv[1]) : 500;
  const double sigma = 1.0;
  const Vec3 m = sim::SiteField{}.vector_lab_nT();
  std::printf(
      "Monte Carlo, %d trials, sigma = %.1f nT per axis, ellipsoid method, magnitude given\n",
      trials, sigma);
  std::printf("%-26s %23s | %17s | %20s | %6s | %s\n", "attitudes", "CRB sd offset x y z nT",
              "sd / CRB", "bias / sd", "held/σ", "fails");
  const auto spread18 = spread_attitudes(18, {60, 60}, m, 7);
  const Row spread = monte_carlo(spread18, trials, sigma, 4, 11);
  print("18 spread 60deg, 4 readings", spread);
  print("18 spread 60deg, 1 reading", monte_carlo(spread18, trials, sigma, 1, 11));
  print("seed's 18, 4 readings", monte_carlo(paper_18_attitudes(), trials, sigma, 4, 11));
  bool pass = spread.failures == 0 && spread.held_out_rms_sigma <= 1.1;
  for (int k = 0; k < 3; ++k)
    pass = pass && spread.sd_ratio[k] <= 1.2 && std::abs(spread.bias_in_sd[k]) < 0.2;
  std::printf(
      "targets (spread set, 4 readings): sd ≤ 1.2 CRB, |bias| < 0.2 sd, held-out RMS ≤ 1.1 σ: %s\n",
      pass ? "met" : "MISSED");
  return pass ? 0 : 1;
}
