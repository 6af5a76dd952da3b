#include "calib/pose_planner.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>
#include <random>

#include "calib/attitude.hpp"
#include "calib/models.hpp"

namespace magrig {

std::string_view to_string(PlanCriterion c) {
  switch (c) {
    case PlanCriterion::d:
      return "d";
    case PlanCriterion::a:
      return "a";
    case PlanCriterion::offset:
      return "offset";
  }
  return "?";
}

std::optional<PlanCriterion> parse_plan_criterion(std::string_view name) {
  for (PlanCriterion c : {PlanCriterion::d, PlanCriterion::a, PlanCriterion::offset})
    if (name == to_string(c)) return c;
  return std::nullopt;
}

namespace {

constexpr double kRidge = 1e-9;  // keeps a random start's information invertible

// The model's Jacobian rows at an attitude, for the ideal sensor in normalised units: the same
// residual functors the fits use (calib/models.hpp), so that the plan is for the fitted model.
template <int kResiduals, int kParams>
struct Model {
  using Rows = Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>;
  using Info = Eigen::Matrix<double, kParams, kParams>;
  Vec3 u_lab;
  Eigen::Matrix<double, kParams, 1> theta;
  int offset_at;  // where the offset's three parameters start

  explicit Model(const Vec3& u) : u_lab(u) {
    theta.setZero();
    if constexpr (kParams == model::kEllipsoidParams) {
      theta.template segment<3>(3).setOnes();
      offset_at = 0;
    } else {
      theta[0] = theta[4] = theta[8] = 1;
      theta[12] = std::asin(u.z());
      theta[13] = std::atan2(u.y(), u.x());
      offset_at = 9;
    }
  }
  Rows rows(const Attitude& a) const {
    Eigen::Matrix<double, kResiduals, 1> r;
    Rows j;
    const Mat3 rot = sensor_from_lab(a);
    if constexpr (kParams == model::kEllipsoidParams) {
      model::evaluate<model::EllipsoidResidual, 1, kParams>({rot * u_lab, 1.0}, theta.data(), r, j);
    } else {
      model::evaluate<model::VectorResidual, 3, kParams>({rot * u_lab, rot, 1.0}, theta.data(), r,
                                                         j);
    }
    return j;
  }
};

// Criterion of an information matrix: lower is better (−log det for d).
template <int kParams>
double criterion_of(const Eigen::Matrix<double, kParams, kParams>& info, PlanCriterion c,
                    int offset_at) {
  const Eigen::LDLT<Eigen::Matrix<double, kParams, kParams>> ldlt(info);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0))
    return std::numeric_limits<double>::infinity();
  if (c == PlanCriterion::d) return -ldlt.vectorD().array().log().sum();
  const Eigen::Matrix<double, kParams, kParams> cov =
      ldlt.solve(Eigen::Matrix<double, kParams, kParams>::Identity());
  return c == PlanCriterion::a ? cov.trace() : cov.diagonal().template segment<3>(offset_at).sum();
}

double clamp_to(double v, const AxisReach& r) {
  return std::clamp(v, r.min_deg, r.max_deg);
}

std::vector<double> axis_grid(const AxisReach& r, int points, bool full_turn) {
  if (r.max_deg <= r.min_deg) return {r.min_deg};
  std::vector<double> out;
  if (full_turn)
    // Any angle of a full turn is reachable: planned in [0, 360), mapped into the axis by the
    // caller.
    for (int k = 0; k < points; ++k) out.push_back(360.0 * k / points);
  else
    for (int k = 0; k < points; ++k)
      out.push_back(r.min_deg + (r.max_deg - r.min_deg) * k / (points - 1));
  return out;
}

bool full_turn(const AxisReach& yaw) {
  return yaw.max_deg - yaw.min_deg >= 360;
}

