// Private to mapping/: pieces shared by RasterProjector and the baseline rasterizers — per-face
// tables (plane, resolve constants, vertex normals), the internal z-buffer, frame validation
// and the resolve dispatch.
#pragma once

#include <algorithm>
#include <cstddef>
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
  std::vector<double> planes;         // 4 per face: unit outward normal n, d = n · v0
  std::vector<float> vertex_normals;  // 9 per face
  std::vector<std::uint8_t> usable;   // 0 for zero-area (degenerate) faces
  std::vector<float> vertices;        // 3 per mesh vertex (part frame)
  std::vector<std::int32_t> faces;    // 3 per face

  explicit MeshTables(const geometry::TriangleMesh& mesh);
};

// Fills the per-frame barycentric constants of a face (see ResolveTriangle) from its
// camera-frame vertices; `ref` is one of its screen triangles (for the reference pixel).
void set_resolve(ResolveTriangle& rt, const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                 const CamVertex& c, const RasterTriangle& ref);

// Inverse-depth z-buffer with padded rows for a band of up to `band_rows` image rows (the whole
// image by default). prepare() only allocates when the band grows, and only clears for a new
// layout: every band drawn must be resolved, which leaves w zeroed for the next one.
class ZBuffer {
 public:
  void prepare(int width, int height, int band_rows = 0);  // 0: the whole image
  // Selects the band of rows [row0, row0 + rows) (rows ≤ band_rows of prepare()).
  void set_band(int row0, int rows) {
    target_.row0 = row0;
    target_.rows = rows;
  }
  int band_rows() const { return band_rows_; }
  // Row stride (entries) for an image `width` wide, and the rows of a band of ≤ `bytes` (≥ 8).
  static int stride_for(int width) { return (width + 16 + 15) & ~15; }
  static int rows_for_bytes(int width, std::size_t bytes) {
    const std::size_t row = 4 * sizeof(float) * static_cast<std::size_t>(stride_for(width));
    return static_cast<int>(std::max<std::size_t>(8, bytes / row));
  }
  const RasterTarget& target() const { return target_; }

 private:
  std::vector<float> w_;
  std::vector<std::int32_t> id_;
  std::vector<float> l1_, l2_;
  RasterTarget target_;
  // Layout whose w is all zero after the last resolve (see prepare()).
  int cleared_width_ = -1, cleared_stride_ = -1, cleared_height_ = -1;
  int band_rows_ = 0;
};

// Validates the view, sizes `out` and records the view in it. On a non-kOk status `out` is
// filled with "no hit".
ProjectionStatus begin_frame(const geometry::PinholeCamera& camera,
                             const geometry::Pose3& T_part_camera, ProjectionMode mode,
                             double near_m, ProjectionBuffers& out, CameraFrame& frame);

// Sets up face `face` (front-facing, d_cam < 0) for this frame: clipping, snapping, depth plane
// and barycentric constants; writes 0..kMaxClipTriangles triangles and returns how many.
int setup_face(const CameraFrame& f, const CamVertex& a, const CamVertex& b, const CamVertex& c,
               const double* plane, double d_cam, std::int32_t face, RasterTriangle* out);

// CameraFrame::transform of n points given as coordinate planes (readable up to n rounded up to
// 8 entries) with the SIMD kernels of `isa` (the same results; SSE2 runs the scalar transform).
void transform_vertices(Isa isa, const float* x, const float* y, const float* z, std::size_t n,
                        const CameraFrame& frame, const CamVertexPlanes& out);

// Scan conversion of a batch with the kernels of `isa`.
void rasterize_batch(Isa isa, const RasterTriangle* tris, std::size_t n, const RasterTarget& t);

// Resolve pass: z-buffer → ProjectionBuffers (ids, depth, points, barycentrics, normals) for
// the rows of the z-buffer's band.
void resolve_band(Isa isa, const ZBuffer& zbuffer, const CameraFrame& frame,
                  const MeshTables& tables, ProjectionBuffers& out);
// The same for a z-buffer holding the whole image; marks `out` valid.
void resolve_frame(Isa isa, const ZBuffer& zbuffer, const CameraFrame& frame,
                   const MeshTables& tables, ProjectionBuffers& out);

}  // namespace cfrp::mapping::internal
