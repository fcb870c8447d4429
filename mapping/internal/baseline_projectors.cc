#include "mapping/internal/baseline_projectors.h"

#include <algorithm>
#include <chrono>
#include <vector>

#include "mapping/internal/raster_common.h"

namespace cfrp::mapping::internal {
namespace {

constexpr std::size_t kBatchCapacity = 1024;

// Bounding-rectangle rasterization: every sample of the triangle's pixel rectangle is tested
// against the three edge functions (same fill rule as the scan converter).
void rasterize_rect(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  for (std::size_t k = 0; k < n; ++k) {
    const RasterTriangle& t = tris[k];
    std::int64_t xmin = std::min({t.x[0], t.x[1], t.x[2]});
    std::int64_t xmax = std::max({t.x[0], t.x[1], t.x[2]});
    const int c0 = static_cast<int>(std::max<std::int64_t>(0, (xmin + 255) >> kSubpixelBits));
    const int c1 = static_cast<int>(
        std::min<std::int64_t>(target.width - 1, xmax >> kSubpixelBits));
    std::int64_t dx[3], dy[3], bias[3];
    for (int e = 0; e < 3; ++e) {
      const int b = (e + 1) % 3;
      dx[e] = t.x[b] - t.x[e];
      dy[e] = t.y[b] - t.y[e];
      bias[e] = (dy[e] < 0 || (dy[e] == 0 && dx[e] > 0)) ? 0 : -1;
    }
    for (int y = t.row_begin; y < t.row_end; ++y) {
      float* wrow = target.w + static_cast<std::size_t>(y) * target.stride;
      std::int32_t* idrow = target.id + static_cast<std::size_t>(y) * target.stride;
      float* l1row = target.l1 + static_cast<std::size_t>(y) * target.stride;
      float* l2row = target.l2 + static_cast<std::size_t>(y) * target.stride;
      const float dv = static_cast<float>(y) - t.bary.vc;
      const float crow = t.w_b * dv + t.w_c;
      const float r1 = t.bary.b1 * dv + t.bary.g1, r2 = t.bary.b2 * dv + t.bary.g2;
      const std::int64_t py = std::int64_t{y} * kSubpixelScale;
      for (int x = c0; x <= c1; ++x) {
        const std::int64_t px = std::int64_t{x} * kSubpixelScale;
        bool inside = true;
        for (int e = 0; e < 3 && inside; ++e) {
          inside = dx[e] * (py - t.y[e]) - dy[e] * (px - t.x[e]) + bias[e] >= 0;
        }
        if (!inside) continue;
        const float du = static_cast<float>(x) - t.bary.uc;
        const float w = t.w_a * du + crow;
        if (w > wrow[x]) {
          wrow[x] = w;
          idrow[x] = t.id;
          l1row[x] = t.bary.a1 * du + r1;
          l2row[x] = t.bary.a2 * du + r2;
        }
      }
    }
  }
}

class BaselineProjector final : public SurfaceProjector {
 public:
  BaselineProjector(BaselineKind kind, const geometry::TriangleMesh& mesh, double near_m)
      : kind_(kind), near_m_(near_m), tables_(mesh) {
    verts_.resize(mesh.num_vertices());
    batch_.resize(kBatchCapacity);
  }
  void set_preprocessing_ms(double ms) { preprocessing_ms_ = ms; }

  std::string name() const override {
    return kind_ == BaselineKind::kRect ? "rect" : "scanline-all";
  }
  double preprocessing_ms() const override { return preprocessing_ms_; }

  ProjectionStatus project(const geometry::PinholeCamera& camera,
                           const geometry::Pose3& T_part_camera, ProjectionMode mode,
                           ProjectionBuffers& out) override {
    const ProjectionStatus status =
        begin_frame(camera, T_part_camera, mode, near_m_, out, frame_);
    if (status != ProjectionStatus::kOk) return status;
    zbuffer_.prepare(frame_.width, frame_.height);
    for (std::size_t v = 0; v < verts_.size(); ++v) {
      frame_.transform(&tables_.vertices[3 * v], verts_[v]);
    }
    std::size_t nb = 0;
    const std::size_t nf = tables_.usable.size();
    for (std::size_t f = 0; f < nf; ++f) {
      if (!tables_.usable[f]) continue;
      const double* plane = &tables_.planes[4 * f];
      const double d_cam = frame_.plane_offset(plane);
      if (!(d_cam < 0)) continue;
      const std::int32_t* idx = &tables_.faces[3 * f];
      const int n = setup_face(frame_, verts_[idx[0]], verts_[idx[1]], verts_[idx[2]], plane,
                               d_cam, static_cast<std::int32_t>(f), batch_.data() + nb);
      nb += static_cast<std::size_t>(n);
      if (nb + kMaxClipTriangles > kBatchCapacity) flush(nb);
    }
    flush(nb);
    resolve_frame(Isa::kSse2, zbuffer_, frame_, tables_, out);
    return ProjectionStatus::kOk;
  }

 private:
  void flush(std::size_t& nb) {
    if (kind_ == BaselineKind::kRect) {
      rasterize_rect(batch_.data(), nb, zbuffer_.target());
    } else {
      scalar::rasterize(batch_.data(), nb, zbuffer_.target());
    }
    nb = 0;
  }

  BaselineKind kind_;
  double near_m_;
  MeshTables tables_;
  CameraFrame frame_;
  ZBuffer zbuffer_;
  std::vector<CamVertex> verts_;
  std::vector<RasterTriangle> batch_;
  double preprocessing_ms_ = 0;
};

}  // namespace

std::unique_ptr<SurfaceProjector> make_baseline_projector(BaselineKind kind,
                                                          const geometry::TriangleMesh& mesh,
                                                          double near_m) {
  const auto t0 = std::chrono::steady_clock::now();
  auto p = std::make_unique<BaselineProjector>(kind, mesh, near_m);
  p->set_preprocessing_ms(
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  return p;
}

}  // namespace cfrp::mapping::internal
