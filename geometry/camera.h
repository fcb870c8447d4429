// Pinhole camera with the OpenCV "plumb bob" distortion model (k1 k2 p1 p2 k3).
//
// Camera frame: +Z along the optical axis, +X to the right in the image, +Y down. Pixel (u, v):
// u along image columns, v along rows; the centre of pixel (0, 0) is at (0, 0), so the image spans
// [-0.5, width - 0.5] × [-0.5, height - 0.5] (the OpenCV convention).
//
//   x = X/Z, y = Y/Z, r² = x² + y²
//   x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)
//   y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y
//   u = fx x_d + cx,   v = fy y_d + cy
//
// The "undistorted pinhole image" is the same camera with all distortion coefficients zero: the
// projectors work there, and images are sampled through distort() (see mapping/).
//
// Thread-compatible value type.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace cfrp::geometry {

struct Distortion {
  double k1 = 0, k2 = 0, p1 = 0, p2 = 0, k3 = 0;
  bool is_zero() const { return k1 == 0 && k2 == 0 && p1 == 0 && p2 == 0 && k3 == 0; }
};

struct CameraIntrinsics {
  int width = 0;   // px
  int height = 0;  // px
  double fx = 0, fy = 0, cx = 0, cy = 0;  // px
  Distortion distortion;
};

class PinholeCamera {
 public:
  // Throws std::invalid_argument naming every problem (non-positive size or focal length,
  // non-finite values, principal point far outside the image, distortion that folds the image).
  explicit PinholeCamera(const CameraIntrinsics& intrinsics);

  const CameraIntrinsics& intrinsics() const { return k_; }
  int width() const { return k_.width; }
  int height() const { return k_.height; }

  // The same camera without distortion (the "undistorted pinhole image").
  PinholeCamera undistorted() const;

  // Normalised image coordinates (x, y) = (X/Z, Y/Z) → distorted normalised coordinates.
  Eigen::Vector2d distort(const Eigen::Vector2d& xy) const;
  // Inverse of distort() by Newton iteration; converges to 1e-12 over the image and its corners
  // for |k1| ≤ 0.3. Returns nullopt if it does not converge (outside the model's valid domain).
  std::optional<Eigen::Vector2d> undistort(const Eigen::Vector2d& xy_distorted) const;

  // Point in the camera frame (m) → pixel. nullopt when Z ≤ 0 or the point is not finite.
  std::optional<Eigen::Vector2d> project(const Eigen::Vector3d& p_camera) const;
  // Pixel → unit ray direction in the camera frame (Z > 0). nullopt if undistortion fails.
  std::optional<Eigen::Vector3d> unproject(const Eigen::Vector2d& uv) const;

  // Normalised ↔ pixel without distortion.
  Eigen::Vector2d to_pixel(const Eigen::Vector2d& xy) const {
    return {k_.fx * xy.x() + k_.cx, k_.fy * xy.y() + k_.cy};
  }
  Eigen::Vector2d to_normalized(const Eigen::Vector2d& uv) const {
    return {(uv.x() - k_.cx) / k_.fx, (uv.y() - k_.cy) / k_.fy};
  }

  // Unit ray per pixel centre, row-major (index v * width + u), distortion removed.
  std::vector<Eigen::Vector3f> ray_table() const;

  // Field of view across the image, in radians (undistorted pinhole).
  double horizontal_fov_rad() const;
  double vertical_fov_rad() const;

 private:
  CameraIntrinsics k_;
};

// A human-readable description of `k`, for logs and reports.
std::string describe(const CameraIntrinsics& k);

}  // namespace cfrp::geometry
