#include "sim/sim_config.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <unistd.h>

#include "config/config_error.h"

namespace cfrp::sim {
namespace {

namespace fs = std::filesystem;

TEST(SimConfigTest, DocumentedExampleParsesToTheDefaults) {
  const fs::path example = fs::path(CFRP_SOURCE_DIR) / "docs" / "examples" / "sim.toml";
  const SimConfig c = load_sim_config(example);
  const SimConfig d;
  EXPECT_EQ(c.sensor.camera.width, d.sensor.camera.width);
  EXPECT_DOUBLE_EQ(c.sensor.camera.fx, d.sensor.camera.fx);
  EXPECT_DOUBLE_EQ(c.sensor.camera.distortion.k1, d.sensor.camera.distortion.k1);
  EXPECT_DOUBLE_EQ(c.sensor.camera.distortion.p2, d.sensor.camera.distortion.p2);
  EXPECT_DOUBLE_EQ(c.sensor.exposure_s, d.sensor.exposure_s);
  EXPECT_NEAR(c.sensor.ring.radius_m, d.sensor.ring.radius_m, 1e-9);
  EXPECT_DOUBLE_EQ(c.sensor.led_position_error_m, d.sensor.led_position_error_m);
  EXPECT_DOUBLE_EQ(c.sensor.lobe_sigma_rad, d.sensor.lobe_sigma_rad);
  EXPECT_EQ(c.path.kind, d.path.kind);
  EXPECT_DOUBLE_EQ(c.path.standoff_m, d.path.standoff_m);
  EXPECT_DOUBLE_EQ(c.cell.pose_noise_m, d.cell.pose_noise_m);
  EXPECT_TRUE(c.cell.T_base_part.isApprox(d.cell.T_base_part, 1e-12));
  EXPECT_TRUE(c.cell.T_flange_camera.isApprox(d.cell.T_flange_camera, 1e-12));
}

TEST(SimConfigTest, ConvertsUnitsAtTheBoundary) {
  const SimConfig c = parse_sim_config(
      "[camera]\nexposure_ms = 0.5\nstandoff_mm = 200\n[leds]\nradius_mm = 50\ncount = 12\n"
      "[path]\nblend_mm = 4\n"
      "[cell]\npose_noise_mm = 0.2\ncontroller_offset_ms = 12.5\n",
      "units.toml");
  EXPECT_DOUBLE_EQ(c.path.blend_m, 0.004);
  EXPECT_DOUBLE_EQ(c.sensor.exposure_s, 0.0005);
  EXPECT_DOUBLE_EQ(c.sensor.standoff_m, 0.2);
  EXPECT_DOUBLE_EQ(c.sensor.ring.radius_m, 0.05);
  EXPECT_EQ(c.sensor.ring.count, 12);
  EXPECT_DOUBLE_EQ(c.cell.pose_noise_m, 0.0002);
  EXPECT_DOUBLE_EQ(c.cell.controller_offset_s, 0.0125);
}

TEST(SimConfigTest, ReportsEveryProblemAtOnceWithLinesAndSuggestions) {
  try {
    parse_sim_config(
        "[camera]\nfx_pxx = 900\nbit_depth = 40\n[path]\nkind = \"spiral\"\nblend_mm = 80\n"
        "[cell.T_base_part]\nq_wxyz = [0.5, 0.5, 0.0, 0.0]\n",
        "bad.toml");
    FAIL() << "expected ConfigError";
  } catch (const config::ConfigError& e) {
    const std::string msg = e.what();
    EXPECT_GE(e.errors().size(), 5u) << msg;
    EXPECT_NE(msg.find("bad.toml:2"), std::string::npos) << msg;
    EXPECT_NE(msg.find("fx_px"), std::string::npos) << msg;        // did you mean
    EXPECT_NE(msg.find("bit_depth"), std::string::npos) << msg;
    EXPECT_NE(msg.find("spiral"), std::string::npos) << msg;
    EXPECT_NE(msg.find("blend_mm"), std::string::npos) << msg;
    EXPECT_NE(msg.find("unit quaternion"), std::string::npos) << msg;
  }
}

TEST(SimConfigTest, InvalidCameraIsAConfigError) {
  EXPECT_THROW(parse_sim_config("[camera]\ndistortion = [-3.0, 0, 0, 0, 0]\n", "fold.toml"),
               config::ConfigError);
  EXPECT_THROW(parse_sim_config("[camera]\ndistortion = [0.1, 0, 0]\n", "short.toml"),
               config::ConfigError);
}

TEST(SimConfigTest, NominalSensorFileRoundTrips) {
  SensorConfig sc;
  sc.camera.fx = 1234.5;
  sc.camera.distortion.k1 = -0.21;
  sc.ring.count = 12;
  sc.ring.phase_deg = 7.5;
  const Sensor s = make_sensor(sc);
  const fs::path p = fs::temp_directory_path() / ("cfrp_sensor_" + std::to_string(::getpid()) + ".toml");
  write_sensor_nominal(s.nominal, p);
  const SensorNominal n = load_sensor_nominal(p);
  fs::remove(p);
  EXPECT_DOUBLE_EQ(n.camera.fx, 1234.5);
  EXPECT_DOUBLE_EQ(n.camera.distortion.k1, -0.21);
  EXPECT_EQ(n.ring.count, 12);
  ASSERT_EQ(n.led_positions_camera.size(), 12u);
  for (std::size_t i = 0; i < 12; ++i) {
    EXPECT_NEAR((n.led_positions_camera[i] - s.nominal.led_positions_camera[i]).norm(), 0, 1e-12);
  }
  EXPECT_DOUBLE_EQ(n.exposure_s, s.nominal.exposure_s);
  EXPECT_DOUBLE_EQ(n.standoff_m, s.nominal.standoff_m);
}

}  // namespace
}  // namespace cfrp::sim
