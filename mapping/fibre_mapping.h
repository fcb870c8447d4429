// From a registered set to fibre measurements on the mesh: per-pixel fibre estimation
// (fibre_estimator.h) with the light geometry of every image at its own pose, then the surface
// mapper that lifts the angle to a 3D tangent direction and filters by view inclination and
// distance (DESIGN.md §1).
//
// Per valid pixel of the set, every sample is corrected first:
//   y_i = (I_i − black) / (G_i · F_i · V_i)
// with G_i the flat-field gain of the LED, F_i its geometric fall-off at the point from the
// nominal sensor model, (r₀/r)² (cos ε / cos ε₀)^e (r₀, ε₀: the LED seen from the on-axis point
// at the stand-off), and V_i the lens vignetting at the point's ray angle in image i,
// 1 + v₁ ρ² + v₂ ρ⁴ (ρ: undistorted normalised radius). black, G, v₁, v₂ come from the flat-field
// calibration (calibrate_flat_field()), σ and κ of the cone model from the coupon calibration
// (calibrate_cone_model()). One model is then fitted per pixel with the light and view
// directions of each image at its own pose:
//   kCone        fit_cone_model (fibre_estimator.h): the physical specular cone (default)
//   kHalfVector  fit_half_vector_model: linearised cone (small lobe argument only)
//   kHarmonic    fit_harmonics on the half-vector azimuths (uniform-azimuth, head-on view only)
// Pixels whose fit is dark, saturated, weakly modulated (resin, gaps) or, for the cone model,
// leaves a large residual (samples that mix fibre and resin near a tow edge: bilinear sampling
// straddles the edge) are rejected and counted. The accepted angles are then averaged over the
// accepted pixels of a (2r+1)² neighbourhood as axial vectors e^{2jψ} weighted by modulation
// (the tangent basis turns slowly over a few pixels), which divides the noise by ≈ 2r+1
// without letting a rejected neighbour in.
// Estimator kinds: kMotion uses every image's own pose; kStatic takes the reference pose for all
// (the static-sensor assumption, as a baseline).
//
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "mapping/fibre_estimator.h"
#include "mapping/registration.h"

