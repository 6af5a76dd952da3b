#pragma once
// Algebraic ellipsoid fits: the seed paper's 9-term fit of its eq. (4), and Li & Griffiths' (2004)
// ellipsoid-specific direct fit. Both read the data through one-pass scatter sums, so 10^6 samples
// need no N×10 design matrix.
#include <Eigen/Core>
#include <optional>
#include <span>

#include "calib/result.hpp"
#include "calib/types.hpp"

namespace magrig {

// A general quadric  v0 x² + v1 y² + v2 z² + 2 v3 yz + 2 v4 xz + 2 v5 xy + 2 v6 x + 2 v7 y + 2 v8 z
// + v9 = 0, in the normalised units of the accumulator that produced it (nT / scale_nT).
using QuadricCoefficients = Eigen::Matrix<double, 10, 1>;

// Centre and shape of an ellipsoid: |W_unit · (x − centre)| = 1 (W_unit symmetric positive
// definite), in normalised units.
struct EllipsoidGeometry {
  Vec3 centre = Vec3::Zero();
  Mat3 w_unit = Mat3::Identity();
};

// Converts a quadric to centre and shape; an error when the quadric is not a real ellipsoid.
Result<EllipsoidGeometry> ellipsoid_from_quadric(const QuadricCoefficients& v);

// d = [x², y², z², 2yz, 2xz, 2xy, 2x, 2y, 2z, 1] of one normalised point: the quadric's terms.
Eigen::Matrix<double, 10, 1> quadric_terms(const Vec3& p);

// One-pass accumulator of the 10×10 scatter matrix Σ d dᵀ with d = [x², y², z², 2yz, 2xz, 2xy, 2x,
// 2y, 2z, 1] of normalised points. Samples are buffered in blocks and added with a symmetric rank
// update, so memory stays constant whatever the number of samples.
class ScatterAccumulator {
 public:
  // scale_nT: divides every sample; 0 = take the norm of the first sample.
  explicit ScatterAccumulator(double scale_nT = 0);
  void add(const Vec3& field_nT);
  void add(std::span<const Vec3> fields_nT);
  // Flushes the block buffer and returns the (full, symmetric) scatter matrix.
  const Eigen::Matrix<double, 10, 10>& scatter();
  double scale_nT() const { return scale_nT_; }
  long count() const { return count_; }

 private:
  static constexpr int kBlock = 512;
  void flush();
  double scale_nT_;
  long count_ = 0;
  int in_block_ = 0;
  Eigen::Matrix<double, 10, kBlock> block_;
  Eigen::Matrix<double, 10, 10> scatter_ = Eigen::Matrix<double, 10, 10>::Zero();
};

// Li & Griffiths (2004), k = 4: minimises the algebraic distance subject to 4J − I² = 1, which
// admits only ellipsoids (whose shortest axis is at least half the longest).
Result<QuadricCoefficients> li_griffiths_fit(const Eigen::Matrix<double, 10, 10>& scatter);

// The seed paper's eq. (4): C1 x² + C2 y² + C3 z² + C4 xy + C5 yz + C6 xz + C7 x + C8 y + C9 z = 1,
// solved by linear least squares on normalised points, as written (no ellipsoid constraint).
struct PaperFit {
  Eigen::Matrix<double, 9, 1> c;               // C1..C9 in normalised units
  QuadricCoefficients quadric;                 // the same surface in the general form
  Eigen::Matrix<double, 9, 9> normal_inverse;  // (DᵀD)⁻¹, for the covariance
  double algebraic_rms = 0;                    // RMS of Dc − 1
};
Result<PaperFit> paper_fit(std::span<const Vec3> points_normalised);

}  // namespace magrig
