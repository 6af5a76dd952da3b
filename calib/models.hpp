#pragma once
// The residual models shared by the fits and the Cramér–Rao predictions, so that the bound is
// computed for exactly the model that is fitted. Internal to calib/.
#include <ceres/ceres.h>
#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/QR>

#include <algorithm>
#include <cmath>
#include <concepts>
#include <vector>

#include "calib/types.hpp"

namespace magrig::model {

// Ellipsoid parameters θ = [b(3), w00, w11, w22, w01, w02, w12] in normalised units
// (nT / scale): |W_unit (h − b)| = 1 on the noise-free surface.
inline constexpr int kEllipsoidParams = 9;

template <typename T>
Eigen::Matrix<T, 3, 3> symmetric_from(const T* w) {
  Eigen::Matrix<T, 3, 3> m;
  m << w[0], w[3], w[4], w[3], w[1], w[5], w[4], w[5], w[2];
  return m;
}

// Sampson distance of one point from the ellipsoid: the first-order distance along the surface
// normal, so that with isotropic noise its variance is the per-axis noise variance (the
// maximum-likelihood residual for points on an implicit surface).
struct EllipsoidResidual {
  Vec3 h;         // normalised measurement
  double weight;  // sqrt(readings averaged)
  template <typename T>
  bool operator()(const T* p, T* r) const {
    const Eigen::Matrix<T, 3, 3> w = symmetric_from(p + 3);
    const Eigen::Matrix<T, 3, 1> d = h.cast<T>() - Eigen::Matrix<T, 3, 1>(p[0], p[1], p[2]);
    const Eigen::Matrix<T, 3, 1> u = w * d;
    const T nu = u.norm();
    const Eigen::Matrix<T, 3, 1> gradient = w * u / nu;
    r[0] = T(weight) * (nu - T(1)) / gradient.norm();
    return true;
  }
  // The same residual with its gradient in closed form (automatic differentiation costs ten
  // times as much, and 10⁶ readings are differentiated a hundred times in a fit). With
  // d = h − b, u = W·d, ν = |u|, q = W·u, s = W·q: r = w·(ν² − ν)/|q|; for b_k, dν = −q_k/ν and
  // d|q| = −(W·s)_k/|q|; for W's entry (i, j), with E its symmetric unit matrix, dν = uᵀE d/ν and
  // d|q| = (qᵀE u + sᵀE d)/|q|.
  bool jacobian(const double* p, double* r, double* j) const {
    // In scalars: through Eigen's 3 × 3 products this took four times the instructions.
    Chain c;
    if (!chain(p, c)) return false;
    r[0] = c.residual;
    // ∂r = w·(f′·∂ν/|q| − f·∂|q|/|q|²) = −a·q_k + g·t_k for b_k, a·uᵀEd − g·(qᵀEu + sᵀEd) for W.
    const double a = weight * (2 * c.nu - 1) / (c.nu * c.nq);
    const double g = weight * (c.nu * c.nu - c.nu) / (c.nq * c.nq * c.nq);
    for (int k = 0; k < 3; ++k) j[k] = g * c.t[k] - a * c.q[k];
    for (int k = 0; k < 3; ++k)
      j[3 + k] = a * c.u[k] * c.d[k] - g * (c.q[k] * c.u[k] + c.s[k] * c.d[k]);
    constexpr int kOff[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    for (int e = 0; e < 3; ++e) {
      const int x = kOff[e][0], y = kOff[e][1];
      j[6 + e] = a * (c.u[x] * c.d[y] + c.u[y] * c.d[x]) -
                 g * (c.q[x] * c.u[y] + c.q[y] * c.u[x] + c.s[x] * c.d[y] + c.s[y] * c.d[x]);
    }
    return true;
  }
  // The residual alone in the same scalars (Ceres asks for it at every trial step).
  // Non-finite where the Jet form is (a reading at the centre), so that callers see the same.
  bool operator()(const double* p, double* r) const {
    Chain c;
    chain(p, c);
    r[0] = c.residual;
    return true;
  }

 private:
  struct Chain {
    double d[3], u[3], q[3], s[3], t[3], nu, nq, residual;
  };
  bool chain(const double* p, Chain& c) const {
    // W from (w00, w11, w22, w01, w02, w12), as symmetric_from.
    const auto times_w = [p](const double* x, double* y) {
      y[0] = p[3] * x[0] + p[6] * x[1] + p[7] * x[2];
      y[1] = p[6] * x[0] + p[4] * x[1] + p[8] * x[2];
      y[2] = p[7] * x[0] + p[8] * x[1] + p[5] * x[2];
    };
    for (int k = 0; k < 3; ++k) c.d[k] = h[k] - p[k];
    times_w(c.d, c.u);
    times_w(c.u, c.q);
    times_w(c.q, c.s);
    times_w(c.s, c.t);
    c.nu = std::sqrt(c.u[0] * c.u[0] + c.u[1] * c.u[1] + c.u[2] * c.u[2]);
    c.nq = std::sqrt(c.q[0] * c.q[0] + c.q[1] * c.q[1] + c.q[2] * c.q[2]);
    c.residual = weight * (c.nu * c.nu - c.nu) / c.nq;
    return c.nu > 0 && c.nq > 0;
  }
};

// The restricted ellipsoids: θ of kParams (4: b and one scale, the sphere; 6: b and a scale per
// axis; 9: the symmetric W) as the nine parameters above.
template <int kParams, typename T>
void expand_ellipsoid(const T* p, T* q) {
  static_assert(kParams == 4 || kParams == 6 || kParams == kEllipsoidParams);
  for (int k = 0; k < 3; ++k) q[k] = p[k];
  for (int k = 3; k < 6; ++k) q[k] = kParams == 4 ? p[3] : p[k];
  for (int k = 6; k < 9; ++k) q[k] = kParams == kEllipsoidParams ? p[k] : T(0);
}

template <int kParams>
struct ShapedEllipsoidResidual {
  EllipsoidResidual full;
  template <typename T>
  bool operator()(const T* p, T* r) const {
    T q[kEllipsoidParams];
    expand_ellipsoid<kParams>(p, q);
    return full(q, r);
  }
  // The chain rule through expand_ellipsoid: one scale feeds three diagonal entries; the
  // restricted models have no cross terms.
  bool jacobian(const double* p, double* r, double* j) const {
    double q[kEllipsoidParams], g[kEllipsoidParams];
    expand_ellipsoid<kParams>(p, q);
    if (!full.jacobian(q, r, g)) return false;
    for (int k = 0; k < 3; ++k) j[k] = g[k];
    if constexpr (kParams == 4) {
      j[3] = g[3] + g[4] + g[5];
    } else {
      for (int k = 3; k < kParams; ++k) j[k] = g[k];
    }
    return true;
  }
};

// Vector parameters θ = [A_unit (9, row-major), b (3), inclination_rad, declination_rad]:
// h = A_unit · R(attitude) · u(I, D) + b, with u a unit vector, all normalised.
inline constexpr int kVectorParams = 14;

template <typename T>
Eigen::Matrix<T, 3, 1> unit_field(const T& inclination, const T& declination) {
  using std::cos;
  using std::sin;
  return {cos(inclination) * cos(declination), cos(inclination) * sin(declination),
          sin(inclination)};
}

struct VectorResidual {
  VectorResidual() = default;
  VectorResidual(const Vec3& reading, const Mat3& sensor_from_lab, double weight_)
      : h(reading), weight(weight_) {
    const Eigen::Quaterniond rotation(sensor_from_lab);
    q[0] = rotation.w();
    q[1] = rotation.x();
    q[2] = rotation.y();
    q[3] = rotation.z();
  }
  // The turntable's rotation, sensor from lab, kept as a unit quaternion (w, x, y, z): four
  // numbers rather than nine, since a fit holds one per reading and reads them all on every
  // pass (10⁶ readings: 64 rather than 104 MB). Rebuilt exactly to rounding (10⁻¹⁶).
  double q[4] = {1, 0, 0, 0};
  Vec3 h = Vec3::Zero();
  double weight = 1;
  Mat3 sensor_from_lab() const {
    const double w = q[0], x = q[1], y = q[2], z = q[3];
    Mat3 m;
    m << 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),  //
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),   //
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y);
    return m;
  }
  template <typename T>
  bool operator()(const T* p, T* r) const {
    Eigen::Matrix<T, 3, 3> a;
    a << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
    const Eigen::Matrix<T, 3, 1> predicted =
        a * (sensor_from_lab().cast<T>() * unit_field(p[12], p[13])) +
        Eigen::Matrix<T, 3, 1>(p[9], p[10], p[11]);
    for (int k = 0; k < 3; ++k) r[k] = T(weight) * (predicted[k] - T(h[k]));
    return true;
  }
  // What depends on θ alone — A, b, and the field's direction with its derivatives by
  // inclination and declination (four trigonometric calls) — for a pass over many readings.
  struct AtTheta {
    Mat3 a;
    Vec3 b, u, du_incl, du_decl;
  };
  static AtTheta at_theta(const double* p) {
    AtTheta t;
    t.a << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
    t.b = Vec3(p[9], p[10], p[11]);
    const double ci = std::cos(p[12]), si = std::sin(p[12]), cd = std::cos(p[13]),
                 sd = std::sin(p[13]);
    t.u = Vec3(ci * cd, ci * sd, si);
    t.du_incl = Vec3(-si * cd, -si * sd, ci);
    t.du_decl = Vec3(-ci * sd, ci * cd, 0);
    return t;
  }
  // y = m·x in scalars: Eigen's 3 × 3 products were out-of-line calls here, a sixth of a fit.
  static void mul(const Mat3& m, const double* x, double* y) {
    for (int i = 0; i < 3; ++i) y[i] = m(i, 0) * x[0] + m(i, 1) * x[1] + m(i, 2) * x[2];
  }
  void residual_at(const AtTheta& t, double* r) const {
    double v[3], p[3];
    mul(sensor_from_lab(), t.u.data(), v);
    mul(t.a, v, p);
    for (int i = 0; i < 3; ++i) r[i] = weight * (p[i] + t.b[i] - h[i]);
  }
  // The columns of θ that row i of the Jacobian can be non-zero in: A's row i, b_i and the two
  // angles (the other 8 of 14 are zero, and per-reading products skip them).
  static constexpr int kRowColumns[3][6] = {
      {0, 1, 2, 9, 12, 13}, {3, 4, 5, 10, 12, 13}, {6, 7, 8, 11, 12, 13}};
  // In closed form (row-major 3 × 14): r = w·(A·R·u + b − h), linear in A and b; u's
  // derivatives by inclination and declination turned by A·R.
  // What the Jacobian's rows and the structured sums below are made of: v = R·u, A·R·∂u by
  // inclination (di) and declination (dd), and the residual.
  struct Parts {
    Vec3 v, di, dd, res;
  };
  Parts parts_at(const AtTheta& t) const {
    const Mat3 rotation = sensor_from_lab();
    Parts out;
    double ri[3], rd[3], p[3];
    mul(rotation, t.u.data(), out.v.data());
    mul(rotation, t.du_incl.data(), ri);
    mul(rotation, t.du_decl.data(), rd);
    mul(t.a, ri, out.di.data());
    mul(t.a, rd, out.dd.data());
    mul(t.a, out.v.data(), p);
    for (int i = 0; i < 3; ++i) out.res[i] = weight * (p[i] + t.b[i] - h[i]);
    return out;
  }
  void jacobian_at(const AtTheta& t, double* r, double* j) const {
    const auto [v, di, dd, res] = parts_at(t);
    for (int i = 0; i < 3; ++i) {
      r[i] = res[i];
      double* row = j + i * kVectorParams;
      for (int k = 0; k < kVectorParams; ++k) row[k] = 0;
      for (int c = 0; c < 3; ++c) row[3 * i + c] = weight * v[c];
      row[9 + i] = weight;
      row[12] = weight * di[i];
      row[13] = weight * dd[i];
    }
  }
  bool jacobian(const double* p, double* r, double* j) const {
    jacobian_at(at_theta(p), r, j);
    return true;
  }

  // A chunk's JᵀJ, Jᵀr and |r|² summed from the Jacobian's structure rather than from its rows:
  // of a reading's 3 × 14 entries most are zero or repeat (row i is w·[vᵀ in A's row i, 1 in
  // b_i, (A·R·∂u)_i]), so JᵀJ is three copies of Σ w²·v·vᵀ and a few sums beside them — a tenth
  // of the rows' product, which was a third of a fit of 10⁶ readings. Each reading's part is
  // scaled (φ² under a Cauchy loss, else 1); a loss' rank-one terms are the caller's.
  struct NormalSums {
    Mat3 vv = Mat3::Zero();    // Σ s·v·vᵀ
    Vec3 v = Vec3::Zero();     // Σ s·v
    Mat3 v_di = Mat3::Zero();  // Σ s·v·diᵀ
    Mat3 v_dd = Mat3::Zero();  // Σ s·v·ddᵀ
    Vec3 di = Vec3::Zero(), dd = Vec3::Zero();
    double one = 0, di_di = 0, di_dd = 0, dd_dd = 0;
    // Into the full 14 × 14 JᵀJ (added).
    void add_to(Eigen::Matrix<double, kVectorParams, kVectorParams>& jtj) const {
      Eigen::Matrix<double, kVectorParams, kVectorParams> m =
          Eigen::Matrix<double, kVectorParams, kVectorParams>::Zero();
      for (int i = 0; i < 3; ++i) {
        m.block<3, 3>(3 * i, 3 * i) = vv;
        m.block<3, 1>(3 * i, 9 + i) = v;
        m.block<3, 1>(3 * i, 12) = v_di.col(i);
        m.block<3, 1>(3 * i, 13) = v_dd.col(i);
        m(9 + i, 9 + i) = one;
        m(9 + i, 12) = di[i];
        m(9 + i, 13) = dd[i];
      }
      m(12, 12) = di_di;
      m(12, 13) = di_dd;
      m(13, 13) = dd_dd;
      jtj += m.selfadjointView<Eigen::Upper>();
    }
  };
  // One reading: its residual r (3) and Jᵀr (14) returned, s·JᵀJ added to the sums, where
  // s = scale_of(r) (a loss' φ² depends on the residual, which is computed once here).
  template <typename ScaleOf>
  void add_normal(const AtTheta& t, ScaleOf&& scale_of, NormalSums& n, double* r,
                  double* jtr) const {
    const auto [v, di, dd, res] = parts_at(t);
    for (int i = 0; i < 3; ++i) {
      r[i] = res[i];
      for (int c = 0; c < 3; ++c) jtr[3 * i + c] = weight * v[c] * res[i];
      jtr[9 + i] = weight * res[i];
    }
    jtr[12] = weight * di.dot(res);
    jtr[13] = weight * dd.dot(res);
    const double w2 = scale_of(static_cast<const double*>(r)) * weight * weight;
    n.vv.noalias() += (w2 * v).lazyProduct(v.transpose());
    n.v += w2 * v;
    n.v_di.noalias() += (w2 * v).lazyProduct(di.transpose());
    n.v_dd.noalias() += (w2 * v).lazyProduct(dd.transpose());
    n.di += w2 * di;
    n.dd += w2 * dd;
    n.one += w2;
    n.di_di += w2 * di.squaredNorm();
    n.di_dd += w2 * di.dot(dd);
    n.dd_dd += w2 * dd.squaredNorm();
  }
};

