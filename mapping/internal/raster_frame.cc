#include "mapping/internal/raster_frame.h"

#include <emmintrin.h>

#include <algorithm>
#include <cmath>
#include <utility>

namespace cfrp::mapping::internal {
namespace {

// floor(a / 256) and ceil(a / 256) for any sign (arithmetic shift is floor in C++20).
std::int64_t floor_px(std::int64_t a) { return a >> kSubpixelBits; }
std::int64_t ceil_px(std::int64_t a) { return (a + kSubpixelScale - 1) >> kSubpixelBits; }

// Emits the triangle with snapped vertices (X[i], Y[i]) in mesh order. A front-facing triangle
// has negative signed area in the y-down image; it is reordered to positive area. Zero or
// positive area (a sliver whose snapped orientation flipped) covers no sample consistently with
// its neighbours and is dropped.
int emit_2d(const CameraFrame& f, const std::int64_t* X, const std::int64_t* Y, std::int32_t id,
            RasterTriangle* out) {
  const std::int64_t area = (X[1] - X[0]) * (Y[2] - Y[0]) - (X[2] - X[0]) * (Y[1] - Y[0]);
  if (area >= 0) return 0;
  const std::int64_t ymin = std::min({Y[0], Y[1], Y[2]});
  const std::int64_t ymax = std::max({Y[0], Y[1], Y[2]});
  const std::int64_t xmin = std::min({X[0], X[1], X[2]});
  const std::int64_t xmax = std::max({X[0], X[1], X[2]});
  const std::int64_t row_begin = std::max<std::int64_t>(0, ceil_px(ymin));
  const std::int64_t row_end = std::min<std::int64_t>(f.height, floor_px(ymax) + 1);
  if (row_begin >= row_end) return 0;
  const std::int64_t col_begin = std::max<std::int64_t>(0, ceil_px(xmin));
  const std::int64_t col_last = std::min<std::int64_t>(f.width - 1, floor_px(xmax));
  if (col_begin > col_last) return 0;
  RasterTriangle& t = *out;
  // Swap vertices 1 and 2: positive area.
  t.x[0] = X[0], t.y[0] = Y[0];
  t.x[1] = X[2], t.y[1] = Y[2];
  t.x[2] = X[1], t.y[2] = Y[1];
  t.id = id;
  t.row_begin = static_cast<std::int32_t>(row_begin);
  t.row_end = static_cast<std::int32_t>(row_end);
  return 1;
}

struct ClipVertex {
  double p[3];
};

bool lex_less(const ClipVertex& a, const ClipVertex& b) {
  if (a.p[0] != b.p[0]) return a.p[0] < b.p[0];
  if (a.p[1] != b.p[1]) return a.p[1] < b.p[1];
  return a.p[2] < b.p[2];
}

// Sutherland–Hodgman against k · p + k3 ≥ 0. The intersection of an edge is computed from its
// lexicographically smaller endpoint, so both triangles sharing an edge get the same vertex.
int clip_polygon(const ClipVertex* in, int n, const double* k, ClipVertex* out) {
  auto dist = [k](const ClipVertex& v) {
    return k[0] * v.p[0] + k[1] * v.p[1] + k[2] * v.p[2] + k[3];
  };
  int m = 0;
  for (int i = 0; i < n; ++i) {
    const ClipVertex& a = in[i];
    const ClipVertex& b = in[(i + 1) % n];
    const double da = dist(a), db = dist(b);
    const bool ina = da >= 0, inb = db >= 0;
    if (ina) out[m++] = a;
    if (ina != inb) {
      const bool a_first = lex_less(a, b);
      const ClipVertex& s = a_first ? a : b;
      const ClipVertex& e = a_first ? b : a;
      const double ds = a_first ? da : db, de = a_first ? db : da;
      const double tt = ds / (ds - de);
      ClipVertex r;
      for (int c = 0; c < 3; ++c) r.p[c] = s.p[c] + tt * (e.p[c] - s.p[c]);
      out[m++] = r;
    }
  }
  return m;
}

// Snapped screen triangles of one face (clipped when a vertex is behind the near plane or
// outside the guard band); the inverse-depth plane is filled in by the caller.
int setup_geometry(const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                   const CamVertex& c, std::int32_t id, RasterTriangle* out) {
  if ((a.flags | b.flags | c.flags) == 0) {
    const std::int64_t X[3] = {a.X, b.X, c.X};
    const std::int64_t Y[3] = {a.Y, b.Y, c.Y};
    return emit_2d(f, X, Y, id, out);
  }

  // Clip against Z ≥ near and the guard band (half of it, so clipped vertices snap safely).
  const double g = 0.5 * kGuardBandPx;
  const double planes[5][4] = {
      {0, 0, 1, -f.near},
      {f.fx, 0, f.cx + g, 0},
      {-f.fx, 0, g - f.cx, 0},
      {0, f.fy, f.cy + g, 0},
      {0, -f.fy, g - f.cy, 0},
  };
  ClipVertex buf_a[16], buf_b[16];
  const CamVertex* src[3] = {&a, &b, &c};
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) buf_a[i].p[k] = src[i]->p[k];
  }
  int n = 3;
  ClipVertex* cur = buf_a;
  ClipVertex* nxt = buf_b;
  for (const auto& pl : planes) {
    n = clip_polygon(cur, n, pl, nxt);
    std::swap(cur, nxt);
    if (n < 3) return 0;
  }
  std::int64_t X[16], Y[16];
  for (int i = 0; i < n; ++i) {
    CamVertex v;
    for (int k = 0; k < 3; ++k) v.p[k] = cur[i].p[k];
    // A vertex on the near plane may round just below it: project it at Z = near.
    if (v.p[2] < f.near) v.p[2] = f.near;
    f.snap(v);
    if (v.flags != 0) return 0;  // not reachable for finite input
    X[i] = v.X;
    Y[i] = v.Y;
  }
  int emitted = 0;
  for (int i = 1; i + 1 < n && emitted < kMaxClipTriangles; ++i) {
    const std::int64_t tx[3] = {X[0], X[i], X[i + 1]};
    const std::int64_t ty[3] = {Y[0], Y[i], Y[i + 1]};
    emitted += emit_2d(f, tx, ty, id, out + emitted);
  }
  return emitted;
}

}  // namespace

