// Calibration pattern images through the camera model (the simulator's side of the wall: it
// shares no code with calib/'s detection or geometry).
//
// The target is a flat board in its own frame (origin at the first inner corner / circle centre,
// +X along a row, +Y down the columns, board at Z = 0, seen from Z < 0):
//   chessboard          cols × rows inner corners at (c·s, r·s); squares from −s to cols·s in X
//                       and −s to rows·s in Y, the square at the origin's lower-right is black;
//                       white margin of margin_squares·s around
//   asymmetric circles  black dots of radius circle_radius·s at ((2c + r mod 2)·s, r·s) on white
// Outside the board the scene is a uniform background.
//
// Rendering: per pixel, supersample² sub-pixel rays (pixel-corner rays of the distorted camera,
// unprojected once per camera and interpolated), box filter, then a Gaussian blur (optics), then
// Gaussian noise (DN) and 8-bit quantisation. Units: metres, pixels, DN (0…255).
//
// Thread-compatible: one PatternRenderer per thread.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <vector>

#include "geometry/camera.h"
#include "geometry/pose.h"

namespace cfrp::sim {

enum class PatternTargetKind { kChessboard, kAsymmetricCircles };

struct PatternTarget {
  PatternTargetKind kind = PatternTargetKind::kChessboard;
  int cols = 8, rows = 5;
  double spacing_m = 0.015;
  double margin_squares = 1.0;  // white border, in units of s
  double circle_radius = 0.5;   // × s
  // The true feature points in the target frame (OpenCV order: row-major).
  std::vector<Eigen::Vector3d> points() const;
};

struct PatternRenderConfig {
  int supersample = 3;         // sub-pixel rays per axis
  double blur_sigma_px = 0.6;  // optics
  double noise_dn = 2.0;       // Gaussian, rms
  double black_dn = 35, white_dn = 215, background_dn = 110;
};

class PatternRenderer {
 public:
  explicit PatternRenderer(const geometry::PinholeCamera& camera);
  // 8-bit greyscale image of `target` at T_camera_pattern; `seed` drives the noise.
  cv::Mat render(const geometry::Pose3& T_camera_pattern, const PatternTarget& target,
                 const PatternRenderConfig& config, std::uint64_t seed) const;

  // True pixel positions of the target's points (nullopt entries are behind the camera).
  std::vector<std::optional<Eigen::Vector2d>> project_points(
      const geometry::Pose3& T_camera_pattern, const PatternTarget& target) const;

 private:
  geometry::PinholeCamera camera_;
  std::vector<Eigen::Vector3d> corner_rays_;  // (W+1)×(H+1) rays at pixel corners, row-major
};

}  // namespace cfrp::sim