namespace cfrp::mapping {

enum class FibreEstimatorKind { kMotion, kStatic };
// kHalfVector: fit_half_vector_model; kHarmonic: fit_harmonics on the half-vector azimuths only.
enum class FibreModel { kCone, kHalfVector, kHarmonic };

// Registration refinement from the reflectance model (docs/registration.md, "Shift
// refinement"). The poses place the samples of a set to a fraction of a pixel, and on crimped
// or textured tows a fraction of a pixel moves the fibre angle by tenths of a degree. After a
// first estimate, the samples of each image are moved by one shift (distorted pixels, the same
// over the image) that best explains what the per-pixel cone models leave: per pixel of a
// subset, the residual r = y − m(ψ̂, θ̂, A, C) and the sample gradients B (∂y_i/∂shift_i) give,
// with the pixel's four parameters eliminated (Schur complement),
//   (Σ Bᵀ P B / s² + Λ) δ = −Σ Bᵀ P r / s² − Λ (shift − shift₀),   P = I − J (JᵀJ)⁻¹ Jᵀ,
// s² the residual variance per sample, Λ the prior (prior_sigma_px per axis around the poses'
// registration shift₀); Gauss–Newton steps on samples of the images smoothed by a Gaussian of
// smoothing_sigma_px (a smooth function of the position: the pixel-scale striations would make
// the linearisation hold only over a tenth of a pixel). The reference image's shift stays (it
// is the gauge). Pixels whose fit residual exceeds max_residual (tow edges, gaps) are left out.
struct ShiftRefinementConfig {
  int iterations = 4;               // Gauss–Newton steps; 0: off
  int stride_px = 3;                // the subset: one pixel per stride × stride cell at least
                                    //   (set pixels: RegisteredSet::step reference pixels each),
  int target_pixels = 2500;         //   and coarser where more valid pixels than this pass the
                                    //   view-inclination filter; at most 4× this many are used
  double max_residual = 0.03;       // rms / mean of a pixel's fit above this: not used
  double prior_sigma_px = 1.0;      // 1σ of the poses' registration error, per axis
  double max_shift_px = 3.0;        // |shift − shift₀| bound
  int min_pixels = 200;             // fewer usable pixels: no refinement
  double smoothing_sigma_px = 1.0;  // Gaussian the refinement samples the images with
  double min_step_px = 0.01;        // a smaller step ends the iterations
  std::vector<std::string> validate() const;
};
struct ShiftRefinementStats {
  int pixels = 0;                 // subset pixels in the last step's normal equations
  int iterations = 0;             // steps taken
  double rms_residual_start = 0;  // their rms residual / mean sample at the first step
  double rms_residual = 0;        //   and at the last
  double max_step_px = 0;         // largest shift change of the last step
  bool applied = false;           // the set was resampled with the shifts
};

struct FibreEstimationConfig {
  FibreEstimatorKind kind = FibreEstimatorKind::kMotion;
  FibreModel model = FibreModel::kCone;
  ConeModel cone;                                     // σ, κ from calibrate_cone_model()
  std::vector<Eigen::Vector3d> led_positions_camera;  // nominal sensor model (sensor.toml)
  std::vector<double> led_gains;                      // flat-field gains; empty = all 1
  double black_level_dn = 0;                          // dark frame mean
  double vignetting_r2 = 0, vignetting_r4 = 0;        // V = 1 + v₁ ρ² + v₂ ρ⁴
  double emission_exponent = 1.0;                     // LED radiance ∝ cos^e off the axis
  double standoff_m = 0.15;                           // nominal working distance
  double min_modulation = 0.08;                       // below: resin, gap, stitching
  double max_residual = 0.03;                         // cone fit rms / mean y above: mixed
                                                      // samples (tow edges, gaps); cone only
  double min_mean_dn = 10;                            // a₀ below: too dark
  double saturation_dn = 4095;                        // any sample ≥ this: rejected
  // Radii in reference pixels; on a grid of step k (RegistrationConfig::grid_step_px) they
  // become (r + k / 2) / k set pixels (each set pixel already averages its k × k cell).
  int smoothing_radius_px = 1;                        // 0: per pixel
  // A wider neighbourhood where the camera noise needs it (cone model, Gauss–Newton solvers):
  // each pixel's average grows from smoothing_radius_px, one ring at a time up to
  // smoothing_max_radius_px, until the predicted 1σ of its averaged angle (sigma_rad below) is
  // at most smoothing_target_sigma_deg. The prediction is the fit's (JᵀJ)⁻¹ per pixel times its
  // samples' noise variance (shot noise, c / Ī for a pixel of mean Ī DN, c from the set's own
  // residuals against the χ² of the fit's degrees of freedom), propagated through the weighted
  // average; it counts the camera noise, not the model's bias. A wide specular lobe (weak
  // modulation) or a dark part widens the window; a sharp lobe keeps the base one. max ≤
  // smoothing_radius_px: a fixed window. The radius each pixel used is window_radius_px.
  int smoothing_max_radius_px = 2;
  double smoothing_target_sigma_deg = 0.25;
  // Neighbours whose fitted axis is more than this from the pixel's own are left out of its
  // average; 90 or more: every neighbour. Next to the boundary between a 0° and a 90° tow
  // (weave, twill) the two families cancel in e^{2jψ}, and what is left of an ungated average
  // amplifies the majority's error (6 pixels at ε and 3 at 90° + δ average to 2ε − δ). 30°: far
  // above the per-pixel noise (≈ 1° at σ = 0.3 rad) and the in-plane waviness, far below the
  // 60–90° between a fabric's families.
  double smoothing_gate_deg = 30;
  // The average weighs each pixel by modulation / (1 + (residual / r₀)²), r₀ the set's median
  // residual (docs/registration.md, "Shift refinement"); false: by the modulation alone.
  bool residual_weighting = true;
  ShiftRefinementConfig refinement;                   // RegistrationRefiner (cone model only)
  std::vector<std::string> validate() const;
};

struct SurfaceFilterConfig {
  double max_inclination_deg = 10;  // angle between optical axis and surface normal
  double min_distance_m = 0.12;     // along the ray from the reference camera
  double max_distance_m = 0.18;
};

struct FibreMeasurements {
  int width = 0, height = 0;
  std::vector<std::uint8_t> valid;        // passed estimation and filters
  // Seen but no single fibre axis: passed the view filters (inclination_rad and distance_m are
  // set) and the raw-sample checks, and the fit found no fibre (low modulation: resin, a gap;
  // high residual: tows crossing in the footprint). The fusion map keeps these as "no fibre"
  // voxels, which count as inspected surface in the coverage (docs/fusion-map.md).
  std::vector<std::uint8_t> no_fibre;
  std::vector<float> angle_rad;           // ψ in the tangent basis (tangent_basis()), [0, π)
  std::vector<Eigen::Vector3f> direction; // unit, part frame (axial), with the fitted tilt:
                                          //   cos θ (cos ψ t₁ + sin ψ t₂) + sin θ n
  std::vector<float> modulation;          // confidence
  std::vector<float> residual;            // cone fit: rms residual / mean sample (0 otherwise)
  std::vector<float> tilt_rad;            // cone fit: out-of-plane tilt θ̂ (crimp), smoothed
                                          //   like ψ (0 for the linear models)
  std::vector<float> inclination_rad;
  std::vector<float> distance_m;
  // Predicted 1σ of angle_rad from the camera noise (cone model, Gauss–Newton solvers; 0
  // otherwise), and the neighbourhood radius the average used (smoothing_max_radius_px), in
  // set pixels (RegisteredSet::step reference pixels each).
  std::vector<float> sigma_rad;
  std::vector<std::uint8_t> window_radius_px;
  // What removed the pixels that the registration had found valid.
  std::uint64_t registered = 0, accepted = 0;
  std::uint64_t rejected_dark = 0, rejected_saturated = 0, rejected_low_modulation = 0;
  std::uint64_t rejected_residual = 0, rejected_ill_conditioned = 0, rejected_inclination = 0, rejected_distance = 0;

