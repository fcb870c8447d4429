// Fibre orientation from N intensities of one surface point lit by N LEDs (MODELS.md B).
//
// A fibre is a glossy cylinder: it shines when the half vector h between light and view is
// perpendicular to it, so the intensity as a function of the azimuth φ of h in the tangent plane
// is π-periodic with its maxima at φ = ψ ± 90° (ψ: fibre azimuth). Per sample:
//
//   I(φ_i) ≈ a₀ + a₁c cos φ_i + a₁s sin φ_i + a₂c cos 2φ_i + a₂s sin 2φ_i     (least squares)
//   ψ̂ = ½ atan2(−a₂s, −a₂c)          (the minus: bright LEDs are perpendicular to the fibres)
//   modulation m = |a₂| / a₀          (~0 on resin, gaps and stitching: a confidence)
//
// φ_i is the azimuth of the half vector of image i *at the pose of image i*, in the tangent
// basis (t₁, t₂) of the point (tangent_basis()), so the sensor may move and turn within a set.
// With uniform azimuths and a static sensor the fit reduces to the closed form
// ψ̂ = ½ atan2(−Im S₂, −Re S₂), S₂ = Σ I_i e^{2jφ_i} (static_closed_form()).
// Angles are axial: ψ̂ ∈ [0, π).
//
// Thread-safe free functions and value types; no allocation.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <optional>
#include <span>
#include <string_view>

namespace cfrp::mapping {

struct HarmonicFit {
  double a0 = 0, a1c = 0, a1s = 0, a2c = 0, a2s = 0;
  bool ok = false;  // false: the azimuths do not determine the 2nd harmonic (too few, clustered)

  double angle_rad() const;   // ψ̂ ∈ [0, π)
  double modulation() const;  // |a₂| / a₀ (0 when a₀ ≤ 0)
};

// Least-squares fit of the 0th–2nd harmonics; intensities.size() == azimuths_rad.size() ≥ 5.
HarmonicFit fit_harmonics(std::span<const float> intensities, std::span<const float> azimuths_rad);

// Closed form with the second circular harmonic only (static sensor, uniform azimuths).
HarmonicFit static_closed_form(std::span<const float> intensities,
                               std::span<const float> azimuths_rad);

// Precomputed least-squares rows for a fixed set of azimuths: a = P · I with P = (AᵀA)⁻¹Aᵀ.
// Lets many pixels that share one light geometry (a tile of a set) skip the per-pixel solve.
struct HarmonicSolver {
  static constexpr int kMaxImages = 32;
  int n = 0;
  bool ok = false;
  float rows[5][kMaxImages] = {};  // a0, a1c, a1s, a2c, a2s

