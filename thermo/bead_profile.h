// The profile across a glue bead in one gate image (docs/thermography.md, "R's bead by a fit,
// in h"): the glue reflects less heat than the air-backed skin beside it, and the lateral
// diffusion blurs the heat (h, not log h). Along a chord across the bead, at the offset n (px):
//
//   h(n) = r0 + r1 · n − D · [Φ((n − a) / σ) − Φ((n − b) / σ)]
//
// a band [a, b] of depth D blurred by σ on a linear background (the two rims may differ). The
// half level between the profile's floor and its rims lies at the band's edges only where the
// floor is reached (b − a ≫ σ); a deep bead seen late, with σ a third of its width, comes out
// wider that way. The fit recovers a and b also where the floor is not reached, as long as the
// profile still shows a flattened floor (b − a ≳ 2.5 σ).
//
// Thread-safe free function.
#pragma once

#include <vector>

namespace cfrp::thermo {

struct BandFit {
  bool ok = false;
  double a = 0, b = 0;      // the band's edges (px, the samples' offsets)
  double depth = 0;         // D, in the units of h
  double sigma = 0;         // the blur (px)
  double r0 = 0, r1 = 0;    // the background at n = 0 and its slope
  double rms = 0;           // of the residuals
};

// Least squares (Levenberg–Marquardt) of the model on the samples h[i] at n = n_first + i,
// from the guess [a0, b0] (the band's edges by another rule) and sigma0. ok: converged, D > 0,
// D ≥ 4 × the residuals' rms, a < b with both at least a sample inside the span, and σ in
// [0.25, the span / 2].
BandFit fit_blurred_band(const std::vector<float>& h, double n_first, double a0, double b0,
                         double sigma0);

}  // namespace cfrp::thermo
