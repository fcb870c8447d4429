// The sensor calibration file: round trip, strict parsing of corrupt files; the angle LUT.
#include "calib/sensor_calibration.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <string>

#include "config/config_error.h"

namespace cfrp::calib {
namespace {

namespace fs = std::filesystem;
constexpr double kPi = std::numbers::pi;

SensorCalibration example() {
  SensorCalibration c;
  c.leds = 8;
  c.black_level_dn = 81.9;
  c.led_gains = {1.003, 1.036, 0.991, 1.015, 0.978, 0.974, 0.977, 1.025};
  c.vignetting_r2 = -1.95;
  c.vignetting_r4 = 2.175;
  c.lobe_sigma_rad = 0.105;
  c.diffuse_ratio = 0.225;
  c.angle_lut.period_rad = kPi / 4;
  for (int k = 0; k < 16; ++k) c.angle_lut.bias_rad.push_back(0.01 * std::sin(2 * kPi * k / 16));
  c.lut_model = "cone";
  c.lut_smoothing_radius_px = 1;
  c.coupon_angles_deg = {7, 37};
  c.lut_coupon_angles_deg = {7, 37};
  c.lut_estimates_deg = {7.1, 36.9};
  return c;
}

fs::path temp_file(const std::string& name) {
  return fs::temp_directory_path() / ("cfrp_calib_test_" + name + "_" + std::to_string(::getpid()));
}

std::string read_all(const fs::path& p) {
  std::ifstream in(p);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// The message of the ConfigError that parsing `text` throws ("" if none).
std::string parse_error(const std::string& text) {
  try {
    parse_sensor_calibration(text, "cal.toml");
  } catch (const config::ConfigError& e) {
    return e.what();
  }
  return "";
}

TEST(SensorCalibrationFile, RoundTrips) {
  const SensorCalibration c = example();
  const fs::path p = temp_file("rt");
  save_sensor_calibration(c, p);
  const SensorCalibration r = load_sensor_calibration(p);
  fs::remove(p);
  EXPECT_EQ(r.leds, 8);
  EXPECT_DOUBLE_EQ(r.black_level_dn, c.black_level_dn);
  ASSERT_EQ(r.led_gains.size(), 8u);
  for (int i = 0; i < 8; ++i) EXPECT_NEAR(r.led_gains[i], c.led_gains[i], 1e-9);
  EXPECT_NEAR(r.vignetting_r2, c.vignetting_r2, 1e-9);
  EXPECT_NEAR(r.vignetting_r4, c.vignetting_r4, 1e-9);
  EXPECT_NEAR(r.lobe_sigma_rad, c.lobe_sigma_rad, 1e-9);
  EXPECT_NEAR(r.diffuse_ratio, c.diffuse_ratio, 1e-9);
  EXPECT_EQ(r.lut_model, "cone");
  EXPECT_EQ(r.lut_smoothing_radius_px, 1);
  EXPECT_NEAR(r.angle_lut.period_rad, kPi / 4, 1e-9);
  ASSERT_EQ(r.angle_lut.bias_rad.size(), 16u);
  for (int k = 0; k < 16; ++k) EXPECT_NEAR(r.angle_lut.bias_rad[k], c.angle_lut.bias_rad[k], 1e-9);
  ASSERT_EQ(r.lut_estimates_deg.size(), 2u);
}

TEST(SensorCalibrationFile, WithoutLutLoadsWithEmptyLut) {
  SensorCalibration c = example();
  c.angle_lut.bias_rad.clear();
  const fs::path p = temp_file("nolut");
  save_sensor_calibration(c, p);
  const std::string text = read_all(p);
  fs::remove(p);
  EXPECT_EQ(text.find("[angle_lut]"), std::string::npos);
  EXPECT_TRUE(parse_sensor_calibration(text).angle_lut.empty());
}

TEST(SensorCalibrationFile, CorruptFilesAreClearErrors) {
  const fs::path p = temp_file("good");
  save_sensor_calibration(example(), p);
  const std::string good = read_all(p);
  fs::remove(p);
  ASSERT_EQ(parse_error(good), "");
  const auto replaced = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    const auto at = s.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    return s.replace(at, from.size(), to);
  };
  struct Case {
    std::string text, expect;
  } cases[] = {
      // misspelt key: named, with the nearest valid key
      {replaced("lobe_sigma_rad", "lobe_sigma_radd"), "lobe_sigma_radd"},
      // wrong type
      {replaced("black_level_dn = 81.9", "black_level_dn = \"dark\""), "black_level_dn"},
      // one gain short of the LED count
      {replaced("1.025]", "]"), "one entry per LED"},
      // a gain that is not a gain
      {replaced("1.003", "-1.0"), "led_gains"},
      // missing required table / key
      {replaced("[cone]", "[conee]"), "cone"},
      {replaced("diffuse_ratio", "# diffuse_ratio"), "diffuse_ratio"},
      // wrong format / version
      {replaced("cfrp-sensor-calibration", "something-else"), "format"},
      {replaced("version = 1", "version = 7"), "version"},
      // a LUT bias beyond half its period
      {replaced("bias_rad = [0.0", "bias_rad = [0.45"), "bias"},
      // a period that does not divide pi
      {replaced("period_rad = 0.7853981634", "period_rad = 0.7"), "period"},
      // unknown LUT model
      {replaced("model = \"cone\"", "model = \"magic\""), "magic"},
      // TOML syntax error, and a truncated file
      {replaced("leds = 8", "leds = = 8"), "cal.toml"},
      {good.substr(0, good.size() / 2), "cal.toml"},
      {"", "format"},
  };
  for (const Case& c : cases) {
    const std::string e = parse_error(c.text);
    EXPECT_NE(e, "") << "accepted:\n" << c.text;
    EXPECT_NE(e.find(c.expect), std::string::npos) << "expected '" << c.expect << "' in: " << e;
  }
}

TEST(SensorCalibrationFile, MissingFileIsAnError) {
  EXPECT_THROW(load_sensor_calibration("/nonexistent/cal.toml"), config::ConfigError);
}

TEST(SensorCalibration, AppliesToTheEstimatorConfigAndChecksTheLedCount) {
  mapping::FibreEstimationConfig cfg;
  cfg.led_positions_camera.assign(8, Eigen::Vector3d(0.05, 0, 0));
  cfg.cone.max_tilt_rad = 0.1;
  apply_calibration(example(), cfg);
  EXPECT_DOUBLE_EQ(cfg.black_level_dn, 81.9);
  EXPECT_EQ(cfg.led_gains.size(), 8u);
  EXPECT_DOUBLE_EQ(cfg.cone.lobe_sigma_rad, 0.105);
  EXPECT_DOUBLE_EQ(cfg.cone.max_tilt_rad, 0.1);  // not part of the calibration
  cfg.led_positions_camera.resize(12);
  EXPECT_THROW(apply_calibration(example(), cfg), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::calib
