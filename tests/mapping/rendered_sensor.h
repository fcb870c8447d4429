// What the mapping tests that render their own sets share: the 400×200 px sensor they render
// with, the frames they render, and the estimator configured with the simulator's sensor values
// in place of the calibrations (as the register bench: these tests are about registration and
// estimation, not the calibration).
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "calib/sensor_calibration.h"
#include "geometry/mesh.h"
#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"
#include "sim/fibre_field.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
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

// `count` consecutive frames at the sensor's frame rate from 45 % along the coverage path (over
// the part), frame j lit by LED j mod n, with camera noise; the poses are the true ones.
inline std::vector<PosedImage> render_frames(const geometry::TriangleMesh& mesh,
                                             const sim::FibreField& field,
                                             const sim::Sensor& sensor, int count) {
  sim::ScanPathConfig pc;
  pc.standoff_m = sensor.nominal.standoff_m;
  const sim::Trajectory path = sim::plan_path(mesh, sensor.nominal.camera, pc);
  const sim::RayCaster caster(mesh);
  const sim::Renderer renderer(caster, field, sensor);
  const int n = sensor.nominal.ring.count;
  const double t0 = 0.45 * geometry::to_seconds(path.duration());
  std::vector<PosedImage> frames;
  for (int j = 0; j < count; ++j) {
    const geometry::Pose3 T = path.at(geometry::from_seconds(t0 + j / sensor.nominal.fps_hz));
    cv::Mat image;
    renderer.render(T, j % n, static_cast<std::uint64_t>(j), sim::RenderOptions{true, 2, false},
                    image, nullptr);
    frames.push_back({image, T, j % n, static_cast<std::uint64_t>(j)});
  }
  return frames;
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
