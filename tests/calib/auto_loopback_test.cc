// Acceptance 4 of the calibration: the automatic two-phase procedure end to end through the
// product's drivers over loopback — the simulated robot motion server (robot motion protocol,
// drivers::RobotMotionClient) and the simulated pattern camera served as a GigE Vision device
// (real Aravis driver, software trigger, rendered images detected) — writing the cell
// calibration file, which the daemon's config then loads ([sensor] cell_calibration): the
// T_flange_camera it hands to the pipeline matches the simulator's hidden truth within the
// accuracy of acceptance 1 (1.0 mm, 0.1°). Also: missing, corrupt or incomplete files are clear
// config errors (cfrp-inspectd --check-config exits 2 and names the file).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "config/config_error.h"
#include "daemon/daemon_config.h"
#include "geometry/pose.h"
#include "sim/sensor.h"

namespace {

namespace fs = std::filesystem;
using cfrp::geometry::Pose3;

struct ProcessResult {
  int exit_code = -1;
  std::string output;  // stdout + stderr
};

ProcessResult run(const std::string& command) {
  ProcessResult r;
  FILE* p = popen((command + " 2>&1").c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  while (std::fgets(buf.data(), buf.size(), p)) r.output += buf.data();
  const int status = pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

fs::path temp_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("cfrp_calib_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void write(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

std::string read(const fs::path& p) {
  std::ifstream f(p);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

// A daemon config for the simulator's 800 × 400 camera; `sensor` is the [sensor] body.
std::string daemon_config(const fs::path& dir, const std::string& sensor) {
  return "[service]\ncell = \"calib-cell\"\nstore = \"" + (dir / "scans.db").string() +
         "\"\nreport_dir = \"" + (dir / "reports").string() + "\"\n[sensor]\n" + sensor +
         "[camera]\nid = \"127.0.0.1\"\nwidth = 800\nheight = 400\n"
         "[pose]\nbind_address = \"127.0.0.1\"\nport = 0\n";
}

Pose3 pose_of(const nlohmann::json& xyz_wxyz) {
  const auto v = xyz_wxyz.get<std::array<double, 7>>();
  return cfrp::geometry::from_translation_quaternion(Eigen::Vector3d(v[0], v[1], v[2]),
                                                     Eigen::Quaterniond(v[3], v[4], v[5], v[6]));
}

TEST(AutoCalibrationLoopback, ThroughTheRealDriversIntoTheDaemonConfig) {
  const fs::path dir = temp_dir("auto");
  const fs::path cell = dir / "cell-calibration.toml", report = dir / "eval.json";
  // One start, vertical pattern, the 3 phase-2 planes × 7 orientations at the pattern centre.
  const ProcessResult r =
      run(std::string(CFRP_INSPECT_BIN) +
          " eval calib --robot loopback --camera aravis --starts 1 --placements vertical"
          " --phase2-grid 0 --seed 3 --out " +
          cell.string() + " --json " + report.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ASSERT_TRUE(fs::exists(cell)) << r.output;
  const auto j = nlohmann::json::parse(read(report));
  const auto& run0 = j["runs"][0];
  EXPECT_EQ(j["config"]["camera"], "aravis");
  EXPECT_EQ(j["config"]["robot"], "loopback");
  EXPECT_GE(run0["samples"].get<int>(), 30);
  // A GVSP frame on loopback can be lost when the machine is loaded (UDP): the procedure triggers
  // that station again. Retries stay rare; the result below must still be exact.
  EXPECT_LE(run0["camera_retries"].get<int>(), run0["samples"].get<int>() / 10);
  const Pose3 X_true = pose_of(run0["truth"]["T_flange_camera"]);

  // The daemon loads the file the procedure wrote (relative path: next to the config).
  const fs::path cfg = dir / "inspectd.toml";
  write(cfg, daemon_config(dir, "cell_calibration = \"cell-calibration.toml\"\n"));
  const cfrp::daemon::DaemonConfig c = cfrp::daemon::load_daemon_config(cfg);
  EXPECT_EQ(c.cell_calibration, cell.lexically_normal());
  EXPECT_LE(cfrp::geometry::translation_distance(c.T_flange_camera, X_true), 1.0e-3);
  EXPECT_LE(cfrp::geometry::rotation_angle_between(c.T_flange_camera, X_true),
            cfrp::geometry::deg_to_rad(0.1));
  ASSERT_TRUE(c.camera_intrinsics.has_value());
  const auto K = cfrp::sim::SensorConfig{}.camera;
  EXPECT_EQ(c.camera_intrinsics->width, K.width);
  EXPECT_DOUBLE_EQ(c.camera_intrinsics->fx, K.fx);
  EXPECT_DOUBLE_EQ(c.camera_intrinsics->distortion.k1, K.distortion.k1);
  // And the daemon binary accepts it.
  const ProcessResult check = run(std::string(CFRP_INSPECTD) + " --check-config " + cfg.string());
  EXPECT_EQ(check.exit_code, 0) << check.output;
  fs::remove_all(dir);
}

TEST(AutoCalibrationLoopback, BadCellCalibrationFilesAreConfigErrors) {
  const fs::path dir = temp_dir("bad");
  const std::string good =
      "format = \"cfrp-cell-calibration\"\nversion = 1\n"
      "[camera]\nwidth_px = 800\nheight_px = 400\nfx_px = 1000\nfy_px = 1000\n"
      "cx_px = 399.5\ncy_px = 199.5\ndistortion = [0, 0, 0, 0, 0]\n"
      "[T_flange_camera]\nxyz_m = [0.0, 0.045, 0.11]\nq_wxyz = [1, 0, 0, 0]\n";
  write(dir / "good.toml", good);
  write(dir / "truncated.toml", good.substr(0, good.find("q_wxyz") + 12));
  write(dir / "no-hand-eye.toml", good.substr(0, good.find("[T_flange_camera]")));
  write(dir / "other-size.toml", [&] {
    std::string s = good;
    s.replace(s.find("width_px = 800"), 14, "width_px = 640");
    return s;
  }());
  struct Case {
    std::string name, sensor, expect;  // [sensor] body, text the error must contain
  };
  const std::vector<Case> cases = {
      {"missing", "cell_calibration = \"nope.toml\"\n", "nope.toml"},
      {"truncated", "cell_calibration = \"truncated.toml\"\n", "truncated.toml"},
      {"no-hand-eye", "cell_calibration = \"no-hand-eye.toml\"\n", "no [T_flange_camera]"},
      {"other-size", "cell_calibration = \"other-size.toml\"\n", "640×400"},
      {"both", "cell_calibration = \"good.toml\"\n[sensor.T_flange_camera]\nxyz_m = [0, 0, 0]\n",
       "not both"},
  };
  for (const auto& k : cases) {
    const fs::path cfg = dir / (k.name + ".config.toml");
    write(cfg, daemon_config(dir, k.sensor));
    try {
      cfrp::daemon::load_daemon_config(cfg);
      ADD_FAILURE() << k.name << ": loaded without error";
    } catch (const cfrp::config::ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(k.expect), std::string::npos)
          << k.name << ": " << e.what();
      EXPECT_NE(std::string(e.what()).find("cell_calibration"), std::string::npos) << e.what();
    }
    const ProcessResult check = run(std::string(CFRP_INSPECTD) + " --check-config " + cfg.string());
    EXPECT_EQ(check.exit_code, 2) << k.name << ": " << check.output;
  }
  // The good file loads, and its camera and hand-eye are what the daemon takes.
  write(dir / "ok.config.toml", daemon_config(dir, "cell_calibration = \"good.toml\"\n"));
  const auto c = cfrp::daemon::load_daemon_config(dir / "ok.config.toml");
  EXPECT_NEAR(c.T_flange_camera.translation().z(), 0.11, 1e-12);
  ASSERT_TRUE(c.camera_intrinsics.has_value());
  EXPECT_EQ(c.camera_intrinsics->height, 400);
  fs::remove_all(dir);
}

}  // namespace