template <int kResiduals, int kParams>
Result<Plan> plan_with(const PlanRequest& req, const Model<kResiduals, kParams>& m) {
  using Rows = typename Model<kResiduals, kParams>::Rows;
  using Info = typename Model<kResiduals, kParams>::Info;
  using Gram = Eigen::Matrix<double, 2 * kResiduals, 2 * kResiduals>;
  // Candidates: a grid over the reach (15° of yaw; 7 steps of pitch and roll).
  std::vector<Attitude> cand;
  for (double y :
       axis_grid(req.reach.yaw, full_turn(req.reach.yaw) ? 24 : 13, full_turn(req.reach.yaw)))
    for (double p : axis_grid(req.reach.pitch, 7, false))
      for (double r : axis_grid(req.reach.roll, 7, false)) cand.push_back({y, p, r});
  std::vector<Rows> rows;
  for (const auto& a : cand) rows.push_back(m.rows(a));
  const int n = req.count;
  const int num = static_cast<int>(cand.size());
  if (num < n)
    return make_error(Errc::bad_input, "the reach gives only " + std::to_string(num) +
                                           " distinct attitudes on the planning grid, fewer than " +
                                           std::to_string(n) + " poses");
  std::mt19937_64 rng(req.seed);
  Plan best;
  double best_value = std::numeric_limits<double>::infinity();
  for (int restart = 0; restart < std::max(1, req.restarts); ++restart) {
    // A random start, then exchanges of a design point for a candidate while the criterion
    // improves (Fedorov's exchange with the determinant lemma / Woodbury for each trial swap).
    std::vector<int> design(static_cast<size_t>(num));
    std::iota(design.begin(), design.end(), 0);
    std::shuffle(design.begin(), design.end(), rng);
    design.resize(static_cast<size_t>(n));
    std::vector<bool> used(static_cast<size_t>(num), false);
    for (int d : design) used[static_cast<size_t>(d)] = true;
    Info info = Info::Identity() * kRidge;
    for (int d : design)
      info += rows[static_cast<size_t>(d)].transpose().lazyProduct(rows[static_cast<size_t>(d)]);
    double value = criterion_of<kParams>(info, req.criterion, m.offset_at);
    // M⁻¹J_cᵀ and J_cM⁻¹J_cᵀ of every candidate, recomputed only when M changes.
    using Proj = Eigen::Matrix<double, kParams, kResiduals>;
    using Small = Eigen::Matrix<double, kResiduals, kResiduals>;
    std::vector<Proj> proj(static_cast<size_t>(num));
    std::vector<Small> self(static_cast<size_t>(num));
    Info inv;
    const auto project = [&] {
      inv = info.ldlt().solve(Info::Identity());
      for (int c = 0; c < num; ++c) {
        // lazyProduct: at these fixed sizes Eigen's blocked GEMM costs several times the
        // arithmetic (the planner spent 75% of its time there).
        proj[static_cast<size_t>(c)] = inv.lazyProduct(rows[static_cast<size_t>(c)].transpose());
        self[static_cast<size_t>(c)] =
            rows[static_cast<size_t>(c)].lazyProduct(proj[static_cast<size_t>(c)]);
      }
    };
    project();
    for (int sweep = 0; sweep < 100; ++sweep) {
      bool improved = false;
      for (int i = 0; i < n; ++i) {
        const auto di = static_cast<size_t>(design[static_cast<size_t>(i)]);
        const Rows& ji = rows[di];
        const Proj& pi = proj[di];
        int best_c = -1;
        double best_c_value = value;
        for (int c = 0; c < num; ++c) {
          if (used[static_cast<size_t>(c)]) continue;
          const Rows& jc = rows[static_cast<size_t>(c)];
          const Proj& pc = proj[static_cast<size_t>(c)];
          // M' = M + V E Vᵀ, V = [J_cᵀ J_iᵀ], E = diag(I, −I).
          Gram s;
          s.template topLeftCorner<kResiduals, kResiduals>() = self[static_cast<size_t>(c)];
          s.template topRightCorner<kResiduals, kResiduals>() = jc.lazyProduct(pi);
          s.template bottomLeftCorner<kResiduals, kResiduals>() = ji.lazyProduct(pc);
          s.template bottomRightCorner<kResiduals, kResiduals>() = self[di];
          Gram e = Gram::Identity();
          e.template bottomRightCorner<kResiduals, kResiduals>() *= -1;
          double v;
          if (req.criterion == PlanCriterion::d) {
            const double det = (Gram::Identity() + e * s).determinant();
            if (!(det > 0)) continue;
            v = value - std::log(det);
          } else {
            // Woodbury: M'⁻¹ = M⁻¹ − U (E + S)⁻¹ Uᵀ, U = M⁻¹V.
            Eigen::Matrix<double, kParams, 2 * kResiduals> u;
            u << pc, pi;
            const Gram k = e + s;
            const Eigen::FullPivLU<Gram> lu(k);
            if (!lu.isInvertible()) continue;
            const Eigen::Matrix<double, 2 * kResiduals, kParams> kinv_ut = lu.solve(u.transpose());
            double drop = 0;
            const int from = req.criterion == PlanCriterion::a ? 0 : m.offset_at;
            const int to = req.criterion == PlanCriterion::a ? kParams : m.offset_at + 3;
            double trace = 0;
            for (int r = from; r < to; ++r) {
              trace += inv(r, r);
              drop += u.row(r).dot(kinv_ut.col(r));
            }
            v = trace - drop;
            if (!(v > 0)) continue;
          }
          if (v < best_c_value - 1e-12 * std::abs(best_c_value)) {
            best_c_value = v;
            best_c = c;
          }
        }
        if (best_c < 0) continue;
        const Rows& jc = rows[static_cast<size_t>(best_c)];
        info += jc.transpose().lazyProduct(jc) - ji.transpose().lazyProduct(ji);
        used[static_cast<size_t>(design[static_cast<size_t>(i)])] = false;
        used[static_cast<size_t>(best_c)] = true;
        design[static_cast<size_t>(i)] = best_c;
        value = criterion_of<kParams>(info, req.criterion, m.offset_at);
        project();
        improved = true;
      }
      if (!improved) break;
    }
    // Continuous refinement off the grid: each attitude moved along each axis while that
    // helps, the step halved from half the grid's down to 0.1°.
    std::vector<Attitude> att;
    for (int d : design) att.push_back(cand[static_cast<size_t>(d)]);
    const double yaw_step =
        full_turn(req.reach.yaw) ? 7.5 : (req.reach.yaw.max_deg - req.reach.yaw.min_deg) / 24;
    const double pitch_step = (req.reach.pitch.max_deg - req.reach.pitch.min_deg) / 12;
    const double roll_step = (req.reach.roll.max_deg - req.reach.roll.min_deg) / 12;
    for (double scale = 1; scale * std::max({yaw_step, pitch_step, roll_step}) >= 0.1; scale /= 2) {
      for (int i = 0; i < n; ++i) {
        for (int axis = 0; axis < 3; ++axis) {
          const double step = scale * (axis == 0 ? yaw_step : axis == 1 ? pitch_step : roll_step);
          if (!(step > 0)) continue;
          for (double sign : {1.0, -1.0}) {
            Attitude a = att[static_cast<size_t>(i)];
            double& angle = axis == 0 ? a.yaw_deg : axis == 1 ? a.pitch_deg : a.roll_deg;
            angle += sign * step;
            if (axis == 0 && full_turn(req.reach.yaw))
              angle = std::fmod(angle + 360.0, 360.0);
            else
              angle = clamp_to(angle, axis == 0   ? req.reach.yaw
                                      : axis == 1 ? req.reach.pitch
                                                  : req.reach.roll);
            const Rows old_rows = m.rows(att[static_cast<size_t>(i)]);
            const Rows new_rows = m.rows(a);
            const Info trial = info + new_rows.transpose().lazyProduct(new_rows) -
                               old_rows.transpose().lazyProduct(old_rows);
            const double v = criterion_of<kParams>(trial, req.criterion, m.offset_at);
            if (v < value - 1e-12 * std::abs(value)) {
              info = trial;
              value = v;
              att[static_cast<size_t>(i)] = a;
            }
          }
        }
      }
    }
    if (value < best_value) {
      best_value = value;
      best.attitudes = att;
    }
  }
  // Whole tenths of a degree: schedules are written and read back as text.
  for (auto& a : best.attitudes) {
    a.yaw_deg = std::fmod(std::round(a.yaw_deg * 10) / 10, 360.0);
    a.pitch_deg = std::round(a.pitch_deg * 10) / 10;
    a.roll_deg = std::round(a.roll_deg * 10) / 10;
  }
  best.restarts = std::max(1, req.restarts);
  return best;
}

