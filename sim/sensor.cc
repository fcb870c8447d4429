#include "sim/sensor.h"

#include <cmath>
#include <fstream>
#include <iomanip>
#include <random>
#include <sstream>
#include <stdexcept>

#include "geometry/pose.h"
#include "geometry/validation.h"

namespace cfrp::sim {

std::vector<std::string> SensorConfig::validate() const {
  std::vector<std::string> e;
  try {
    geometry::PinholeCamera cam(camera);
  } catch (const std::invalid_argument& ex) {
    e.push_back(ex.what());
  }
  if (ring.count < 3 || ring.count > 64) e.push_back("leds.count must be in [3, 64]");
  if (!(ring.radius_m > 0)) e.push_back("leds.radius_mm must be > 0");
  if (!(ring.emission_exponent >= 0)) e.push_back("leds.emission_exponent must be >= 0");
  if (bit_depth < 8 || bit_depth > 16) e.push_back("bit_depth must be in [8, 16]");
  if (!(fps_hz > 0)) e.push_back("fps_hz must be > 0");
  if (!(exposure_s > 0) || exposure_s * fps_hz > 1.0) {
    e.push_back("exposure_ms must be > 0 and no longer than one frame period");
  }
  if (!(standoff_m > 0)) e.push_back("standoff_mm must be > 0");
  if (!(led_gain_spread >= 0 && led_gain_spread < 0.5)) e.push_back("led_gain_spread must be in [0, 0.5)");
  if (!(led_position_error_m >= 0)) e.push_back("led_position_error_mm must be >= 0");
  if (!(lobe_sigma_rad > 0.01 && lobe_sigma_rad < 1.5)) e.push_back("lobe_sigma_rad must be in (0.01, 1.5)");
  if (!(kd_over_ks >= 0)) e.push_back("kd_over_ks must be >= 0");
  if (!(resin_albedo >= 0)) e.push_back("resin_albedo must be >= 0");
  if (!(ambient_fraction >= 0 && ambient_fraction < 1)) e.push_back("ambient_fraction must be in [0, 1)");
  if (!(full_well_e > 0)) e.push_back("full_well_e must be > 0");
  if (!(read_noise_e >= 0)) e.push_back("read_noise_e must be >= 0");
  if (!(peak_fraction > 0 && peak_fraction <= 1)) e.push_back("peak_fraction must be in (0, 1]");
  return e;
}

std::vector<Eigen::Vector3d> ring_led_positions(const LedRingConfig& ring) {
  std::vector<Eigen::Vector3d> p(static_cast<std::size_t>(ring.count));
  for (int i = 0; i < ring.count; ++i) {
    const double phi = geometry::deg_to_rad(ring.phase_deg) + 2.0 * geometry::kPi * i / ring.count;
    p[static_cast<std::size_t>(i)] =
        Eigen::Vector3d(ring.radius_m * std::cos(phi), ring.radius_m * std::sin(phi), ring.ring_z_m);
  }
  return p;
}

SensorNominal nominal_of(const SensorConfig& c) {
  SensorNominal n;
  n.camera = c.camera;
  n.ring = c.ring;
  n.led_positions_camera = ring_led_positions(c.ring);
  n.bit_depth = c.bit_depth;
  n.fps_hz = c.fps_hz;
  n.exposure_s = c.exposure_s;
  n.standoff_m = c.standoff_m;
  return n;
}

void set_nominal(SensorConfig& c, const SensorNominal& n) {
  c.camera = n.camera;
  c.ring = n.ring;
  c.bit_depth = n.bit_depth;
  c.fps_hz = n.fps_hz;
  c.exposure_s = n.exposure_s;
  c.standoff_m = n.standoff_m;
}

Sensor make_sensor(const SensorConfig& c) {
  geometry::throw_if_invalid(c.validate(), "sensor configuration");
  Sensor s;
  s.nominal = nominal_of(c);

  std::mt19937_64 rng(c.seed * 0x9E3779B97F4A7C15ull + 17);
  std::uniform_real_distribution<double> gain(-c.led_gain_spread, c.led_gain_spread);
  std::normal_distribution<double> pos(0.0, c.led_position_error_m / std::sqrt(3.0));
  SensorTruth& t = s.truth;
  for (const auto& p : s.nominal.led_positions_camera) {
    t.led_positions_camera.push_back(p + Eigen::Vector3d(pos(rng), pos(rng), pos(rng)));
    t.led_gains.push_back(1.0 + gain(rng));
  }
  t.lobe_sigma_rad = c.lobe_sigma_rad;
  t.kd_over_ks = c.kd_over_ks;
  t.resin_albedo = c.resin_albedo;
  t.ambient_fraction = c.ambient_fraction;
  t.full_well_e = c.full_well_e;
  t.read_noise_e = c.read_noise_e;
  t.peak_fraction = c.peak_fraction;
  t.shadows = c.shadows;
  t.noise_seed = rng();
  return s;
}

void write_sensor_nominal(const SensorNominal& n, const std::filesystem::path& path) {
  std::ofstream out(path);
  if (!out) throw std::runtime_error("cannot write " + path.string());
  out << std::setprecision(17);
  const auto& k = n.camera;
  out << "# Nominal sensor model (datasheet values): camera intrinsics and LED ring geometry.\n"
      << "# Frames: camera +Z along the optical axis, +X right, +Y down. Units in the key names.\n"
      << "[camera]\n"
      << "width_px = " << k.width << "\nheight_px = " << k.height << "\n"
      << "fx_px = " << k.fx << "\nfy_px = " << k.fy << "\ncx_px = " << k.cx << "\ncy_px = " << k.cy
      << "\n"
      << "distortion = [" << k.distortion.k1 << ", " << k.distortion.k2 << ", " << k.distortion.p1
      << ", " << k.distortion.p2 << ", " << k.distortion.k3 << "]  # k1 k2 p1 p2 k3 (OpenCV)\n"
      << "bit_depth = " << n.bit_depth << "\nfps_hz = " << n.fps_hz
      << "\nexposure_ms = " << n.exposure_s * 1e3 << "\nstandoff_mm = " << n.standoff_m * 1e3
      << "\n\n"
      << "[leds]\n"
      << "count = " << n.ring.count << "\nradius_mm = " << n.ring.radius_m * 1e3
      << "\nring_z_mm = " << n.ring.ring_z_m * 1e3 << "\nphase_deg = " << n.ring.phase_deg
      << "\nemission_exponent = " << n.ring.emission_exponent << "\n";
  if (!out) throw std::runtime_error("error writing " + path.string());
}

}  // namespace cfrp::sim
