// What the mapping tests that render their own sets share: the 400×200 px sensor they render
// with, and the estimator configured with the simulator's sensor values in place of the
// calibrations (as the register bench: these tests are about registration and estimation, not
// the calibration).
#pragma once

#include <cmath>

#include "calib/sensor_calibration.h"
#include "mapping/fibre_mapping.h"
#include "sim/sensor.h"

namespace cfrp::mapping::testing {

inline sim::SensorConfig small_sensor_config(double lobe_sigma_rad = sim::SensorConfig{}.lobe_sigma_rad) {
  sim::SensorConfig sc;
  sc.camera.width = 400, sc.camera.height = 200;
  sc.camera.fx = sc.camera.fy = 500;
  sc.camera.cx = 199.5, sc.camera.cy = 99.5;
  sc.lobe_sigma_rad = lobe_sigma_rad;
  return sc;
}

// Estimation from the sensor's nominal model and hidden truth; the distance filter ±30 mm about
// its stand-off.
inline void configure_from_sensor_truth(const sim::Sensor& sensor, FibreEstimationConfig& ec,
                                        SurfaceFilterConfig& fc) {
  ec.led_positions_camera = sensor.nominal.led_positions_camera;
  ec.saturation_dn = std::pow(2.0, sensor.nominal.bit_depth) - 1;
  ec.emission_exponent = sensor.nominal.ring.emission_exponent;
  ec.standoff_m = sensor.nominal.standoff_m;
  calib::apply_sensor_truth(sensor, ec);
  fc.min_distance_m = sensor.nominal.standoff_m - 0.03;
  fc.max_distance_m = sensor.nominal.standoff_m + 0.03;
}

}  // namespace cfrp::mapping::testing
