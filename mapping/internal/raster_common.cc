#include "mapping/internal/raster_common.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstring>

namespace cfrp::mapping::internal {

MeshTables::MeshTables(const geometry::TriangleMesh& mesh) {
  const std::size_t nf = mesh.num_faces();
  planes.assign(4 * nf, 0.0);
  vertex_normals.assign(9 * nf, 0.0f);
  usable.assign(nf, 0);
  vertices.resize(3 * mesh.num_vertices());
  for (std::size_t i = 0; i < mesh.num_vertices(); ++i) {
    for (int k = 0; k < 3; ++k) vertices[3 * i + k] = mesh.vertices()[i][k];
  }
  faces.resize(3 * nf);
  const auto& cn = mesh.corner_normals();  // crease-aware (geometry/mesh.h)
  for (std::size_t f = 0; f < nf; ++f) {
    const Eigen::Vector3i& idx = mesh.faces()[f];
    for (int k = 0; k < 3; ++k) faces[3 * f + k] = idx[k];
    const Eigen::Vector3d v0 = mesh.vertices()[idx[0]].cast<double>();
    const Eigen::Vector3d e1 = mesh.vertices()[idx[1]].cast<double>() - v0;
    const Eigen::Vector3d e2 = mesh.vertices()[idx[2]].cast<double>() - v0;
    const Eigen::Vector3d N = e1.cross(e2);
    const double n2 = N.squaredNorm();
    const double scale = std::max({e1.squaredNorm(), e2.squaredNorm(), (e2 - e1).squaredNorm()});
    for (int c = 0; c < 3; ++c) {
      for (int k = 0; k < 3; ++k) vertex_normals[9 * f + 3 * c + k] = cn[3 * f + c][k];
    }
    // Zero-area faces (and slivers with no well-defined plane) are never seen.
    if (!(n2 > 1e-24 * scale * scale) || !(n2 > 0)) continue;
    usable[f] = 1;
    const Eigen::Vector3d n = N / std::sqrt(n2);
    planes[4 * f + 0] = n.x();
    planes[4 * f + 1] = n.y();
    planes[4 * f + 2] = n.z();
    planes[4 * f + 3] = n.dot(v0);
  }
}

void set_resolve(ResolveTriangle& rt, const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                 const CamVertex& c, const RasterTriangle& ref) {
  const Eigen::Vector3d P0(a.p[0], a.p[1], a.p[2]), P1(b.p[0], b.p[1], b.p[2]),
      P2(c.p[0], c.p[1], c.p[2]);
  const double inv_d = 1.0 / P0.dot(P1.cross(P2));
  const Eigen::Vector3d c1 = P2.cross(P0) * inv_d, c2 = P0.cross(P1) * inv_d;
  // Reference pixel: the snapped first vertex of the (clipped) triangle, rounded and clamped
  // into the image, so the pixels resolved are near it and the float evaluation of L is well
  // conditioned.
  double uc, vc;
  reference_pixel(f, ref, uc, vc);
  // L(u, v) = c · ((u-cx)/fx, (v-cy)/fy, 1) = (c.x/fx)(u-uc) + (c.y/fy)(v-vc) + L(uc, vc).
  const double ru = (uc - f.cx) * f.inv_fx, rv = (vc - f.cy) * f.inv_fy;
  auto at_ref = [&](const Eigen::Vector3d& k) { return k.x() * ru + k.y() * rv + k.z(); };
  rt.uc = static_cast<float>(uc);
  rt.vc = static_cast<float>(vc);
  rt.a1 = static_cast<float>(c1.x() * f.inv_fx);
  rt.b1 = static_cast<float>(c1.y() * f.inv_fy);
  rt.g1 = static_cast<float>(at_ref(c1));
  rt.a2 = static_cast<float>(c2.x() * f.inv_fx);
  rt.b2 = static_cast<float>(c2.y() * f.inv_fy);
  rt.g2 = static_cast<float>(at_ref(c2));
}

void ZBuffer::prepare(int width, int height, int band_rows) {
  // Padded so that SIMD groups starting at any column ≤ width - 1 stay inside the row.
  const int stride = stride_for(width);
  const int rows = band_rows > 0 ? std::min(band_rows, height) : height;
  band_rows_ = rows;
  const std::size_t n = static_cast<std::size_t>(stride) * rows;
  if (w_.size() < n) {
    w_.resize(n);
    id_.resize(n);
    l1_.resize(n);
    l2_.resize(n);
  }
  target_.w = w_.data();
  target_.id = id_.data();
  target_.l1 = l1_.data();
  target_.l2 = l2_.data();
  target_.stride = stride;
  target_.width = width;
  target_.height = height;
  target_.row0 = 0;
  target_.rows = rows;
  // w = 0 marks an empty sample (ids and L1, L2 need no clearing). The resolve pass zeroes
  // every w it reads: whole SIMD groups, columns [0, width rounded up to its lane count). The
  // raster pass writes those columns and, for a small triangle across the right image edge,
  // padding columns up to width + 14 (its groups start at the triangle's first column); the
  // padding is never resolved, so what it keeps only meets the padding of the same layout. So
  // only a new layout (where padding may become image columns) needs clearing here.
  if (width != cleared_width_ || stride != cleared_stride_ || rows != cleared_height_) {
    std::memset(w_.data(), 0, n * sizeof(float));
    cleared_width_ = width;
    cleared_stride_ = stride;
    cleared_height_ = rows;
  }
}

ProjectionStatus begin_frame(const geometry::PinholeCamera& camera,
                             const geometry::Pose3& T_part_camera, ProjectionMode mode,
                             double near_m, ProjectionBuffers& out, CameraFrame& frame) {
  const geometry::CameraIntrinsics& k = camera.intrinsics();
  const int w = std::clamp(k.width, 0, kMaxImageSide);
  const int h = std::clamp(k.height, 0, kMaxImageSide);
  out.resize(w, h, mode);
  out.valid = false;
  out.intrinsics = k;
  out.intrinsics.distortion = geometry::Distortion{};
  out.near_m = near_m;
  out.T_part_camera = T_part_camera;
  ProjectionStatus status = ProjectionStatus::kOk;
  if (k.width > kMaxImageSide || k.height > kMaxImageSide) {
    status = ProjectionStatus::kInvalidCamera;
  } else if (!geometry::is_valid_pose(T_part_camera, 1e-6)) {
    status = ProjectionStatus::kInvalidPose;
  }
  if (status != ProjectionStatus::kOk) {
    out.clear_to_no_hit();
    return status;
  }
  frame.init(k, T_part_camera, near_m);
  return status;
}

int setup_face(const CameraFrame& f, const CamVertex& a, const CamVertex& b, const CamVertex& c,
               const double* plane, double d_cam, std::int32_t face, RasterTriangle* out) {
  const int n = setup_triangle(f, a, b, c, plane, d_cam, face, out);
  if (n == 0) return 0;
  set_resolve(out[0].bary, f, a, b, c, out[0]);
  for (int i = 1; i < n; ++i) out[i].bary = out[0].bary;
  return n;
}

void transform_vertices(Isa isa, const float* x, const float* y, const float* z, std::size_t n,
                        const CameraFrame& frame, const CamVertexPlanes& out) {
  switch (isa) {
    case Isa::kAvx512:
      avx512::transform_vertices(x, y, z, n, frame.vt, out);
      return;
    case Isa::kAvx2:
      avx2::transform_vertices(x, y, z, n, frame.vt, out);
      return;
    case Isa::kSse2:
      break;
  }
  for (std::size_t i = 0; i < n; ++i) {
    const float p[3] = {x[i], y[i], z[i]};
    CamVertex v;
    frame.transform(p, v);
    out.set(i, v);
  }
}

void rasterize_batch(Isa isa, const RasterTriangle* tris, std::size_t n, const RasterTarget& t) {
  switch (isa) {
    case Isa::kAvx512:
      avx512::rasterize(tris, n, t);
      break;
    case Isa::kAvx2:
      avx2::rasterize(tris, n, t);
      break;
    case Isa::kSse2:
      sse2::rasterize(tris, n, t);
      break;
  }
}

void resolve_frame(Isa isa, const ZBuffer& zbuffer, const CameraFrame& frame,
                   const MeshTables& tables, ProjectionBuffers& out) {
  resolve_band(isa, zbuffer, frame, tables, out);
  out.valid = true;
}

void resolve_band(Isa isa, const ZBuffer& zbuffer, const CameraFrame& frame,
                  const MeshTables& tables, ProjectionBuffers& out) {
  ResolveOutput ro;
  ro.id = out.triangle_id.data();
  ro.depth = out.depth_m.data();
  switch (out.mode) {
    case ProjectionMode::kDepthOnly:
      ro.level = ResolveLevel::kDepth;
      break;
    case ProjectionMode::kSurface:
      ro.level = ResolveLevel::kSurface;
      break;
    case ProjectionMode::kSurfaceWithNormals:
      ro.level = ResolveLevel::kNormals;
      break;
  }
  if (ro.level != ResolveLevel::kDepth) {
    ro.px = out.point_x.data();
    ro.py = out.point_y.data();
    ro.pz = out.point_z.data();
    ro.b1 = out.bary1.data();
    ro.b2 = out.bary2.data();
  }
  if (ro.level == ResolveLevel::kNormals) {
    ro.nx = out.normal_x.data();
    ro.ny = out.normal_y.data();
    ro.nz = out.normal_z.data();
  }
  ResolveInput in;
  in.vertex_normals = tables.vertex_normals.data();
  switch (isa) {
    case Isa::kAvx512:
      avx512::resolve(zbuffer.target(), frame.resolve, in, ro);
      break;
    case Isa::kAvx2:
      avx2::resolve(zbuffer.target(), frame.resolve, in, ro);
      break;
    case Isa::kSse2:
      sse2::resolve(zbuffer.target(), frame.resolve, in, ro);
      break;
  }
}

}  // namespace cfrp::mapping::internal