  // Cone model, Gauss–Newton solver: pixels handed to the grid search (no positive amplitude).
  std::uint64_t grid_fallbacks = 0;
  // Sets that estimate_fibres() refused (EstimateStatus::kBadSet), over the life of `out`.
  std::uint64_t rejected_sets = 0;
  // Wall time of the last call: estimation (corrections, filters, per-pixel fits) and mapping
  // (neighbourhood averaging, 3D directions).
  struct Timing {
    double estimation_s = 0, mapping_s = 0;
  } timing;

  // Scratch reused between calls: no heap allocation once sized for an image.
  std::vector<std::uint8_t> scratch_ok;
  std::vector<std::int32_t> scratch_candidates;
  std::vector<float> scratch_c2, scratch_s2, scratch_cpsi, scratch_spsi, scratch_weight, scratch_residual,
      scratch_var, scratch_dn;

  // Starts a new set of w × h pixels: every per-pixel array zeroed (capacity kept), the per-set
  // counters cleared, `registered` set; rejected_sets and the scratch buffers are kept.
  void begin(int w, int h, std::uint64_t registered_pixels);
};

enum class EstimateStatus {
  kOk,
  kBadSet,  // inconsistent set (size, LED index outside the sensor model, sizes of its arrays,
            // non-finite pose): nothing estimated, all pixels invalid, counted in rejected_sets
};

// Throws std::invalid_argument for an invalid config (checked once per call; cheap). A bad set
// (real-time input) never throws: it is refused and counted (EstimateStatus). No heap allocation
// once `out` has been sized by a first call at the same image size.
EstimateStatus estimate_fibres(const RegisteredSet& set, const FibreEstimationConfig& estimation,
                               const SurfaceFilterConfig& filter, FibreMeasurements& out);

// The estimation of one set with its registration refined (replaces estimate_fibres() in the
// pipeline; `set` is the last reg.register_latest()): with cfg.refinement.iterations > 0 and the
// cone model, fits a subset of the pixels (one per cell at a hashed place, about
// refinement.target_pixels of those the inclination filter keeps), estimates the per-image shifts from their fits (steps on
// Registration::sample_subset()), resamples the set with them (Registration::resample_latest(),
// set.sample_shift_px), then estimate_fibres() on the whole set; otherwise estimate_fibres()
// alone. The shifts start from (and the prior is centred on) set.sample_shift_px. Never throws
// for a bad set; no heap allocation once sized.
class RegistrationRefiner {
 public:
  RegistrationRefiner();
  ~RegistrationRefiner();
  EstimateStatus estimate(Registration& reg, RegisteredSet& set, const FibreEstimationConfig& cfg,
                          const SurfaceFilterConfig& filter, FibreMeasurements& meas,
                          SampleLocations* where = nullptr, ShiftRefinementStats* stats = nullptr);

 private:
  void refine(Registration& reg, RegisteredSet& set, const FibreEstimationConfig& cfg,
              const SurfaceFilterConfig& filter, FibreMeasurements& meas, SampleLocations* where,
              ShiftRefinementStats& stats);
  std::vector<std::uint8_t> mask_;
  std::vector<std::int32_t> pixels_;
  // Per subset pixel: its index in pixels_, kf (N), g (N), P (N × N).
  std::vector<std::int32_t> term_k_;
  std::vector<float> term_kf_, term_g_, term_P_;
  std::vector<float> values_;
  std::vector<Eigen::Vector2f> grad_, shifts_, start_;
};

// Sensor calibrations, run on static sets (all N images at one pose) registered like any other.
// Flat field: a diffuse, isotropic target (resin-like, Lambertian) filling the view, plus the
// black level of a dark frame. Fits per-LED gains G_i (mean 1) and the vignetting v₁, v₂ from
// (I − black) = ρ G_i F_i (n·l_i) V(ρ²). Writes led_gains, vignetting_r2/r4 and
// black_level_dn into `config` (its led_positions_camera, emission_exponent and standoff_m must
// be set). Throws std::invalid_argument when the set has too few valid pixels.
void calibrate_flat_field(const RegisteredSet& diffuse, double black_level_dn,
                          FibreEstimationConfig& config);
// Coupon: static sets of a unidirectional coupon with straight fibres at the known in-plane
// angles coupon_psi_rad (tangent basis), after calibrate_flat_field(). Grid search of σ and κ
// minimising the cone model's residual over the central pixels. Returns the fitted model.
ConeModel calibrate_cone_model(std::span<const RegisteredSet* const> coupons,
                               std::span<const double> coupon_psi_rad,
                               const FibreEstimationConfig& config);

}  // namespace cfrp::mapping
