#include "sim/sim_config.h"

#include "config/document.h"
#include "config/pose_keys.h"
#include "config/table.h"

namespace cfrp::sim {
namespace {

using config::Range;
using config::Table;

void read_camera(const Table& t, SensorNominal& n) {
  auto& k = n.camera;
  t.get("width_px", k.width, Range::between(16, 16384));
  t.get("height_px", k.height, Range::between(16, 16384));
  t.get("fx_px", k.fx, Range::above(0));
  t.get("fy_px", k.fy, Range::above(0));
  t.get("cx_px", k.cx);
  t.get("cy_px", k.cy);
  std::array<double, 5> d{k.distortion.k1, k.distortion.k2, k.distortion.p1, k.distortion.p2,
                          k.distortion.k3};
  t.get("distortion", d, Range::between(-10, 10));
  k.distortion = {d[0], d[1], d[2], d[3], d[4]};
  t.get("bit_depth", n.bit_depth, Range::between(8, 16));
  t.get_frequency("fps_hz", n.fps_hz, Range::above(0));
  std::chrono::nanoseconds exposure = geometry::from_seconds(n.exposure_s);
  t.get_duration("exposure_ms", exposure, Range::above(0));
  n.exposure_s = geometry::to_seconds(exposure);
  t.get_length("standoff_mm", n.standoff_m, Range::above(0));
}

void read_leds(const Table& t, LedRingConfig& r) {
  t.get("count", r.count, Range::between(3, 64));
  t.get_length("radius_mm", r.radius_m, Range::above(0));
  t.get_length("ring_z_mm", r.ring_z_m);
  t.get("phase_deg", r.phase_deg);
  t.get("emission_exponent", r.emission_exponent, Range::at_least(0));
}

SimConfig read(const config::Document& doc, SimConfig c) {
  SensorNominal n = nominal_of(c.sensor);
  read_camera(doc.table("camera"), n);
  read_leds(doc.table("leds"), n.ring);
  set_nominal(c.sensor, n);
  SensorConfig& s = c.sensor;

  const Table truth = doc.table("truth");
  truth.get("led_gain_spread", s.led_gain_spread, Range::between(0, 0.5));
  truth.get_length("led_position_error_mm", s.led_position_error_m, Range::at_least(0));
  truth.get("lobe_sigma_rad", s.lobe_sigma_rad, Range::between(0.02, 1.0));
  truth.get("kd_over_ks", s.kd_over_ks, Range::at_least(0));
  truth.get("resin_albedo", s.resin_albedo, Range::at_least(0));
  truth.get("ambient_fraction", s.ambient_fraction, Range::between(0, 0.5));
  truth.get("full_well_e", s.full_well_e, Range::above(0));
  truth.get("read_noise_e", s.read_noise_e, Range::at_least(0));
  truth.get("peak_fraction", s.peak_fraction, Range::between(0.05, 1));
  truth.get("shadows", s.shadows);
  truth.get("seed", s.seed);

  const Table path = doc.table("path");
  path.get_enum("kind", c.path.kind,
                {{"coverage", PathKind::kCoverage}, {"rotate", PathKind::kRotate},
                 {"6dof", PathKind::kSixDof}});
  path.get_length("standoff_mm", c.path.standoff_m, Range::above(0));
  path.get("speed_mps", c.path.speed_mps, Range::between(0.001, 5));
  path.get("overlap", c.path.overlap, Range::between(0, 0.9));
  path.get_length("margin_mm", c.path.margin_m);
  path.get_length("blend_mm", c.path.blend_m, Range::between(0, 50));
  path.get("rotation_rate_deg_per_s", c.path.rotation_rate_deg_s);
  path.get("rotate_s", c.path.rotate_seconds, Range::above(0));
  path.get("side", c.path.side, Range::between(-1, 1));
  path.check(c.path.side != 0, "side", "must be +1 or -1");

  const Table cell = doc.table("cell");
  config::read_pose(cell.table("T_base_part"), c.cell.T_base_part);
  config::read_pose(cell.table("T_flange_camera"), c.cell.T_flange_camera);
  cell.get_frequency("robot_rate_hz", c.cell.robot_rate_hz, Range::between(10, 10000));
  double noise_m = c.cell.pose_noise_m;
  cell.get_length("pose_noise_mm", noise_m, Range::at_least(0));
  c.cell.pose_noise_m = noise_m;
  cell.get("pose_noise_deg", c.cell.pose_noise_deg, Range::at_least(0));
  std::chrono::nanoseconds off = geometry::from_seconds(c.cell.controller_offset_s);
  cell.get_duration("controller_offset_ms", off);
  c.cell.controller_offset_s = geometry::to_seconds(off);
  off = geometry::from_seconds(c.cell.camera_offset_s);
  cell.get_duration("camera_offset_ms", off);
  c.cell.camera_offset_s = geometry::to_seconds(off);

  for (const auto& problem : c.sensor.validate()) doc.root().report("", problem);
  doc.finish();
  return c;
}

}  // namespace

SimConfig load_sim_config(const std::filesystem::path& path, SimConfig config) {
  return read(config::Document::from_file(path), std::move(config));
}

SimConfig parse_sim_config(std::string_view toml, std::string name, SimConfig config) {
  return read(config::Document::from_string(toml, std::move(name)), std::move(config));
}

SensorNominal load_sensor_nominal(const std::filesystem::path& path) {
  const auto doc = config::Document::from_file(path);
  SensorNominal n;
  read_camera(doc.table("camera"), n);
  read_leds(doc.table("leds"), n.ring);
  doc.finish();
  geometry::PinholeCamera check(n.camera);  // throws for invalid intrinsics
  n.led_positions_camera = ring_led_positions(n.ring);
  return n;
}

}  // namespace cfrp::sim