  // Builds P for the azimuths; ok = false when they do not determine all five coefficients.
  static HarmonicSolver for_azimuths(std::span<const float> azimuths_rad);
  HarmonicFit apply(std::span<const float> intensities) const;
};

// The estimator used in motion: a linear model in the tangent components (hx, hy) of the unit
// half vectors, after the intensities are corrected for the known LED fall-off. To first order
// in the specular cone exp(−(h·f)²/2σ²) ≈ 1 − (h·f)²/2σ², with f = (cos ψ, sin ψ) in the tangent
// plane, (h·f)² = ½|h_t|² + ½[(hx² − hy²) cos 2ψ + 2 hx hy sin 2ψ], so
//
//   I_i ≈ c₀ + c₁ hx + c₂ hy + c₃ |h_t|² + β (hx² − hy²) + γ (2 hx hy)
//   ψ̂ = ½ atan2(−γ, −β),   modulation = |(β, γ)| · mean|h_t|² / mean I
//
// For a static sensor looking straight down (|h_t| equal for all LEDs) this is the harmonic fit
// above; when the view is tilted or the sensor turns, it keeps using the true |h_t| of every
// image instead of its azimuth alone (the 1st-harmonic terms absorb what the fall-off
// correction leaves). Needs N ≥ 6 samples with spread half vectors.
struct HalfVectorFit {
  double c[6] = {0, 0, 0, 0, 0, 0};  // c₀ c₁ c₂ c₃ β γ
  double mean_ht2 = 0, mean_i = 0;
  bool ok = false;
  double angle_rad() const;   // ψ̂ ∈ [0, π)
  double modulation() const;
};
HalfVectorFit fit_half_vector_model(std::span<const float> intensities,
                                    std::span<const Eigen::Vector2f> half_vectors_tangent);

// The physical cone model (MODELS.md A), fitted per pixel. With every sample corrected for the
// LED's gain and geometric fall-off (y_i = (I_i − black) / F_i), a fibre of azimuth ψ tilted out
// of the tangent plane by θ (weave crimp), f = cos θ (cos ψ, sin ψ, 0) + sin θ (0, 0, 1) in the
// tangent frame (t₁, t₂, n), predicts
//
//   y_i = A · g_i(ψ, θ) + C,   g_i = exp(−(h_i·f)² / 2σ²) + κ · sqrt(1 − (l_i·f)²)
//
// (specular cone + Kajiya–Kay diffuse; C: isotropic light such as resin). σ and κ come from the
// sensor calibration (a unidirectional coupon), never from the simulator's truth. For fixed
// (ψ, θ) the model is linear in (A, C) (variable projection). ψ: a 12-point grid over [0, π),
// θ: 3 points over ±max_tilt/2 at each ψ node, then coordinate-wise parabolic refinement of both
// with θ bounded by ±max_tilt; A > 0 is enforced (a negative amplitude would fit the
// perpendicular angle). The tilt matters because h·f gains sin θ · h_z with h_z ≈ 1: a crimp of
// 4° shifts the cone by ≈ 0.07 rad, a third of σ, so an in-plane fit of a crimped tow leaves a
// large residual and a biased ψ. max_tilt_rad = 0 fits in-plane fibres only (θ ≡ 0).
// Unlike the harmonic fits it needs no small-lobe approximation and no uniform azimuths, so it
// holds where the view is tilted (image corners: the half vectors' tangent parts then differ by a
// factor ≈ 5 between LEDs) and the 45°-periodic aliasing bias of narrow lobes does not arise.
// Cost: ≈ 60 evaluations of N exponentials per pixel (≈ 30 without tilt).
// Solvers of the same least-squares problem:
//   kGaussNewton  start at the second circular harmonic of the half-vector azimuths
//                 (ψ₀ = ½ atan2(−Σ ỹ sin 2φ, −Σ ỹ cos 2φ), ỹ = y − ȳ, θ₀ = 0, (A, C) by linear
//                 least squares), then damped Gauss–Newton steps on (ψ, θ, A, C) with analytic
//                 derivatives, steps clamped to ±0.3 rad in ψ and to the tilt bound in θ, a step
//                 that raises the residual halved (backtracking); (A, C) re-solved linearly at
//                 the best angles. iterations + 3 model evaluations per pixel, in float.
//                 estimate_fibres() hands a pixel whose fit ends without a positive amplitude to
//                 the grid search.
//                 It misses the global minimum at oblique views and for crimped tows (tilt 6°:
//                 up to 0.12° and residuals far above the grid's in
//                 tests/mapping/fibre_estimator_test.cc; in eval fibre weave: flat 0.315° vs
//                 0.290°), from a start that can be tens of degrees off there.
//   kGridGaussNewton  (default) the same Gauss–Newton started from the best node of a ψ × θ
//                 grid (grid_psi_nodes in-plane nodes, then the tilts ±max_tilt/2 at the best
//                 node and its two neighbours; each scored by its linear (A, C) fit, A > 0): the
//                 start lies in the global minimum's basin. grid_psi_nodes + 6 + iterations + 1
//                 model evaluations per pixel, in float, vectorised over pixels.
//   kGridSearch   the reference: the ψ × θ grid with Newton refinement on a 3×3 stencil
//                 described above (≈ 60 evaluations, double, one pixel at a time; slow).
enum class ConeSolver { kGaussNewton, kGridGaussNewton, kGridSearch };
struct ConeModel {
  double lobe_sigma_rad = 0.2;  // σ
  double diffuse_ratio = 0.2;   // κ = k_d / k_s
  double max_tilt_rad = 0.14;   // |θ| bound (8°); 0: in-plane fibres only
  ConeSolver solver = ConeSolver::kGridGaussNewton;
  // 3 steps reach the exact samples' angles and tilts of the unit tests
  // (tests/mapping/fibre_estimator_test.cc) since the Gauss–Newton steps converge quadratically
  // (internal/cone_fit.h, λ). 8 ψ nodes pass them too, but with a narrow lobe seen from a wide
  // LED zenith (σ 0.1 rad, γ 45°: the cone is ≈ 15° wide in ψ) they doubled the flat error of
  // a UD field (0.197° against 0.107°); docs/registration.md, "Faster fits".
  int gauss_newton_iterations = 3;  // kGaussNewton, kGridGaussNewton: 1…10
  int grid_psi_nodes = 12;          // kGridGaussNewton: 6…48
};
// "gauss-newton", "grid-gauss-newton", "grid" (command lines and config files).
const char* to_string(ConeSolver s);
std::optional<ConeSolver> cone_solver_from_string(std::string_view name);

struct ConeFit {
  double psi_rad = 0;   // ψ̂ ∈ [0, π)
  double tilt_rad = 0;  // θ̂ for that ψ̂ (positive: f rises towards +n along cos ψ t₁ + sin ψ t₂)
  double amplitude = 0, offset = 0;
  double rms_residual = 0;
  double modulation = 0;  // A · (max g − min g) / mean y: ~0 on resin, gaps, stitching
  bool ok = false;        // false: too few samples, or no positive-amplitude fit
};
// y, h, l: one entry per image (≥ 4); h, l unit half vectors and light directions in the tangent
// frame (t₁, t₂, n) of the point.
ConeFit fit_cone_model(std::span<const float> y, std::span<const Eigen::Vector3f> h,
                       std::span<const Eigen::Vector3f> l, const ConeModel& model);

// Tangent basis at a point with unit normal n: t₁ = part +X projected onto the tangent plane
// (part +Y where n is within ~8° of ±X), t₂ = n × t₁. Fibre azimuths ψ are measured from t₁
// towards t₂; the 3D fibre direction is cos ψ t₁ + sin ψ t₂.
void tangent_basis(const Eigen::Vector3d& n, Eigen::Vector3d& t1, Eigen::Vector3d& t2);

// Azimuth of the half vector between the directions to the light and to the camera, in the
// tangent basis of the point X (all in the part frame).
double half_vector_azimuth(const Eigen::Vector3d& X, const Eigen::Vector3d& light,
                           const Eigen::Vector3d& camera_centre, const Eigen::Vector3d& t1,
                           const Eigen::Vector3d& t2);

// Azimuth of a fibre direction in the part's XY plane, in degrees in [0, 180).
double xy_azimuth_deg(const Eigen::Vector3d& direction);

// |a − b| for axial angles (period π), in [0, π/2].
double axial_difference_rad(double a, double b);

}  // namespace cfrp::mapping