Result<Plan> check(const PlanRequest& req) {
  if (req.model != Method::ellipsoid && req.model != Method::vector)
    return make_error(Errc::bad_input, "plans are for the ellipsoid or vector model, not " +
                                           std::string(to_string(req.model)));
  if (req.count < min_poses(req.model))
    return make_error(Errc::bad_input, std::to_string(req.count) + " poses cannot determine the " +
                                           std::string(to_string(req.model)) + " model (at least " +
                                           std::to_string(min_poses(req.model)) + ")");
  for (const auto* r : {&req.reach.yaw, &req.reach.pitch, &req.reach.roll})
    if (!std::isfinite(r->min_deg) || !std::isfinite(r->max_deg) || r->max_deg < r->min_deg)
      return make_error(Errc::bad_input, "an axis' reach must have min ≤ max, finite");
  if (std::abs(req.reach.pitch.min_deg) > 90 || std::abs(req.reach.pitch.max_deg) > 90)
    return make_error(Errc::bad_input, "pitch reach beyond ±90°");
  return Plan{};
}

std::string reach_text(const AxisReach& r) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%g:%g", r.min_deg, r.max_deg);
  return buf;
}

Vec3 field_direction(const PlanRequest& req) {
  return field_vector_lab(1.0, req.inclination_deg, req.declination_deg);
}

