// The cell calibration file: what `cfrp-inspect calib hand-eye|auto|part-frame` write, one TOML
// file per cell (format: docs/calibration.md "Cell calibration file"). Poses use the project's
// pose keys (config/pose_keys.h: xyz_m, q_wxyz), so its [T_flange_camera] and [T_base_part]
// tables can be pasted as [sensor.T_flange_camera] / [part.T_base_part] of the daemon config;
// the camera intrinsics go into the sensor file (sensor.toml, sim/sensor.h) the daemon loads.
//
// Loading is strict (unknown keys, wrong types, non-unit quaternions: config::ConfigError with
// file:line). Value type; thread-compatible.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

#include "geometry/camera.h"
#include "geometry/pose.h"

namespace cfrp::calib {

struct CellCalibration {
  std::optional<geometry::CameraIntrinsics> camera;
  std::optional<geometry::Pose3> T_flange_camera;
  std::optional<geometry::Pose3> T_base_pattern;
  std::optional<geometry::Pose3> T_base_part;
  // Provenance (informational).
  std::string method;  // e.g. "park + joint refinement (huber 1 px)"
  int samples = 0;
  double rms_px = 0;
  Eigen::Vector3d sigma_rotation_deg = Eigen::Vector3d::Zero();  // of T_flange_camera
  Eigen::Vector3d sigma_translation_mm = Eigen::Vector3d::Zero();
};

void write_cell_calibration(const CellCalibration& c, const std::filesystem::path& path);
std::string format_cell_calibration(const CellCalibration& c);
CellCalibration load_cell_calibration(const std::filesystem::path& path);
CellCalibration parse_cell_calibration(std::string_view toml, std::string name = "<string>");

// Merge: fields present in `update` replace those of `base`.
CellCalibration merge(const CellCalibration& base, const CellCalibration& update);

}  // namespace cfrp::calib
