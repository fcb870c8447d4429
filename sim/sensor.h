// The simulated fibre sensor: a camera with a ring of N LEDs around the lens, and the image
// formation model of MODELS.md A.
//
// Two views of the same sensor exist, on either side of the wall between world and measurement:
//   * SensorNominal — what a datasheet and the technician's calibrations give: intrinsics, the
//     nominal LED positions. The measuring code sees only this (written as sensor.toml).
//   * SensorTruth — the hidden world: true LED positions and gains, lobe width, noise levels,
//     reflectance constants. Only the simulator and evaluation code read it (truth.json).
//
// Frames: LED positions in the camera frame (m), +Z along the optical axis. LED i of a ring sits
// at azimuth φ_i = 2π i / N from camera +X towards +Y, at the ring radius, in the plane Z =
// ring_z_m. Units: SI; intensities in electrons before quantisation, DN after.
//
// Thread-compatible value types.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "geometry/camera.h"

namespace cfrp::sim {

struct LedRingConfig {
  int count = 8;                 // N LEDs, lit one per frame in index order
  double radius_m = 0.0866;      // ring radius: zenith γ ≈ 30° seen from 0.15 m
  double ring_z_m = 0.0;         // ring plane along the optical axis
  double phase_deg = 0.0;        // azimuth of LED 0 from camera +X
  double emission_exponent = 1;  // LED radiance ∝ cos^e of the angle to the optical axis
};

struct SensorNominal {
  geometry::CameraIntrinsics camera;
  LedRingConfig ring;
  std::vector<Eigen::Vector3d> led_positions_camera;  // derived from ring (nominal)
  int bit_depth = 12;
  double fps_hz = 125;
  double exposure_s = 0.001;
  double standoff_m = 0.15;  // design working distance
};

struct SensorTruth {
  std::vector<Eigen::Vector3d> led_positions_camera;  // true (nominal + mounting error)
  std::vector<double> led_gains;                      // true relative gains (≈ 1 ± spread)
  double lobe_sigma_rad = 0.2;      // specular cone width σ
  double kd_over_ks = 0.2;          // Kajiya–Kay diffuse relative to specular
  double resin_albedo = 0.25;       // ρ_m of isotropic resin (relative to k_s = 1)
  double ambient_fraction = 0.02;   // b, fraction of full scale
  double full_well_e = 10000;       // electrons
  double read_noise_e = 10;         // electrons rms
  double peak_fraction = 0.75;      // brightest specular pixel at this fraction of full scale
  double vignetting_exponent = 4;   // cos^k of the ray angle off the optical axis
  bool shadows = true;              // LED light blocked by the part itself
  std::uint64_t noise_seed = 1;     // camera noise stream (per frame and row)
};

// What a cell integrator sets in the simulator's config file (sim.toml) or on the command line.
struct SensorConfig {
  geometry::CameraIntrinsics camera{800, 400, 1000.0, 1000.0, 399.5, 199.5,
                                    {-0.08, 0.01, 0.0005, -0.0003, 0.0}};
  LedRingConfig ring;
  int bit_depth = 12;
  double fps_hz = 125;
  double exposure_s = 0.001;
  double standoff_m = 0.15;
  // Hidden-truth knobs.
  double led_gain_spread = 0.05;        // uniform ± spread of true gains
  double led_position_error_m = 0.0005; // rms mounting error of each LED
  double lobe_sigma_rad = 0.2;
  double kd_over_ks = 0.2;
  double resin_albedo = 0.25;
  double ambient_fraction = 0.02;
  double full_well_e = 10000;
  double read_noise_e = 10;
  double peak_fraction = 0.75;
  bool shadows = true;
  std::uint64_t seed = 1;

  // Every violation at once, one per line; empty when valid.
  std::vector<std::string> validate() const;
};

struct Sensor {
  SensorNominal nominal;
  SensorTruth truth;
};

// Draws the true sensor from the config (fixed seed). Throws std::invalid_argument listing every
// violation of SensorConfig::validate().
Sensor make_sensor(const SensorConfig& config);

// The nominal part of a config (LED positions derived from the ring), and the reverse: copies a
// nominal model (e.g. a loaded sensor.toml) into a config, leaving its hidden-truth knobs.
SensorNominal nominal_of(const SensorConfig& config);
void set_nominal(SensorConfig& config, const SensorNominal& nominal);

// Nominal LED positions of a ring in the camera frame.
std::vector<Eigen::Vector3d> ring_led_positions(const LedRingConfig& ring);

// sensor.toml: the nominal model the measuring side loads. Documented in docs/recording.md.
void write_sensor_nominal(const SensorNominal& nominal, const std::filesystem::path& path);
SensorNominal load_sensor_nominal(const std::filesystem::path& path);

}  // namespace cfrp::sim