// The information of a set of attitudes, and its criterion's value.
template <int kResiduals, int kParams>
Eigen::MatrixXd information_of(const Vec3& u, const std::vector<Attitude>& attitudes,
                               const PlanRequest& req, double* criterion) {
  const Model<kResiduals, kParams> m(u);
  typename Model<kResiduals, kParams>::Info info = Model<kResiduals, kParams>::Info::Zero();
  for (const auto& a : attitudes) info += m.rows(a).transpose() * m.rows(a);
  *criterion = criterion_of<kParams>(info, req.criterion, m.offset_at);
  return info;
}

// The sequential step: the criterion of the measured set with one attitude more, minimised
// over the planning grid and then along each axis with halving steps.
template <int kResiduals, int kParams>
Attitude next_with(const std::vector<Attitude>& measured, const PlanRequest& req,
                   const Model<kResiduals, kParams>& m) {
  using Info = typename Model<kResiduals, kParams>::Info;
  Info info = Info::Identity() * kRidge;
  for (const auto& a : measured) info += m.rows(a).transpose() * m.rows(a);
  const auto value_with = [&](const Attitude& a) {
    const auto j = m.rows(a);
    return criterion_of<kParams>(info + j.transpose() * j, req.criterion, m.offset_at);
  };
  const bool turn = full_turn(req.reach.yaw);
  Attitude best{req.reach.yaw.min_deg, req.reach.pitch.min_deg, req.reach.roll.min_deg};
  double best_value = std::numeric_limits<double>::infinity();
  for (double y : axis_grid(req.reach.yaw, turn ? 24 : 13, turn))
    for (double p : axis_grid(req.reach.pitch, 7, false))
      for (double r : axis_grid(req.reach.roll, 7, false)) {
        const double v = value_with({y, p, r});
        if (v < best_value) {
          best_value = v;
          best = {y, p, r};
        }
      }
  const double steps[3] = {turn ? 7.5 : (req.reach.yaw.max_deg - req.reach.yaw.min_deg) / 24,
                           (req.reach.pitch.max_deg - req.reach.pitch.min_deg) / 12,
                           (req.reach.roll.max_deg - req.reach.roll.min_deg) / 12};
  for (double scale = 1; scale * std::max({steps[0], steps[1], steps[2]}) >= 0.1; scale /= 2)
    for (int axis = 0; axis < 3; ++axis) {
      if (!(steps[axis] > 0)) continue;
      for (double sign : {1.0, -1.0}) {
        Attitude a = best;
        double& angle = axis == 0 ? a.yaw_deg : axis == 1 ? a.pitch_deg : a.roll_deg;
        angle += sign * scale * steps[axis];
        if (axis == 0 && turn)
          angle = std::fmod(angle + 360.0, 360.0);
        else
          angle = clamp_to(angle, axis == 0   ? req.reach.yaw
                                  : axis == 1 ? req.reach.pitch
                                              : req.reach.roll);
        const double v = value_with(a);
        if (v < best_value - 1e-12 * std::abs(best_value)) {
          best_value = v;
          best = a;
        }
      }
    }
  best.yaw_deg = std::fmod(std::round(best.yaw_deg * 10) / 10, 360.0);
  best.pitch_deg = std::round(best.pitch_deg * 10) / 10;
  best.roll_deg = std::round(best.roll_deg * 10) / 10;
  return best;
}

}  // namespace