void CameraFrame::init(const geometry::CameraIntrinsics& k, const geometry::Pose3& T_part_camera,
                       double near_m) {
  const Eigen::Matrix3d Rm = T_part_camera.linear();
  const Eigen::Vector3d tv = T_part_camera.translation();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) R[i][j] = Rm(i, j);
    t[i] = tv[i];
  }
  fx = k.fx, fy = k.fy, cx = k.cx, cy = k.cy;
  inv_fx = 1.0 / fx;
  inv_fy = 1.0 / fy;
  width = k.width, height = k.height;
  near = near_m;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) vt.R[i][j] = R[i][j];
    vt.t[i] = t[i];
  }
  vt.fx = fx, vt.fy = fy, vt.cx = cx, vt.cy = cy;
  vt.near = near;
  vt.xmax = std::int64_t{width - 1} * kSubpixelScale;
  vt.ymax = std::int64_t{height - 1} * kSubpixelScale;
  const Eigen::Vector3d d0 = Rm * Eigen::Vector3d(-cx / fx, -cy / fy, 1.0);
  const Eigen::Vector3d du = Rm.col(0) / fx;
  const Eigen::Vector3d dv = Rm.col(1) / fy;
  for (int i = 0; i < 3; ++i) {
    resolve.o[i] = static_cast<float>(tv[i]);
    resolve.d0[i] = static_cast<float>(d0[i]);
    resolve.du[i] = static_cast<float>(du[i]);
    resolve.dv[i] = static_cast<float>(dv[i]);
  }
}

void CameraFrame::snap(CamVertex& v) const {
  v.flags = 0;
  v.outcode = 0;
  v.X = v.Y = 0;
  if (!(v.p[2] >= near)) {
    v.flags = kBehindNear;
    return;
  }
  const double iz = 1.0 / v.p[2];  // one division per vertex
  const double u = fx * v.p[0] * iz + cx;
  const double w = fy * v.p[1] * iz + cy;
  if (!(std::abs(u) <= kGuardBandPx && std::abs(w) <= kGuardBandPx)) {
    v.flags = kOutsideGuard;
    return;
  }
  // Round to nearest (cvtsd2si in the default rounding mode; llrint without the libm call).
  v.X = _mm_cvtsd_si64(_mm_set_sd(u * static_cast<double>(kSubpixelScale)));
  v.Y = _mm_cvtsd_si64(_mm_set_sd(w * static_cast<double>(kSubpixelScale)));
  v.outcode = (v.X < 0 ? 1u : 0u) | (v.X > vt.xmax ? 2u : 0u) | (v.Y < 0 ? 4u : 0u) |
              (v.Y > vt.ymax ? 8u : 0u);
}



void reference_pixel(const CameraFrame& f, const RasterTriangle& t, double& uc, double& vc) {
  uc = static_cast<double>(
      std::clamp<std::int64_t>((t.x[0] + kSubpixelScale / 2) >> kSubpixelBits, 0, f.width - 1));
  vc = static_cast<double>(
      std::clamp<std::int64_t>((t.y[0] + kSubpixelScale / 2) >> kSubpixelBits, 0, f.height - 1));
}

int setup_triangle(const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                   const CamVertex& c, const double* plane, double d_cam, std::int32_t id,
                   RasterTriangle* out) {
  const int emitted = setup_geometry(f, a, b, c, id, out);
  if (emitted == 0) return 0;
  // Inverse depth plane: n_cam · (Z r) = d_cam with r = ((u-cx)/fx, (v-cy)/fy, 1), so
  // 1/Z = (n_cam · r) / d_cam, written around the reference pixel (uc, vc) as
  // w_a (u - uc) + w_b (v - vc) + w_c: the float terms stay small where the face is seen at a
  // grazing angle (large w_a, w_b), so 1/Z keeps its precision there.
  double n_cam[3];
  for (int j = 0; j < 3; ++j) {
    n_cam[j] = f.R[0][j] * plane[0] + f.R[1][j] * plane[1] + f.R[2][j] * plane[2];
  }
  const double inv = 1.0 / d_cam;
  const double nu = n_cam[0] * f.inv_fx, nv = n_cam[1] * f.inv_fy;
  double uc, vc;
  reference_pixel(f, out[0], uc, vc);
  const float wa = static_cast<float>(nu * inv);
  const float wb = static_cast<float>(nv * inv);
  const float wc = static_cast<float>((n_cam[2] + nu * (uc - f.cx) + nv * (vc - f.cy)) * inv);
  for (int i = 0; i < emitted; ++i) {
    out[i].w_a = wa;
    out[i].w_b = wb;
    out[i].w_c = wc;
  }
  return emitted;
}

}  // namespace cfrp::mapping::internal
