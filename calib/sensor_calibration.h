// Sensor calibration of the fibre sensor: what a technician measures once per sensor, stored in
// a file the estimator loads (format: docs/calibration.md).
//
//   black level      dark frame (camera looking away from any target), mean DN
//   LED gains        flat field: a diffuse, isotropic plate lit by each LED → gains G_i (mean 1)
//   vignetting       and the lens fall-off V = 1 + v₁ ρ² + v₂ ρ⁴ (mapping::calibrate_flat_field)
//   cone σ, κ        unidirectional coupon with straight fibres at six known angles
//                    (mapping::calibrate_cone_model)
//   angle LUT        the same coupon at more known angles, phases spread over one alias period
//                    (2π/N) and over the half turn: the estimator's mean reported angle
//                    (relative to the sensor) vs the known one gives the bias table over the
//                    period π (mapping/angle_lut.h), applied after estimate_fibres()
//
// calibrate_in_simulator() runs that procedure in the simulator: it renders the targets with
// the simulated sensor (the world) and measures them with the nominal sensor model, the reported
// poses and the images only — never the sensor's hidden truth (MODELS.md F, "the wall").
//
// Value types; functions are thread-compatible.
#pragma once

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "geometry/camera.h"
#include "mapping/angle_lut.h"
#include "mapping/fibre_mapping.h"
#include "sim/sensor.h"

namespace cfrp::calib {

struct SensorCalibration {
  int leds = 0;                 // LED count of the sensor it was measured on
  double black_level_dn = 0;
  std::vector<double> led_gains;  // one per LED, mean 1
  double vignetting_r2 = 0, vignetting_r4 = 0;
  double lobe_sigma_rad = 0.2, diffuse_ratio = 0.2;
  mapping::AngleLut angle_lut;  // empty: no LUT
  std::string lut_model;        // estimator model the LUT was measured with ("cone", …)
  int lut_smoothing_radius_px = 0;
  // Provenance (informational): the known coupon angles and the estimator's mean angles.
  std::vector<double> coupon_angles_deg, lut_coupon_angles_deg, lut_estimates_deg;

  std::vector<std::string> validate() const;
};

struct CalibrationProcedure {
  std::vector<double> cone_coupon_angles_deg = {7, 37, 67, 97, 127, 157};
  int lut_coupons = 12;  // 0: no LUT
  int lut_bins = 24;
  double lut_period_rad = 0;  // 0: π (every axial bias); 2π/N keeps only the LED-ring alias
};

// Runs the procedure. `estimator` supplies the nominal sensor model (LED positions, emission
// exponent, stand-off, saturation) and the estimator settings the LUT is measured with (model,
// smoothing radius, thresholds); `filter` the surface filters. Throws std::runtime_error when a
// calibration frame or set is rejected.
SensorCalibration calibrate_in_simulator(const sim::Sensor& sensor,
                                         const geometry::PinholeCamera& camera,
                                         const mapping::FibreEstimationConfig& estimator,
                                         const mapping::SurfaceFilterConfig& filter,
                                         const CalibrationProcedure& procedure = {});

// Copies black level, gains, vignetting, σ and κ into `config` (other fields, e.g. the cone's
// max_tilt_rad, stay). Throws std::invalid_argument when the LED count differs from the
// config's sensor model.
void apply_calibration(const SensorCalibration& calibration, mapping::FibreEstimationConfig& config);

// The simulator's hidden truth in place of the calibrations (black level, gains, vignetting, σ,
// κ; no angle LUT). config.saturation_dn must be set first: the black level is a fraction of it.
// For diagnostics (`eval fibre --calibration oracle`), speed benchmarks and tests only, never for
// a measurement (MODELS.md, the wall between the world and the measurement).
void apply_sensor_truth(const sim::Sensor& sensor, mapping::FibreEstimationConfig& config);

// Name of an estimator model in the file ("cone", "half-vector", "harmonic").
std::string model_name(mapping::FibreModel model);

// TOML file (docs/calibration.md). Loading is strict: unknown or misspelt keys, missing required
// keys, wrong types, values out of range and inconsistent sizes are all reported at once as a
// config::ConfigError naming the file, line and key.
void save_sensor_calibration(const SensorCalibration& calibration, const std::filesystem::path& path);
SensorCalibration load_sensor_calibration(const std::filesystem::path& path);
SensorCalibration parse_sensor_calibration(std::string_view toml, std::string name = "<string>");

}  // namespace cfrp::calib