// Whether a residual functor gives its Jacobian in closed form (else Jets differentiate it).
template <typename Functor>
concept ClosedForm = requires(const Functor& f, const double* p, double* r, double* j) {
  { f.jacobian(p, r, j) } -> std::same_as<bool>;
};

// A functor whose residual needs work that depends on θ alone does it once per pass.
template <typename Functor>
concept PerTheta = requires(const Functor& f, const double* p, double* r, double* j) {
  { Functor::at_theta(p) } -> std::same_as<typename Functor::AtTheta>;
  f.residual_at(Functor::at_theta(p), r);
  f.jacobian_at(Functor::at_theta(p), r, j);
};

template <typename Functor>
struct AtThetaOf {
  using type = char;
};
template <PerTheta Functor>
struct AtThetaOf<Functor> {
  using type = typename Functor::AtTheta;
};

// A functor that sums its readings' normal equations from its Jacobian's structure.
template <typename Functor>
concept StructuredNormal = PerTheta<Functor> &&
    requires(const Functor& f, const typename Functor::AtTheta& t, typename Functor::NormalSums& n,
             double* r, double* g) {
  f.add_normal(
      t, [](const double*) { return 1.0; }, n, r, g);
  n.add_to(std::declval<Eigen::Matrix<double, 14, 14>&>());
};

