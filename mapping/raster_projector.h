// RasterProjector: the SurfaceProjector of the real-time path — a triangle rasterizer over
// pre-built clusters of the part mesh.
//
// Construction (once per part, ~ms) sorts the faces into clusters of ~cluster_size triangles
// (grouped by dominant normal direction, then in Morton order of their centroids), each with a
// bounding box, bounding sphere and normal cone. Per frame: clusters outside the view frustum
// or entirely back-facing are skipped; the faces of the others are back-face culled, clipped at
// Z = near_m (and to a guard band), snapped to 1/256 px fixed point and scan converted with the
// top-left fill rule into an inverse-depth z-buffer (ids + 1/Z only); a resolve pass then turns
// (id, 1/Z) into depth, the point on the triangle along the pixel ray and barycentrics.
// SSE2 (always), AVX2+FMA and AVX-512 (run-time choice) kernels give bit-identical results.
//
// Units: metres. Threading: thread-compatible (one instance per thread).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "mapping/surface_projector.h"

namespace cfrp::mapping {

enum class RasterBackend { kAuto, kSse2, kAvx2, kAvx512 };

struct RasterProjectorConfig {
  // kAuto: the widest the CPU has (AVX-512 F+DQ, else AVX2+FMA, else SSE2).
  RasterBackend backend = RasterBackend::kAuto;
  double near_m = kDefaultNearM;                 // hits with camera Z < near_m are clipped
  int cluster_size = 64;                         // triangles per culling cluster, 16..4096
  // Every violation, one message each (empty = valid). Includes a backend the CPU lacks.
  std::vector<std::string> validate() const;
};

class RasterProjector final : public SurfaceProjector {
 public:
  // Throws std::invalid_argument listing every problem of `config`.
  explicit RasterProjector(const geometry::TriangleMesh& mesh,
                           const RasterProjectorConfig& config = {});
  ~RasterProjector() override;

  std::string name() const override;
  [[nodiscard]] ProjectionStatus project(const geometry::PinholeCamera& camera,
                                         const geometry::Pose3& T_part_camera,
                                         ProjectionMode mode, ProjectionBuffers& out) override;
  ProjectionStats last_stats() const override;
  double preprocessing_ms() const override;

  const char* kernel_isa() const;  // "sse2", "avx2" or "avx512"
  std::size_t num_clusters() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::mapping
