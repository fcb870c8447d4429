// The profile across a glue bead in one gate image (docs/thermography.md, "R's bead by a fit,
// in h"): the glue reflects less heat than the air-backed skin beside it, and the lateral
// diffusion blurs the heat (h, not log h). Along a chord across the bead, at the offset n (px):
//
//   h(n) = r0 + r1 · n − D · B(n) − D1 · [(n − m) · B(n) + σ · (φ((n − a) / σ) − φ((n − b) / σ))],
//   B(n) = Φ((n − a) / σ) − Φ((n − b) / σ)
//
// a band [a, b] blurred by σ on a linear background (the two rims may differ), whose depth
// D + D1 · (n − m) changes across it (m: the guess's centre). The skin's thickness changes
// smoothly over the part, and the glue's contrast with it: a band of one depth fitted to a
// contrast 20 % higher at one edge than at the centre puts both edges about 0.5 px towards that
// edge, whatever the blur (docs/thermography.md, "R's bead with a depth that changes across
// it"). The half level between the profile's floor and its rims lies at the band's edges only
// where the floor is reached (b − a ≫ σ); a deep bead seen late, with σ a third of its width,
// comes out wider that way. The fit recovers a and b also where the floor is not reached, as
// long as the profile still shows a flattened floor (b − a ≳ 2.5 σ).
//
// Thread-safe free function.
#pragma once

#include <cmath>
#include <vector>

namespace cfrp::thermo {

// Φ, the standard normal distribution function (a blurred step's profile).
inline double normal_cdf(double u) { return 0.5 * std::erfc(-u * M_SQRT1_2); }

struct BandFit {
  bool ok = false;
  double a = 0, b = 0;      // the band's edges (px, the samples' offsets)
  double depth = 0;         // D, in the units of h, at the guess's centre m = (a0 + b0) / 2
  double depth_slope = 0;   // D1: the depth changes across the band, D + D1 · (n − m)
  double sigma = 0;         // the blur (px)
  double r0 = 0, r1 = 0;    // the background at n = 0 and its slope
  double rms = 0;           // of the residuals
};

// The first guess of a band on the samples h[i] at n = n_first + i (at least 4): the background
// r0 + r1 · n through the mean of each end's quarter, and the largest dip below it.
struct BandGuess {
  double r0 = 0, r1 = 0, depth = 0;
};
BandGuess guess_band(const std::vector<float>& h, double n_first);

// Least squares (Levenberg–Marquardt) of the model on the samples h[i] at n = n_first + i,
// from the guess [a0, b0] (the band's edges by another rule) and sigma0. ok: converged, D > 0,
// D ≥ 4 × the residuals' rms, the depth > 0 at both edges, a < b with both at least a sample
// inside the span, and σ in [0.25, the span / 2].
BandFit fit_blurred_band(const std::vector<float>& h, double n_first, double a0, double b0,
                         double sigma0);

}  // namespace cfrp::thermo
