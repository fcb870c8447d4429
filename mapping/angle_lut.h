// Angle lookup table: the systematic bias of a fibre angle estimator as a function of the angle
// it reports, measured on a unidirectional coupon at known angles (calib/), and its removal.
//
// With N LEDs the 2nd circular harmonic picks up the (N−2)th alias (for N = 8 the 6th): a bias
// periodic in ψ with period 2π/N (45° for N = 8) that grows as the specular lobe narrows
// (MODELS.md B). A real sensor adds biases with period π (LED mounting errors, residual gain
// errors: measured ≈ 0.1° · cos 2(ψ − ψ₀) on the simulated sensor), so the calibration uses the
// full period π by default. The table samples bias(ψ̂) = ψ̂ − ψ on a uniform grid over one period,
//   ψ̂_k = k · period / K,  k = 0 … K−1,
// and is interpolated linearly (periodically) in between. Correction: ψ' = (ψ̂ − bias(ψ̂)) mod π.
// An empty table corrects nothing.
//
// Also here: tow-aware smoothing of the per-pixel angles (GatedAngleSmoother), the other
// correction applied after estimate_fibres() in the evaluation's code path.
//
// Thread-compatible value types; apply_angle_lut() allocates nothing.
#pragma once

#include <span>
#include <string>
#include <vector>

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"

namespace cfrp::mapping {

struct AngleLut {
  double period_rad = 3.14159265358979324;  // π: any axial bias; π/4 holds only the 8-LED alias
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

// The table is indexed by the fibre angle relative to the *sensor* (the LED ring turns with
// it): ψ_s = ψ − δ, δ the azimuth, in the tangent basis (t₁, t₂) of the pixel, of the reference
// camera's +X axis projected onto the tangent plane (sensor_angle_offset()). On the calibration
// coupon the camera's +X lies along the part's +X, so there δ = 0.
double sensor_angle_offset(const RegisteredSet& set, std::size_t pixel);

// Applies the table to the accepted pixels of `m` (estimate_fibres() output for `set`):
// ψ' = (ψ − bias(ψ − δ)) mod π, and the 3D direction cos θ (cos ψ' t₁ + sin ψ' t₂) + sin θ n
// (tangent_basis() of the set's normal, θ the fitted tilt). No-op for an empty table.
void apply_angle_lut(const AngleLut& lut, const RegisteredSet& set, FibreMeasurements& m);

}  // namespace cfrp::mapping
