// Private to mapping/: pieces shared by RasterProjector and the baseline rasterizers — per-face
// tables (plane, resolve constants, vertex normals), the internal z-buffer, frame validation
// and the resolve dispatch.
#pragma once

#include <cstdint>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "mapping/internal/raster_frame.h"
#include "mapping/internal/raster_setup.h"
#include "mapping/surface_projector.h"

namespace cfrp::mapping::internal {

struct MeshTables {
  std::vector<double> planes;              // 4 per face: unit outward normal n, d = n · v0
  std::vector<float> vertex_normals;       // 9 per face
  std::vector<std::uint8_t> usable;        // 0 for zero-area (degenerate) faces
  std::vector<float> vertices;             // 3 per mesh vertex (part frame)
  std::vector<std::int32_t> faces;         // 3 per face

  explicit MeshTables(const geometry::TriangleMesh& mesh);
};

// Fills the per-frame barycentric constants of a face (see ResolveTriangle).
void set_resolve(ResolveTriangle& rt, const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                 const CamVertex& c);

// The faces rasterized in the current frame, in slots 0..size-1 (capacity = all faces, so
// adding never allocates). The z-buffer holds slots; the resolve pass maps them to face ids.
class FrameTriangles {
 public:
  explicit FrameTriangles(std::size_t num_faces)
      : tris_(num_faces), normals_(9 * num_faces), face_(num_faces) {}
  void clear(bool with_normals) {
    size_ = 0;
    with_normals_ = with_normals;
  }
  // Adds face `face` with camera-frame vertices a, b, c (mesh order); returns its slot.
  std::int32_t add(std::int32_t face, const MeshTables& tables, const CameraFrame& f,
                   const CamVertex& a, const CamVertex& b, const CamVertex& c) {
    const std::size_t s = size_++;
    set_resolve(tris_[s], f, a, b, c);
    face_[s] = face;
    if (with_normals_) {
      const float* src = &tables.vertex_normals[9 * static_cast<std::size_t>(face)];
      for (int k = 0; k < 9; ++k) normals_[9 * s + k] = src[k];
    }
    return static_cast<std::int32_t>(s);
  }
  std::size_t size() const { return size_; }
  ResolveInput input() const { return {tris_.data(), normals_.data(), face_.data()}; }

 private:
  std::vector<ResolveTriangle> tris_;
  std::vector<float> normals_;
  std::vector<std::int32_t> face_;
  std::size_t size_ = 0;
  bool with_normals_ = false;
};

// Inverse-depth z-buffer with padded rows. prepare() only allocates when the image grows.
class ZBuffer {
 public:
  void prepare(int width, int height);
  const RasterTarget& target() const { return target_; }

 private:
  std::vector<float> w_;
  std::vector<std::int32_t> id_;
  RasterTarget target_;
};

// Validates the view, sizes `out` and records the view in it. On a non-kOk status `out` is
// filled with "no hit".
ProjectionStatus begin_frame(const geometry::PinholeCamera& camera,
                             const geometry::Pose3& T_part_camera, ProjectionMode mode,
                             double near_m, ProjectionBuffers& out, CameraFrame& frame);

// Scan conversion of a batch with the kernels of `isa`.
void rasterize_batch(Isa isa, const RasterTriangle* tris, std::size_t n, const RasterTarget& t);

// Resolve pass: z-buffer → ProjectionBuffers (ids, depth, points, barycentrics, normals).
void resolve_frame(Isa isa, const ZBuffer& zbuffer, const CameraFrame& frame,
                   const FrameTriangles& triangles, ProjectionBuffers& out);

}  // namespace cfrp::mapping::internal