Result<Attitude> next_attitude(const std::vector<Attitude>& measured, const PlanRequest& request) {
  PlanRequest req = request;
  req.count = std::max(req.count, min_poses(req.model));  // not used here
  if (auto c = check(req); !c) return c.error();
  const Vec3 u = field_direction(req);
  return req.model == Method::ellipsoid
             ? next_with<1, model::kEllipsoidParams>(measured, req,
                                                     Model<1, model::kEllipsoidParams>(u))
             : next_with<3, model::kVectorParams>(measured, req, Model<3, model::kVectorParams>(u));
}

void keep_yaw_within(std::vector<Attitude>& attitudes, const AxisReach& yaw) {
  if (yaw.max_deg - yaw.min_deg < 360) {
    // A yaw range shorter than a turn: the heading's turn that lies within it, if any.
    for (auto& t : attitudes) {
      while (t.yaw_deg > yaw.max_deg && t.yaw_deg - 360 >= yaw.min_deg) t.yaw_deg -= 360;
      while (t.yaw_deg < yaw.min_deg && t.yaw_deg + 360 <= yaw.max_deg) t.yaw_deg += 360;
    }
    return;
  }
  for (auto& t : attitudes) {
    while (t.yaw_deg > yaw.max_deg) t.yaw_deg -= 360;
    while (t.yaw_deg < yaw.min_deg) t.yaw_deg += 360;
  }
}

Result<Plan> evaluate_attitudes(std::vector<Attitude> attitudes, const PlanRequest& req) {
  if (auto c = check(req); !c) return c.error();
  Plan plan;
  plan.attitudes = std::move(attitudes);
  const Vec3 u = field_direction(req);
  const Eigen::MatrixXd info =
      req.model == Method::ellipsoid
          ? information_of<1, model::kEllipsoidParams>(u, plan.attitudes, req, &plan.criterion)
          : information_of<3, model::kVectorParams>(u, plan.attitudes, req, &plan.criterion);
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(info);
  plan.log_det = ldlt.info() == Eigen::Success && ldlt.vectorD().minCoeff() > 0
                     ? ldlt.vectorD().array().log().sum()
                     : -std::numeric_limits<double>::infinity();
  if (req.criterion == PlanCriterion::d) plan.criterion = plan.log_det;
  PoseSetTruth truth;
  truth.field_lab_nT = u * req.total_field_nT;
  auto sd = predict_uncertainty(plan.attitudes, truth, req.model);
  if (!sd)
    return make_error(Errc::degenerate, "these attitudes cannot determine the " +
                                            std::string(to_string(req.model)) +
                                            " model: " + sd.error().message);
  plan.sd_per_noise = *sd;
  return plan;
}

Result<Plan> plan_attitudes(const PlanRequest& req) {
  if (auto c = check(req); !c) return c.error();
  const Vec3 u = field_direction(req);
  auto found =
      req.model == Method::ellipsoid
          ? plan_with<1, model::kEllipsoidParams>(req, Model<1, model::kEllipsoidParams>(u))
          : plan_with<3, model::kVectorParams>(req, Model<3, model::kVectorParams>(u));
  if (!found) return found;
  auto plan = evaluate_attitudes(found->attitudes, req);
  if (!plan)
    return make_error(Errc::degenerate,
                      "no " + std::to_string(req.count) + " attitudes within this reach (yaw " +
                          reach_text(req.reach.yaw) + ", pitch " + reach_text(req.reach.pitch) +
                          ", roll " + reach_text(req.reach.roll) + " deg) determine the " +
                          std::string(to_string(req.model)) +
                          " model: the field's direction must vary in all three sensor axes "
                          "(widen pitch or roll)");
  plan->restarts = found->restarts;
  return plan;
}

}  // namespace magrig
