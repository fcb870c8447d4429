// The simulator's truth of what a scan saw (evaluation only: it reads the rendered frames'
// hidden truth): the area of the part surface that was visible in every frame of at least one
// registered set and passed the view filters at the set's reference frame — the area a perfect
// measurement of that scan would cover. `eval fibre --full-scan` compares the fused map's
// coverage (mapping/coverage.h) with it.
//
// Sampling: each face carries a square lattice of sample points in its plane at
// `sample_spacing_m` (centres of the lattice cells that fall inside the triangle; a face too
// small to contain one gets its centroid), each standing for area / samples of its face, with
// the normal interpolated from the vertex normals (the renderer's shading normal). Independent
// of pixel and voxel grids.
//
// A sample is seen by a set when, with the true poses and the real (distorted) camera:
//   * it projects inside every frame's image (pixel centres' hull [0, W−1] × [0, H−1]) and is
//     not hidden there: the rendered truth at the nearest pixel hits the part at a camera depth
//     ≥ the sample's depth − occlusion_tolerance_m;
//   * at the reference frame, the angle between the optical axis and its normal is ≤
//     max_inclination_deg and its distance to the camera centre is in [min, max]_distance_m.
//
// Thread-compatible.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <span>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "sim/renderer.h"

namespace cfrp::sim {

struct SeenSurfaceConfig {
  double sample_spacing_m = 0.2e-3;
  double max_inclination_deg = 10;
  double min_distance_m = 0.12;
  double max_distance_m = 0.18;
  double occlusion_tolerance_m = 1e-3;
  // Every violation, one message each (empty = valid).
  std::vector<std::string> validate() const;
};

class SeenSurface {
 public:
  // Samples `mesh` (copied into the samples; the mesh may go away). Throws
  // std::invalid_argument for an invalid config or a spacing that needs too many samples.
  SeenSurface(const geometry::TriangleMesh& mesh, const SeenSurfaceConfig& config = {});

  // One registered set: the truth of each of its frames as rendered (distorted image grid of
  // `camera`), their true poses, and the index of the reference frame. Throws
  // std::invalid_argument when the spans differ in size, the reference is outside them, or a
  // truth does not match the camera's image size.
  void add_set(std::span<const FrameTruth* const> frames,
               std::span<const geometry::Pose3> T_part_camera,
               const geometry::PinholeCamera& camera, int reference);

  double total_area_m2() const { return total_area_m2_; }
  double seen_area_m2() const;
  // The seen area of the samples for which keep(point, normal, face) holds (part frame), e.g.
  // where the true fibre field deviates from a nominal one.
  double seen_area_m2_where(
      const std::function<bool(const Eigen::Vector3f& point, const Eigen::Vector3f& normal,
                               std::int32_t face)>& keep) const;
  // Per face: seen area / face area (0 for zero-area faces).
  std::vector<float> face_fraction() const;
  std::size_t num_samples() const { return face_.size(); }

 private:
  SeenSurfaceConfig config_;
  double total_area_m2_ = 0;
  // Samples, grouped by face (face_begin_[f] … face_begin_[f + 1]).
  std::vector<Eigen::Vector3f> point_, normal_;
  std::vector<float> weight_m2_;
  std::vector<std::int32_t> face_;
  std::vector<std::uint32_t> face_begin_;
  std::vector<std::uint8_t> seen_;
  // Per face: bounding sphere (for the frustum test of each set).
  std::vector<Eigen::Vector4f> sphere_;
};

}  // namespace cfrp::sim