// A functor whose Jacobian rows are zero outside the columns it names (kRowColumns[row]).
template <typename Functor>
concept SparseRows = requires {
  Functor::kRowColumns[0][0];
};

// Evaluations of many readings' functors at one θ.
template <typename Functor>
class Pass {
 public:
  explicit Pass(const double* theta) : theta_(theta) {
    if constexpr (PerTheta<Functor>) at_ = Functor::at_theta(theta);
  }
  const double* theta() const { return theta_; }
  bool residual(const Functor& f, double* r) const {
    if constexpr (PerTheta<Functor>) {
      f.residual_at(at_, r);
      return true;
    } else {
      return f(theta_, r);
    }
  }
  bool jacobian(const Functor& f, double* r, double* j) const {
    if constexpr (PerTheta<Functor>) {
      f.jacobian_at(at_, r, j);
      return true;
    } else {
      return f.jacobian(theta_, r, j);
    }
  }

 private:
  const double* theta_;
  typename AtThetaOf<Functor>::type at_{};
};

// Residual and Jacobian of one functor at θ, by automatic differentiation with Ceres' Jets
// (nothing allocated: the outlier tests and the covariance call this once per observation).
template <typename Functor, int kResiduals, int kParams>
bool evaluate(const Pass<Functor>& pass, const Functor& f,
              Eigen::Matrix<double, kResiduals, 1>& residual,
              Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>& jacobian) {
  if constexpr (ClosedForm<Functor>) {
    if (!pass.jacobian(f, residual.data(), jacobian.data())) return false;
    return residual.allFinite() && jacobian.allFinite();
  }
  const double* theta = pass.theta();
  using Jet = ceres::Jet<double, kParams>;
  Jet p[kParams], r[kResiduals];
  for (int k = 0; k < kParams; ++k) p[k] = Jet(theta[k], k);
  if (!f(p, r)) return false;
  for (int i = 0; i < kResiduals; ++i) {
    residual[i] = r[i].a;
    jacobian.row(i) = r[i].v.transpose();
  }
  return residual.allFinite() && jacobian.allFinite();
}

