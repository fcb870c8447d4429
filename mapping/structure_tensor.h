// Single-image baseline fibre estimator: the structure tensor of one image (MODELS.md B).
//
// The fibre texture (filament striations, tow edges) runs along the fibres, so the intensity
// gradient is perpendicular to them. On the reference image of a registered set (channel N/2 of
// the virtual image, on the undistorted reference grid):
//
//   J = G_ρ * (∇I ∇Iᵀ)     (Sobel gradients, Gaussian window of std ρ px)
//   gradient angle α = ½ atan2(2 J₁₂, J₁₁ − J₂₂),  fibre direction in the image: α + 90°
//   coherence c = sqrt((J₁₁ − J₂₂)² + 4 J₁₂²) / (J₁₁ + J₂₂)    (0: isotropic, 1: one direction)
//
// The image direction is lifted to the tangent plane at the pixel's surface point through the
// Jacobian of the pinhole projection of the reference camera (the direction in the tangent plane
// whose image is along the fibre direction). Needs no light geometry at all, so it serves as the
// baseline that ignores the reflectance; it is biased where the texture is weak or dominated by
// other structure (tow edges of a weave run both ways). Pixels whose window touches an invalid
// pixel, or with coherence below min_coherence, are rejected (counted as low modulation); the
// inclination and distance filters are those of estimate_fibres().
//
// Thread-compatible; allocates its scratch in `out`.
#pragma once

#include "geometry/camera.h"
#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"

namespace cfrp::mapping {

struct StructureTensorConfig {
  double window_sigma_px = 2.0;  // ρ
  double min_coherence = 0.2;
  double min_mean_dn = 10;       // darker reference pixels: rejected as dark
  std::vector<std::string> validate() const;
};

// `pinhole`: the undistorted camera of the set's reference grid (same width and height).
// Fills `out` like estimate_fibres(): angle ψ in tangent_basis(), direction (tilt 0),
// modulation = coherence, counters. Throws std::invalid_argument for an invalid config or a
// camera whose size differs from the set's.
void estimate_fibres_structure_tensor(const RegisteredSet& set,
                                      const geometry::PinholeCamera& pinhole,
                                      const StructureTensorConfig& config,
                                      const SurfaceFilterConfig& filter, FibreMeasurements& out);

}  // namespace cfrp::mapping
