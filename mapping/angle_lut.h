// Angle lookup table: the systematic bias of a fibre angle estimator as a function of the angle
// it reports, measured on a unidirectional coupon at known angles (calib/), and its removal.
//
// With N LEDs the 2nd circular harmonic picks up the (N−2)th alias (for N = 8 the 6th): a bias
// periodic in ψ with period 2π/N (45° for N = 8) that grows as the specular lobe narrows
// (MODELS.md B). The table samples bias(ψ̂) = ψ̂ − ψ on a uniform grid over one period,
//   ψ̂_k = k · period / K,  k = 0 … K−1,
// and is interpolated linearly (periodically) in between. Correction: ψ' = (ψ̂ − bias(ψ̂)) mod π.
// An empty table corrects nothing.
//
// Thread-compatible value type; apply_angle_lut() allocates nothing.
#pragma once

#include <span>
#include <string>
#include <vector>

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"

namespace cfrp::mapping {

struct AngleLut {
  double period_rad = 0.785398163397448;  // π/4: the alias period of an 8-LED ring
  std::vector<double> bias_rad;           // K samples over one period; empty: no correction

  bool empty() const { return bias_rad.empty(); }
  // bias(ψ̂), periodic linear interpolation; 0 for an empty table.
  double bias(double psi_hat_rad) const;
  // (ψ̂ − bias(ψ̂)) mod π, in [0, π).
  double correct(double psi_hat_rad) const;
  // Every problem at once: period must divide π (π / period an integer ≥ 1), ≥ 4 finite
  // samples when not empty, |bias| < period / 2.
  std::vector<std::string> validate() const;
};

// Builds the table from coupon measurements: pairs of the known angle ψ_j and the estimator's
// mean reported angle ψ̂_j (axial, any range). The bias b_j = ψ̂_j − ψ_j (wrapped to ±π/2) is
// placed at ψ̂_j mod period and resampled onto `bins` uniform nodes by periodic linear
// interpolation between the sorted measurements. Needs ≥ 3 measurements at distinct phases.
// Throws std::invalid_argument otherwise.
AngleLut build_angle_lut(std::span<const double> true_psi_rad, std::span<const double> est_psi_rad,
                         double period_rad, int bins);

// Applies the table to the accepted pixels of `m` (estimate_fibres() output for `set`): the
// angle ψ and the 3D direction cos θ (cos ψ t₁ + sin ψ t₂) + sin θ n (tangent_basis() of the
// set's normal, θ the fitted tilt) are both updated. No-op for an empty table.
void apply_angle_lut(const AngleLut& lut, const RegisteredSet& set, FibreMeasurements& m);

}  // namespace cfrp::mapping
