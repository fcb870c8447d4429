// Private to mapping/: the published baselines, for the benchmark only.
//   rect          per triangle, test every pixel of its bounding rectangle (edge functions)
//   scanline-all  a plain per-triangle scanline rasterizer (one pixel at a time)
// Both project every triangle every frame (no clusters, no frustum culling), and share the
// raster projector's setup, fill rule, depth plane and resolve pass, so their output equals it.
#pragma once

#include <memory>

#include "geometry/mesh.h"
#include "mapping/surface_projector.h"

namespace cfrp::mapping::internal {

enum class BaselineKind { kRect, kScanlineAll };

std::unique_ptr<SurfaceProjector> make_baseline_projector(BaselineKind kind,
                                                          const geometry::TriangleMesh& mesh,
                                                          double near_m);

}  // namespace cfrp::mapping::internal
