#include "mapping/surface_projector.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "mapping/embree_projector.h"
#include "mapping/internal/baseline_projectors.h"
#include "mapping/internal/raster_setup.h"
#include "mapping/raster_projector.h"

namespace cfrp::mapping {

const char* to_string(ProjectionStatus status) {
  switch (status) {
    case ProjectionStatus::kOk:
      return "ok";
    case ProjectionStatus::kInvalidPose:
      return "invalid pose (non-finite, or rotation not orthonormal with det +1)";
    case ProjectionStatus::kInvalidCamera:
      return "invalid camera (image side larger than kMaxImageSide)";
    case ProjectionStatus::kInvalidArgument:
      return "invalid argument";
  }
  return "unknown";
}

void ProjectionBuffers::resize(int w, int h, ProjectionMode m) {
  width = w;
  height = h;
  mode = m;
  const std::size_t n = num_pixels();
  auto fit = [n](auto& v) {
    if (v.size() != n) v.resize(n);
  };
  fit(triangle_id);
  fit(depth_m);
  if (m != ProjectionMode::kDepthOnly) {
    fit(point_x), fit(point_y), fit(point_z), fit(bary1), fit(bary2);
  }
  if (m == ProjectionMode::kSurfaceWithNormals) {
    fit(normal_x), fit(normal_y), fit(normal_z);
  }
}

void ProjectionBuffers::clear_to_no_hit() {
  const std::size_t n = num_pixels();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::fill_n(triangle_id.begin(), n, -1);
  std::fill_n(depth_m.begin(), n, std::numeric_limits<float>::infinity());
  if (mode != ProjectionMode::kDepthOnly) {
    for (auto* v : {&point_x, &point_y, &point_z, &bary1, &bary2}) std::fill_n(v->begin(), n, nan);
  }
  if (mode == ProjectionMode::kSurfaceWithNormals) {
    for (auto* v : {&normal_x, &normal_y, &normal_z}) std::fill_n(v->begin(), n, nan);
  }
}

std::unique_ptr<SurfaceProjector> make_surface_projector(std::string_view backend,
                                                         const geometry::TriangleMesh& mesh,
                                                         double near_m) {
  if (backend == "raster" || backend == "raster-sse2" || backend == "raster-avx2" ||
      backend == "raster-avx512") {
    RasterProjectorConfig c;
    c.near_m = near_m;
    c.backend = backend == "raster"        ? RasterBackend::kAuto
                : backend == "raster-sse2" ? RasterBackend::kSse2
                : backend == "raster-avx2" ? RasterBackend::kAvx2
                                           : RasterBackend::kAvx512;
    return std::make_unique<RasterProjector>(mesh, c);
  }
  if (backend == "embree-1" || backend == "embree-packet") {
    EmbreeProjectorConfig c;
    c.near_m = near_m;
    c.mode = backend == "embree-1" ? EmbreeMode::kSingle : EmbreeMode::kPacket;
    return std::make_unique<EmbreeProjector>(mesh, c);
  }
  if (!(std::isfinite(near_m) && near_m > 0)) {
    throw std::invalid_argument("near_m must be finite and > 0");
  }
  if (backend == "rect") {
    return internal::make_baseline_projector(internal::BaselineKind::kRect, mesh, near_m);
  }
  if (backend == "scanline-all") {
    return internal::make_baseline_projector(internal::BaselineKind::kScanlineAll, mesh, near_m);
  }
  throw std::invalid_argument("unknown projector backend '" + std::string(backend) +
                              "' (valid: raster, raster-sse2, raster-avx2, raster-avx512, embree-1, "
                              "embree-packet, rect, scanline-all)");
}

std::vector<std::string> available_backends() {
  std::vector<std::string> names = {"raster", "raster-sse2"};
  if (internal::cpu_has_avx2_fma()) names.push_back("raster-avx2");
  if (internal::cpu_has_avx512()) names.push_back("raster-avx512");
  for (const char* n : {"embree-1", "embree-packet", "rect", "scanline-all"}) names.push_back(n);
  return names;
}

VisibilityResult check_visibility(const ProjectionBuffers& view,
                                  std::span<const Eigen::Vector3f> points_part,
                                  double tolerance_m, std::span<std::uint8_t> visible_out) {
  VisibilityResult result;
  if (!view.valid || visible_out.size() != points_part.size() || !(tolerance_m >= 0) ||
      view.depth_m.size() < view.num_pixels()) {
    result.status = ProjectionStatus::kInvalidArgument;
    std::fill(visible_out.begin(), visible_out.end(), std::uint8_t{0});
    return result;
  }
  const Eigen::Matrix3d R_camera_part = view.T_part_camera.linear().transpose();
  const Eigen::Vector3d t = view.T_part_camera.translation();
  const auto& k = view.intrinsics;
  for (std::size_t i = 0; i < points_part.size(); ++i) {
    visible_out[i] = 0;
    const Eigen::Vector3d p = R_camera_part * (points_part[i].cast<double>() - t);
    if (!(p.z() >= view.near_m)) continue;  // also rejects NaN
    const double u = k.fx * p.x() / p.z() + k.cx;
    const double v = k.fy * p.y() / p.z() + k.cy;
    const double ur = std::nearbyint(u), vr = std::nearbyint(v);
    if (!(ur >= 0 && ur < view.width && vr >= 0 && vr < view.height)) continue;
    const std::size_t idx = static_cast<std::size_t>(vr) * view.width + static_cast<std::size_t>(ur);
    if (p.z() <= static_cast<double>(view.depth_m[idx]) + tolerance_m) {
      visible_out[i] = 1;
      ++result.num_visible;
    }
  }
  return result;
}

}  // namespace cfrp::mapping
