#include "calib/sensor_calibration.h"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <numbers>
#include <stdexcept>

#include "calib/internal/file_header.h"
#include "config/document.h"
#include "geometry/validation.h"
#include "mapping/registration.h"
#include "sim/fibre_field.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"

namespace cfrp::calib {
namespace {

using geometry::Pose3;
constexpr double kPi = std::numbers::pi;
constexpr const char* kFormat = "cfrp-sensor-calibration";

// A resin-only (isotropic, Lambertian) target: the flat-field plate.
struct Resin final : sim::FibreField {
  sim::FibreSample sample(const Eigen::Vector3d&, const Eigen::Vector3d&, int) const override {
    sim::FibreSample s;
    s.coverage = 0;
    return s;
  }
};

std::unique_ptr<sim::FibreField> coupon(double angle_deg) {
  sim::FibreFieldConfig c;
  c.type = sim::FibreFieldType::kUnidirectional;
  c.angle_deg = angle_deg;
  c.waviness_std_deg = 0;
  c.gap_width_mm = 0;
  return sim::make_fibre_field(c);
}

// Axial mean of the accepted angles relative to the sensor (mean of e^{2j(ψ − δ)}, δ:
// mapping::sensor_angle_offset), in [0, π).
double axial_mean(const mapping::RegisteredSet& set, const mapping::FibreMeasurements& m) {
  double c = 0, s = 0;
  for (std::size_t p = 0; p < m.valid.size(); ++p) {
    if (!m.valid[p]) continue;
    const double a = m.angle_rad[p] - mapping::sensor_angle_offset(set, p);
    c += std::cos(2.0 * a);
    s += std::sin(2.0 * a);
  }
  if (c == 0 && s == 0) throw std::runtime_error("calibration: no accepted pixel on a coupon");
  double a = 0.5 * std::atan2(s, c);
  return a < 0 ? a + kPi : a;
}

std::string fmt(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  std::string s(buf);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";  // a TOML float
  return s;
}

std::string fmt(const std::vector<double>& v) {
  std::string s = "[";
  for (std::size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + fmt(v[i]);
  return s + "]";
}

}  // namespace

std::vector<std::string> SensorCalibration::validate() const {
  std::vector<std::string> e;
  if (leds < 5 || leds > 32) e.push_back("leds must be in [5, 32]");
  if (static_cast<int>(led_gains.size()) != leds) e.push_back("led_gains must have one entry per LED");
  for (double g : led_gains) {
    if (!(g > 0.2 && g < 5)) {
      e.push_back("led_gains must be in (0.2, 5)");
      break;
    }
  }
  if (!std::isfinite(black_level_dn) || black_level_dn < 0) e.push_back("black_level_dn must be >= 0");
  if (!std::isfinite(vignetting_r2) || !std::isfinite(vignetting_r4)) {
    e.push_back("vignetting coefficients must be finite");
  }
  if (!(lobe_sigma_rad > 0.01 && lobe_sigma_rad < 1.5)) e.push_back("lobe_sigma_rad must be in (0.01, 1.5)");
  if (!(diffuse_ratio >= 0 && diffuse_ratio < 10)) e.push_back("diffuse_ratio must be in [0, 10)");
  for (const std::string& p : angle_lut.validate()) e.push_back(p);
  if (!angle_lut.empty() && lut_model != "cone" && lut_model != "half-vector" && lut_model != "harmonic") {
    e.push_back("angle LUT model must be cone, half-vector or harmonic");
  }
  return e;
}

std::string model_name(mapping::FibreModel model) {
  switch (model) {
    case mapping::FibreModel::kCone: return "cone";
    case mapping::FibreModel::kHalfVector: return "half-vector";
    case mapping::FibreModel::kHarmonic: return "harmonic";
  }
  return "?";
}

void apply_sensor_truth(const sim::Sensor& sensor, mapping::FibreEstimationConfig& config) {
  const sim::SensorTruth& t = sensor.truth;
  config.led_gains = t.led_gains;
  config.black_level_dn = t.ambient_fraction * config.saturation_dn;
  config.cone.lobe_sigma_rad = t.lobe_sigma_rad;
  config.cone.diffuse_ratio = t.kd_over_ks;
  // cos^k of the ray angle = (1 + ρ²)^(−k/2) to second order in ρ².
  const double k = t.vignetting_exponent / 2;
  config.vignetting_r2 = -k;
  config.vignetting_r4 = k * (k + 1) / 2;
}

void apply_calibration(const SensorCalibration& cal, mapping::FibreEstimationConfig& cfg) {
  if (cal.leds != static_cast<int>(cfg.led_positions_camera.size())) {
    throw std::invalid_argument("the calibration is for a sensor with " + std::to_string(cal.leds) +
                                " LEDs, the sensor model has " +
                                std::to_string(cfg.led_positions_camera.size()));
  }
  cfg.black_level_dn = cal.black_level_dn;
  cfg.led_gains = cal.led_gains;
  cfg.vignetting_r2 = cal.vignetting_r2;
  cfg.vignetting_r4 = cal.vignetting_r4;
  cfg.cone.lobe_sigma_rad = cal.lobe_sigma_rad;
  cfg.cone.diffuse_ratio = cal.diffuse_ratio;
}

SensorCalibration calibrate_in_simulator(const sim::Sensor& sensor,
                                         const geometry::PinholeCamera& camera,
                                         const mapping::FibreEstimationConfig& estimator,
                                         const mapping::SurfaceFilterConfig& filter,
                                         const CalibrationProcedure& proc) {
  const geometry::TriangleMesh plate(
      {{-0.3f, -0.3f, 0.0f}, {0.3f, -0.3f, 0.0f}, {0.3f, 0.3f, 0.0f}, {-0.3f, 0.3f, 0.0f}},
      {{0, 1, 2}, {0, 2, 3}});
  const sim::RayCaster caster(plate);
  const Resin resin;
  const int n = sensor.nominal.ring.count;
  std::uint64_t frame_id = 1u << 30;  // noise streams apart from the evaluation's frames
  cv::Mat image;
  const sim::RenderOptions render{true, 2, false};
  // Dark frame: the camera looks away from the target.
  const sim::Renderer dark_renderer(caster, resin, sensor);
  dark_renderer.render(geometry::look_at({0, 0, 0.5}, {0, 0, 1}, Eigen::Vector3d::UnitX()), 0,
                       frame_id++, render, image, nullptr);
  const double black = cv::mean(image)[0];
  mapping::RegistrationConfig rc;
  rc.set_size = n;
  mapping::Registration reg(plate, camera, rc);
  const Pose3 T =
      geometry::look_at({0, 0, sensor.nominal.standoff_m}, {0, 0, 0}, Eigen::Vector3d::UnitX());
  const auto capture = [&](const sim::FibreField& field, mapping::RegisteredSet& set) {
    const sim::Renderer renderer(caster, field, sensor);
    for (int i = 0; i < n; ++i, ++frame_id) {
      renderer.render(T, i, frame_id, render, image, nullptr);
      if (reg.add_frame({image, T, i, frame_id}) != mapping::SetStatus::kOk) {
        throw std::runtime_error("calibration frame rejected");
      }
    }
    if (reg.register_latest(set) != mapping::SetStatus::kOk) {
      throw std::runtime_error("calibration set rejected");
    }
  };

  mapping::FibreEstimationConfig ec = estimator;
  mapping::RegisteredSet set;
  capture(resin, set);
  mapping::calibrate_flat_field(set, black, ec);

  const std::size_t nc = proc.cone_coupon_angles_deg.size();
  std::vector<mapping::RegisteredSet> coupons(nc);
  std::vector<const mapping::RegisteredSet*> ptrs;
  std::vector<double> angles;
  for (std::size_t k = 0; k < nc; ++k) {
    capture(*coupon(proc.cone_coupon_angles_deg[k]), coupons[k]);
    ptrs.push_back(&coupons[k]);
    angles.push_back(geometry::deg_to_rad(proc.cone_coupon_angles_deg[k]));
  }
  ec.cone = mapping::calibrate_cone_model(ptrs, angles, ec);

  SensorCalibration cal;
  cal.leds = n;
  cal.black_level_dn = ec.black_level_dn;
  cal.led_gains = ec.led_gains;
  cal.vignetting_r2 = ec.vignetting_r2;
  cal.vignetting_r4 = ec.vignetting_r4;
  cal.lobe_sigma_rad = ec.cone.lobe_sigma_rad;
  cal.diffuse_ratio = ec.cone.diffuse_ratio;
  cal.coupon_angles_deg = proc.cone_coupon_angles_deg;
  if (proc.lut_coupons <= 0) return cal;

  // Angle LUT: the calibrated estimator on coupons whose phases cover one alias period 2π/N,
  // spread over the half turn; the table spans the full period π (angle_lut.h).
  const double alias = n % 2 == 0 ? 2 * kPi / n : kPi;
  const int quadrants = static_cast<int>(std::lround(kPi / alias));
  const double period = proc.lut_period_rad > 0 ? proc.lut_period_rad : kPi;
  mapping::FibreMeasurements meas;
  std::vector<double> truth, est;
  const auto measure = [&](const mapping::RegisteredSet& s, double angle_deg) {
    mapping::estimate_fibres(s, ec, filter, meas);
    truth.push_back(geometry::deg_to_rad(angle_deg));
    est.push_back(axial_mean(s, meas));
    cal.lut_coupon_angles_deg.push_back(angle_deg);
    cal.lut_estimates_deg.push_back(geometry::rad_to_deg(est.back()));
  };
  for (std::size_t k = 0; k < nc; ++k) measure(coupons[k], proc.cone_coupon_angles_deg[k]);
  coupons.clear();
  for (int k = 0; k < proc.lut_coupons; ++k) {
    const double phase = alias * (k + 0.5) / proc.lut_coupons;
    const double angle_deg = geometry::rad_to_deg(phase + alias * (k % quadrants));
    capture(*coupon(angle_deg), set);
    measure(set, angle_deg);
  }
  cal.angle_lut = mapping::build_angle_lut(truth, est, period, proc.lut_bins);
  cal.lut_model = model_name(ec.model);
  cal.lut_smoothing_radius_px = ec.smoothing_radius_px;
  return cal;
}

void save_sensor_calibration(const SensorCalibration& c, const std::filesystem::path& path) {
  geometry::throw_if_invalid(c.validate(), "sensor calibration");
  std::ofstream out(path);
  out << "# cfrp-inspect sensor calibration (docs/calibration.md)\n";
  internal::write_file_header(out, kFormat, 1);
  out << "leds = " << c.leds << "\n\n"
      << "[flat_field]\n"
      << "black_level_dn = " << fmt(c.black_level_dn) << "\n"
      << "led_gains = " << fmt(c.led_gains) << "\n"
      << "vignetting_r2 = " << fmt(c.vignetting_r2) << "\n"
      << "vignetting_r4 = " << fmt(c.vignetting_r4) << "\n\n"
      << "[cone]\n"
      << "lobe_sigma_rad = " << fmt(c.lobe_sigma_rad) << "\n"
      << "diffuse_ratio = " << fmt(c.diffuse_ratio) << "\n";
  if (!c.angle_lut.empty()) {
    out << "\n[angle_lut]\n"
        << "model = \"" << c.lut_model << "\"\n"
        << "smoothing_radius_px = " << c.lut_smoothing_radius_px << "\n"
        << "period_rad = " << fmt(c.angle_lut.period_rad) << "\n"
        << "bias_rad = " << fmt(c.angle_lut.bias_rad) << "\n";
  }
  out << "\n[procedure]\n"
      << "coupon_angles_deg = " << fmt(c.coupon_angles_deg) << "\n"
      << "lut_coupon_angles_deg = " << fmt(c.lut_coupon_angles_deg) << "\n"
      << "lut_estimates_deg = " << fmt(c.lut_estimates_deg) << "\n";
  out.flush();
  if (!out) throw std::runtime_error("cannot write " + path.string());
}

namespace {

SensorCalibration read(const config::Document& doc) {
  const config::Table root = doc.root();
  SensorCalibration c;
  internal::read_file_header(root, kFormat, 1);
  if (root.require("leds")) root.get("leds", c.leds, config::Range::between(5, 32));
  const config::Table ff = root.table("flat_field");
  if (root.require("flat_field")) {
    for (const char* k : {"black_level_dn", "led_gains", "vignetting_r2", "vignetting_r4"}) ff.require(k);
    ff.get("black_level_dn", c.black_level_dn, config::Range::at_least(0));
    ff.get("led_gains", c.led_gains, config::Range{0.2, 5, true, true});
    ff.check(ff.has("led_gains") && static_cast<int>(c.led_gains.size()) == c.leds, "led_gains",
             "must have one entry per LED (leds = " + std::to_string(c.leds) + ")");
    ff.get("vignetting_r2", c.vignetting_r2, config::Range::between(-20, 20));
    ff.get("vignetting_r4", c.vignetting_r4, config::Range::between(-20, 20));
  }
  const config::Table cone = root.table("cone");
  if (root.require("cone")) {
    cone.require("lobe_sigma_rad");
    cone.require("diffuse_ratio");
    cone.get("lobe_sigma_rad", c.lobe_sigma_rad, config::Range{0.01, 1.5, true, true});
    cone.get("diffuse_ratio", c.diffuse_ratio, config::Range{0, 10, false, true});
  }
  if (root.has("angle_lut")) {
    const config::Table lut = root.table("angle_lut");
    for (const char* k : {"model", "period_rad", "bias_rad"}) lut.require(k);
    if (lut.has("model")) {
      mapping::FibreModel m{};
      lut.get_enum("model", m, {{"cone", mapping::FibreModel::kCone},
                                {"half-vector", mapping::FibreModel::kHalfVector},
                                {"harmonic", mapping::FibreModel::kHarmonic}});
      c.lut_model = model_name(m);
    }
    lut.get("smoothing_radius_px", c.lut_smoothing_radius_px, config::Range::between(0, 8));
    lut.get("period_rad", c.angle_lut.period_rad, config::Range{0, kPi + 1e-9, true, false});
    lut.get("bias_rad", c.angle_lut.bias_rad, config::Range::between(-0.5, 0.5));
    for (const std::string& p : c.angle_lut.validate()) lut.report("bias_rad", p);
  }
  const config::Table proc = root.table("procedure");
  proc.get("coupon_angles_deg", c.coupon_angles_deg);
  proc.get("lut_coupon_angles_deg", c.lut_coupon_angles_deg);
  proc.get("lut_estimates_deg", c.lut_estimates_deg);
  doc.finish();
  return c;
}

}  // namespace

SensorCalibration load_sensor_calibration(const std::filesystem::path& path) {
  return read(config::Document::from_file(path));
}

SensorCalibration parse_sensor_calibration(std::string_view toml, std::string name) {
  return read(config::Document::from_string(toml, std::move(name)));
}

}  // namespace cfrp::calib
