// A simulated hand-eye cell: a camera on the flange of a robot, a calibration pattern fixed in
// the base frame, and the hidden truth (T_flange_camera, T_base_pattern) — for the automatic
// calibration's tests and `cfrp-inspect eval calib`.
//
// SimulatedRobot arrives exactly at every target and *reports* the pose perturbed by its noise
// (Gaussian per axis: noise_m on the translation, noise_deg on a rotation vector in the base
// frame): the error that enters a calibration. PatternCell renders the pattern at the robot's
// true pose (sim/pattern_render.h) or returns the true corner pixels plus Gaussian corner noise
// when every point is inside the image by margin_px.
//
// Placements: "horizontal" (pattern on a table, seen from above), "vertical" (on a wall, seen
// along +X of the base), "inclined" (45° between the two). Threading: thread-compatible.
#pragma once

#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "drivers/robot_motion.h"
#include "geometry/camera.h"
#include "geometry/pose.h"
#include "sim/pattern_render.h"

namespace cfrp::sim {

class SimulatedRobot final : public drivers::RobotMotion {
 public:
  SimulatedRobot(const geometry::Pose3& T_base_flange_initial, double noise_m, double noise_deg,
                 std::uint64_t seed);
  drivers::MoveResult move_to(const geometry::Pose3& T_base_flange,
                              geometry::Duration timeout) override;
  std::optional<geometry::Pose3> current_pose(geometry::Duration timeout) override;
  drivers::RobotMotionStats stats() const override { return stats_; }
  const geometry::Pose3& true_pose() const { return true_; }

 private:
  geometry::Pose3 reported(const geometry::Pose3& T);
  geometry::Pose3 true_;
  double noise_m_, noise_deg_;
  std::mt19937_64 rng_;
  drivers::RobotMotionStats stats_;
};

struct PatternCellConfig {
  geometry::CameraIntrinsics camera;
  PatternTarget target;
  PatternRenderConfig render;
  geometry::Pose3 T_flange_camera = geometry::Pose3::Identity();
  geometry::Pose3 T_base_pattern = geometry::Pose3::Identity();
  double corner_noise_px = 0.2;
  double margin_px = 3;
  std::uint64_t seed = 1;
};

class PatternCell {
 public:
  explicit PatternCell(const PatternCellConfig& config);
  const PatternCellConfig& config() const { return config_; }
  geometry::Pose3 T_camera_pattern(const geometry::Pose3& T_base_flange_true) const;
  // Rendered 8-bit image at the true flange pose.
  cv::Mat image(const geometry::Pose3& T_base_flange_true);
  // True corners + noise, or nullopt when a point is outside the image (margin) or behind.
  std::optional<std::vector<Eigen::Vector2d>> corners(const geometry::Pose3& T_base_flange_true);

 private:
  PatternCellConfig config_;
  geometry::PinholeCamera camera_;
  PatternRenderer renderer_;
  std::mt19937_64 rng_;
  std::uint64_t frames_ = 0;
};

// T_base_pattern for a placement name (throws std::invalid_argument otherwise), the pattern's
// centre at `centre_base`.
geometry::Pose3 pattern_placement(const std::string& placement, const Eigen::Vector3d& centre_base,
                                  const PatternTarget& target);

// A random start: camera 0.40–0.50 m in front of the pattern, looking near its centre with up to
// ~10° of tilt and ±25° of roll, every point in view (margin). Returns T_base_flange (true).
geometry::Pose3 random_start_pose(const PatternCellConfig& cell, std::mt19937_64& rng);

}  // namespace cfrp::sim