template <typename Functor, int kResiduals, int kParams>
bool evaluate(const Functor& f, const double* theta, Eigen::Matrix<double, kResiduals, 1>& residual,
              Eigen::Matrix<double, kResiduals, kParams, Eigen::RowMajor>& jacobian) {
  return evaluate<Functor, kResiduals, kParams>(Pass<Functor>(theta), f, residual, jacobian);
}

// Many observations in one Ceres residual block, so that Ceres' cost per block is paid once per
// chunk rather than once per reading (10⁶ readings: 10³ blocks). A Cauchy loss of scale c, when
// given, is applied per observation as Ceres applies it per block, in its square-root form
// r·sqrt(ρ(s)/s) with s = |r|², ρ(s) = c²·log(1 + s/c²): the same objective Σ ρ(|r_i|²).
//
// A chunk of m > p + 1 residual rows is handed to Ceres compressed to p + 1: with JᵀJ = RᵀR,
// the residuals ρ solving Rᵀρ = Jᵀr (with J = QR, ρ = Qᵀr) and sqrt(|r|² − |ρ|²), the Jacobian
// R and a row of zeros. The cost ½|r|², the gradient Jᵀr and the Gauss–Newton matrix JᵀJ are
// those of the m rows, so every Levenberg–Marquardt step is the same; Ceres then holds a
// (p + 1) × p Jacobian per chunk instead of m × p (10⁶ readings of the vector model: 5 MB, not
// 336 MB).
template <typename Functor, int kResiduals, int kParams>
class ChunkCost final : public ceres::CostFunction {
 public:
  ChunkCost(const Functor* functors, std::vector<int> index, double cauchy_scale)
      : functors_(functors), index_(std::move(index)), c2_(cauchy_scale * cauchy_scale) {
    rows_ = static_cast<int>(index_.size()) * kResiduals;
    compressed_ = rows_ > kParams + 1;
    set_num_residuals(compressed_ ? kParams + 1 : rows_);
    mutable_parameter_block_sizes()->push_back(kParams);
  }
  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const bool want_j = jacobians && jacobians[0];
    if (!compressed_)
      return evaluate_rows(parameters[0], residuals, want_j ? jacobians[0] : nullptr);
    // Ceres asks for a candidate step's cost and, when it takes the step, for the Jacobian at
    // the same θ: both come from one evaluation, kept until θ changes (a pass for the cost
    // alone cost two thirds of one with the Jacobian; a rejected step now costs the whole).
    const double* theta = parameters[0];
    if (!cached_ || !std::equal(theta, theta + kParams, cache_theta_)) {
      cached_ = compressed_evaluate(theta, cache_residuals_, cache_jacobian_);
      if (!cached_) return false;
      std::copy(theta, theta + kParams, cache_theta_);
    }
    // num_residuals() is kParams + 1 here (set in the constructor).
    std::copy_n(cache_residuals_, num_residuals(), residuals);
    if (want_j) std::copy_n(cache_jacobian_, num_residuals() * kParams, jacobians[0]);
    return true;
  }

  // The chunk's p + 1 compressed residuals and their (p + 1) × p Jacobian, row-major.
  bool compressed_evaluate(const double* theta, double* residuals, double* jacobian) const {
    if constexpr (StructuredNormal<Functor> && kParams == 14) {
      Square gram = Square::Zero();
      Eigen::Matrix<double, kParams, 1> g;
      double rr = 0;
      if (structured_normal(theta, gram, g, rr) && compress(gram, g, rr, residuals, jacobian))
        return true;
      // Not finite, or a chunk that cannot determine every parameter: the rows and a QR.
    }
    thread_local std::vector<double> r, j;
    r.resize(static_cast<size_t>(rows_));
    j.resize(static_cast<size_t>(rows_) * kParams);
    if (!evaluate_rows(theta, r.data(), j.data())) return false;
    using Rows = Eigen::Matrix<double, Eigen::Dynamic, kParams, Eigen::RowMajor>;
    const Eigen::Map<const Eigen::VectorXd> rv(r.data(), rows_);
    // R from the Cholesky factor of JᵀJ = RᵀR and the residuals from Rᵀρ = Jᵀr: a tenth of a
    // QR's work. A chunk whose rows do not determine every parameter (all readings seen in
    // one direction) falls back to the QR, which needs no inverse.
    const Eigen::Map<const Rows> jm(j.data(), rows_, kParams);
    Square gram = Square::Zero();
    gram.template selfadjointView<Eigen::Lower>().rankUpdate(jm.transpose());
    gram = gram.template selfadjointView<Eigen::Lower>();
    const Eigen::Matrix<double, kParams, 1> g = jm.transpose() * rv;
    if (compress(gram, g, rv.squaredNorm(), residuals, jacobian)) return true;
    if (!jm.allFinite() || !rv.allFinite()) return false;
    Eigen::Map<Eigen::Matrix<double, kParams + 1, kParams, Eigen::RowMajor>> jout(jacobian);
    jout.setZero();
    const Eigen::HouseholderQR<Rows> qr(jm);
    const Eigen::VectorXd qtr = qr.householderQ().transpose() * rv;
    for (int k = 0; k < kParams; ++k) residuals[k] = qtr[k];
    residuals[kParams] = qtr.tail(rows_ - kParams).norm();
    jout.template topRows<kParams>() =
        qr.matrixQR().template topRows<kParams>().template triangularView<Eigen::Upper>();
    return true;
  }

  using Square = Eigen::Matrix<double, kParams, kParams>;

  // R from the Cholesky factor of JᵀJ = RᵀR and the residuals from Rᵀρ = Jᵀr, with the rest
  // of |r|² in one more residual; false when the chunk's JᵀJ is not safely positive definite.
  static bool compress(const Square& gram, const Eigen::Matrix<double, kParams, 1>& g, double rr,
                       double* residuals, double* jacobian) {
    if (!gram.allFinite() || !g.allFinite() || !std::isfinite(rr)) return false;
    const Eigen::LLT<Square> llt(gram);
    if (llt.info() != Eigen::Success) return false;
    const Square upper = llt.matrixU();
    if (!(upper.diagonal().minCoeff() > 1e-7 * upper.diagonal().maxCoeff())) return false;
    Eigen::Map<Eigen::Matrix<double, kParams + 1, kParams, Eigen::RowMajor>> jout(jacobian);
    jout.setZero();
    const Eigen::Matrix<double, kParams, 1> rho =
        upper.transpose().template triangularView<Eigen::Lower>().solve(g);
    for (int k = 0; k < kParams; ++k) residuals[k] = rho[k];
    residuals[kParams] = std::sqrt(std::max(0.0, rr - rho.squaredNorm()));
    jout.template topRows<kParams>() = upper;
    return true;
  }

  // The chunk's JᵀJ, Jᵀr and |r|² (after the loss) from the functor's structured sums. Under a
  // Cauchy loss, r' = φr and J' = φJ + 2φ′·r·gᵀ with g = Jᵀr, so J'ᵀJ' = φ²JᵀJ + κ·g·gᵀ with
  // κ = 4φφ′ + 4φ′²|r|², and J'ᵀr' = (φ² + 2φφ′|r|²)·g.
  bool structured_normal(const double* theta, Square& gram, Eigen::Matrix<double, kParams, 1>& g,
                         double& rr) const requires StructuredNormal<Functor> {
    const auto at = Functor::at_theta(theta);
    typename Functor::NormalSums sums;
    g.setZero();
    // Under the loss, the readings' κ·g·gᵀ as two products at the end (κ ≥ 0 and κ < 0, each
    // column scaled by sqrt|κ|) rather than a rank-one update per reading (a sixth of a fit).
    using Columns = Eigen::Matrix<double, kParams, Eigen::Dynamic>;
    thread_local Columns up, down;
    Eigen::Index ups = 0, downs = 0;
    if (c2_ > 0) {
      up.resize(kParams, static_cast<Eigen::Index>(index_.size()));
      down.resize(kParams, static_cast<Eigen::Index>(index_.size()));
    }
    for (const int i : index_) {
      double r[kResiduals], gi[kParams];
      double phi = 1, dphi = 0, s = 0;
      functors_[i].add_normal(
          at,
          [&](const double* res) {
            for (int k = 0; k < kResiduals; ++k) s += res[k] * res[k];
            if (c2_ > 0) cauchy(s, phi, dphi);
            return phi * phi;
          },
          sums, r, gi);
      const Eigen::Map<const Eigen::Matrix<double, kParams, 1>> gv(gi);
      if (c2_ > 0) {
        const double kappa = 4 * phi * dphi + 4 * dphi * dphi * s;
        if (kappa >= 0)
          up.col(ups++) = std::sqrt(kappa) * gv;
        else
          down.col(downs++) = std::sqrt(-kappa) * gv;
        g += (phi * phi + 2 * phi * dphi * s) * gv;
      } else {
        g += gv;
      }
      rr += phi * phi * s;
    }
    if (ups) gram.template selfadjointView<Eigen::Lower>().rankUpdate(up.leftCols(ups), 1.0);
    if (downs) gram.template selfadjointView<Eigen::Lower>().rankUpdate(down.leftCols(downs), -1.0);
    gram = gram.template selfadjointView<Eigen::Lower>();
    sums.add_to(gram);
    return true;
  }

  // The Cauchy loss' factor φ(s) = sqrt(ρ(s)/s) and its derivative, by the series below
  // s = 10⁻⁸c² where the quotient loses its digits.
  void cauchy(double s, double& phi, double& dphi) const {
    if (s < 1e-8 * c2_) {
      phi = 1 - s / (4 * c2_);
      dphi = -1 / (4 * c2_);
    } else {
      const double l = std::log1p(s / c2_);
      phi = std::sqrt(c2_ * l / s);
      // dφ/ds = d(φ²)/ds / 2φ, φ² = c²·log(1 + s/c²)/s.
      dphi = (c2_ / (s + c2_) / s - c2_ * l / (s * s)) / (2 * phi);
    }
  }

  // The m residual rows (and their Jacobian, row-major, when `j` is given) uncompressed.
  bool evaluate_rows(const double* theta, double* residuals, double* jac) const {
    const Pass<Functor> pass(theta);
    for (size_t n = 0; n < index_.size(); ++n) {
      const Functor& f = functors_[index_[n]];
      double* r_out = residuals + n * kResiduals;
      if (jac) {
        double* j_out = jac + n * kResiduals * kParams;  // row-major
        if constexpr (ClosedForm<Functor>) {
          if (!pass.jacobian(f, r_out, j_out)) return false;
          robust_jacobian(r_out, j_out);
          continue;
        }
        using Jet = ceres::Jet<double, kParams>;
        Jet p[kParams], r[kResiduals];
        for (int k = 0; k < kParams; ++k) p[k] = Jet(theta[k], k);
        if (!f(p, r)) return false;
        robust(r);
        for (int i = 0; i < kResiduals; ++i) {
          r_out[i] = r[i].a;
          for (int k = 0; k < kParams; ++k) j_out[i * kParams + k] = r[i].v[k];
        }
      } else {
        if (!pass.residual(f, r_out)) return false;
        robust(r_out);
      }
    }
    return true;
  }

 private:
  template <typename T>
  void robust(T* r) const {
    if (c2_ <= 0) return;
    using std::log1p;
    using std::sqrt;
    T s = r[0] * r[0];
    for (int i = 1; i < kResiduals; ++i) s += r[i] * r[i];
    // ρ(s)/s → 1 − s/(2c²) as s → 0, where the quotient itself loses its digits.
    const T factor =
        s < T(1e-8 * c2_) ? T(1.0) - s / T(4 * c2_) : sqrt(T(c2_) * log1p(s / T(c2_)) / s);
    for (int i = 0; i < kResiduals; ++i) r[i] *= factor;
  }

  // robust() on a residual with its closed-form Jacobian: r' = φ(s)·r with s = |r|², so
  // dr' = φ·dr + r·φ'(s)·2rᵀdr (φ as in robust(); its series below s = 10⁻⁸c²).
  void robust_jacobian(double* r, double* j) const {
    if (c2_ <= 0) return;
    double s = 0;
    for (int i = 0; i < kResiduals; ++i) s += r[i] * r[i];
    double phi, dphi;
    cauchy(s, phi, dphi);
    double rj[kParams] = {};
    for (int i = 0; i < kResiduals; ++i)
      for (int k = 0; k < kParams; ++k) rj[k] += r[i] * j[i * kParams + k];
    for (int i = 0; i < kResiduals; ++i)
      for (int k = 0; k < kParams; ++k)
        j[i * kParams + k] = phi * j[i * kParams + k] + r[i] * dphi * 2 * rj[k];
    for (int i = 0; i < kResiduals; ++i) r[i] *= phi;
  }

  const Functor* functors_;
  std::vector<int> index_;
  double c2_;
  int rows_ = 0;
  bool compressed_ = false;
  // The last compressed evaluation and its θ (Ceres evaluates one block at a time here).
  mutable bool cached_ = false;
  mutable double cache_theta_[kParams] = {};
  mutable double cache_residuals_[kParams + 1] = {};
  mutable double cache_jacobian_[(kParams + 1) * kParams] = {};
};

}  // namespace magrig::model
