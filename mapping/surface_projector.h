// SurfaceProjector: for a camera in pose T_part_camera over a part mesh, finds for every pixel the
// closest visible (front-facing) triangle and the 3D point on it.
//
// Conventions (see docs/projector.md for the full contract):
// * Works in the undistorted pinhole image of the camera (only fx fy cx cy and the image size are
//   used; distortion is applied later, when images are sampled). Pixel (u, v) is sampled at its
//   centre, which is (u, v) in the OpenCV convention of geometry/camera.h; its ray in the camera
//   frame is r = ((u - cx)/fx, (v - cy)/fy, 1).
// * Output per pixel, row-major (index v * width + u), structure-of-arrays: triangle id (face
//   index of the mesh, -1 none), depth = camera Z of the hit (m, +inf none), the hit point in the
//   part frame (m, NaN none), barycentrics (b1, b2) of the hit with p = (1-b1-b2) v0 + b1 v1 +
//   b2 v2 (NaN none), and on request the normalised interpolated vertex normal (part frame).
// * Only front faces are seen (the mesh's faces are CCW seen from outside); hits with camera
//   Z < near_m are ignored (the surface is clipped there and whatever lies behind is seen).
// * Errors are result statuses, never exceptions or UB on the per-frame path: a non-finite or
//   non-rigid pose, or an image larger than kMaxImageSide, returns a non-kOk status and leaves
//   the buffers sized and filled with "no hit". Constructors throw std::invalid_argument for
//   invalid configuration.
// * ProjectionBuffers are owned by the caller and reused; once sized for an image, project()
//   allocates nothing on the heap.
//
// Threading: a SurfaceProjector is thread-compatible (project() uses per-instance scratch); use
// one instance per thread. Different instances over the same mesh are independent.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"

namespace cfrp::mapping {

enum class ProjectionMode {
  kDepthOnly,           // triangle id + depth (occlusion tests)
  kSurface,             // + point (part frame) + barycentrics
  kSurfaceWithNormals,  // + interpolated vertex normal
};

enum class ProjectionStatus {
  kOk,
  kInvalidPose,      // NaN/inf in T_part_camera, or its rotation is not orthonormal with det +1
  kInvalidCamera,    // image wider or higher than kMaxImageSide
  kInvalidArgument,  // e.g. output span of the wrong size, or buffers not from a successful call
};
const char* to_string(ProjectionStatus status);

constexpr int kMaxImageSide = 16384;  // px
constexpr double kDefaultNearM = 0.005;

// Per-frame output. Sized by project(); vectors only reallocate when the image size grows.
struct ProjectionBuffers {
  int width = 0;
  int height = 0;
  ProjectionMode mode = ProjectionMode::kDepthOnly;
  bool valid = false;  // true after a project() that returned kOk
  // The view that produced the contents (used by check_visibility).
  geometry::CameraIntrinsics intrinsics;  // distortion ignored
  geometry::Pose3 T_part_camera = geometry::Pose3::Identity();
  double near_m = kDefaultNearM;

  std::vector<std::int32_t> triangle_id;            // -1 = none
  std::vector<float> depth_m;                       // camera Z, +inf = none
  std::vector<float> point_x, point_y, point_z;     // part frame (m); kSurface and up
  std::vector<float> bary1, bary2;                  // kSurface and up
  std::vector<float> normal_x, normal_y, normal_z;  // kSurfaceWithNormals only

  std::size_t num_pixels() const { return static_cast<std::size_t>(width) * height; }
  Eigen::Vector3f point(std::size_t i) const { return {point_x[i], point_y[i], point_z[i]}; }
  Eigen::Vector3f normal(std::size_t i) const { return {normal_x[i], normal_y[i], normal_z[i]}; }
  // Sizes the vectors needed by `mode` for a width × height image (no-op when already sized).
  void resize(int w, int h, ProjectionMode m);
  // Fills every pixel with "no hit" for the current size and mode.
  void clear_to_no_hit();
};

// Counters of the last project() call, for benchmarks and diagnostics.
struct ProjectionStats {
  std::size_t clusters_tested = 0;
  std::size_t clusters_drawn = 0;
  std::size_t triangles_setup = 0;       // triangles whose screen setup was computed
  std::size_t triangles_rasterized = 0;  // triangles that reached scan conversion
};

class SurfaceProjector {
 public:
  virtual ~SurfaceProjector() = default;
  // Backend name as accepted by make_surface_projector ("raster-avx2", "embree-packet", ...).
  virtual std::string name() const = 0;
  [[nodiscard]] virtual ProjectionStatus project(const geometry::PinholeCamera& camera,
                                                 const geometry::Pose3& T_part_camera,
                                                 ProjectionMode mode,
                                                 ProjectionBuffers& out) = 0;
  virtual ProjectionStats last_stats() const { return {}; }
  // Wall time of the per-part preprocessing done by the constructor (ms).
  virtual double preprocessing_ms() const = 0;
};

// Backends: "raster" (best SIMD path of this CPU), "raster-sse2", "raster-avx2",
// "raster-avx512" (throw std::invalid_argument if the CPU lacks AVX2/FMA or AVX-512 F/DQ),
// "embree-1", "embree-packet", and the
// published baselines "rect" and "scanline-all". near_m as in the header comment.
std::unique_ptr<SurfaceProjector> make_surface_projector(std::string_view backend,
                                                         const geometry::TriangleMesh& mesh,
                                                         double near_m = kDefaultNearM);
// The names above that can run on this CPU, in that order.
std::vector<std::string> available_backends();

struct VisibilityResult {
  ProjectionStatus status = ProjectionStatus::kOk;
  std::size_t num_visible = 0;
};

// Batch forward-projection: for each point (part frame, m), visible_out[i] = 1 when it projects
// (through view.T_part_camera and view.intrinsics, undistorted) inside the image with camera
// Z ≥ view.near_m and Z ≤ view.depth_m[nearest pixel] + tolerance_m; else 0. `view` must come
// from a successful project() (any mode); visible_out must have points_part.size() entries.
// Allocation-free; thread-safe on a const view.
VisibilityResult check_visibility(const ProjectionBuffers& view,
                                  std::span<const Eigen::Vector3f> points_part,
                                  double tolerance_m, std::span<std::uint8_t> visible_out);

}  // namespace cfrp::mapping
