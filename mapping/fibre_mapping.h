// From a registered set to fibre measurements on the mesh: per-pixel fibre estimation
// (fibre_estimator.h) with the light geometry of every image at its own pose, then the surface
// mapper that lifts the angle to a 3D tangent direction and filters by view inclination and
// distance (DESIGN.md §1).
//
// Estimators:
//   kMotion  the half-vector model (fibre_estimator.h, fit_half_vector_model) with the light and
//            view directions of each LED at the pose of the image it lit (the default; the
//            sensor may move and turn within a set)
//   kStatic  the same fit with every image's light geometry taken at the reference pose (the
//            static-sensor assumption, as a baseline)
// Intensities are divided by the flat-field gain of their LED (sensor calibration) and by the
// LED's geometric fall-off at the point, (r₀/r)² (cos ε / cos ε₀)^e, from the nominal sensor
// model (r₀, ε₀: the LED seen from the on-axis point at the stand-off) first.
// Harmonic coefficients may be averaged over a (2r+1)² neighbourhood of valid pixels before the
// angle is taken (complex sums, not angles: MODELS.md B).
//
// Units: metres, radians. Threading: thread-compatible; no allocation once buffers are sized.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "mapping/registration.h"

namespace cfrp::mapping {

enum class FibreEstimatorKind { kMotion, kStatic };
// kHalfVector: fit_half_vector_model; kHarmonic: fit_harmonics on the half-vector azimuths only.
enum class FibreModel { kHalfVector, kHarmonic };

struct FibreEstimationConfig {
  FibreEstimatorKind kind = FibreEstimatorKind::kMotion;
  FibreModel model = FibreModel::kHalfVector;
  std::vector<Eigen::Vector3d> led_positions_camera;  // nominal sensor model (sensor.toml)
  std::vector<double> led_gains;                      // flat-field gains; empty = all 1
  double emission_exponent = 1.0;                     // LED radiance ∝ cos^e off the axis
  double standoff_m = 0.15;                           // nominal working distance
  double min_modulation = 0.08;                       // |a₂|/a₀ below: resin, gap, stitching
  double min_mean_dn = 10;                            // a₀ below: too dark
  double saturation_dn = 4095;                        // any sample ≥ this: rejected
  int smoothing_radius_px = 1;                        // 0: per pixel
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
  std::vector<float> angle_rad;           // ψ in the tangent basis (tangent_basis()), [0, π)
  std::vector<Eigen::Vector3f> direction; // unit, part frame (axial)
  std::vector<float> modulation;          // confidence
  std::vector<float> inclination_rad;
  std::vector<float> distance_m;
  // What removed the pixels that the registration had found valid.
  std::uint64_t registered = 0, accepted = 0;
  std::uint64_t rejected_dark = 0, rejected_saturated = 0, rejected_low_modulation = 0;
  std::uint64_t rejected_ill_conditioned = 0, rejected_inclination = 0, rejected_distance = 0;

  // Scratch reused between calls (per-pixel harmonic coefficients before averaging).
  std::vector<Eigen::Matrix<float, 8, 1>> scratch_coefficients;
  std::vector<std::uint8_t> scratch_fit_ok;
};

// Throws std::invalid_argument for an invalid config (checked once per call; cheap).
void estimate_fibres(const RegisteredSet& set, const FibreEstimationConfig& estimation,
                     const SurfaceFilterConfig& filter, FibreMeasurements& out);

}  // namespace cfrp::mapping
