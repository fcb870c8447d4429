// Private to mapping/: the per-frame constants and per-triangle screen setup shared by the raster
// projector, its SIMD kernels and the baseline rasterizers (so all of them produce the same
// pixels).
//
// Screen space: fixed point with kSubpixelBits fractional bits; pixel (x, y) is sampled at
// (x << 8, y << 8). A triangle covers a sample when all three edge functions
//   E_ab(P) = dx (Py - ya) - dy (Px - xa),  (dx, dy) = b - a,
// are > 0, or = 0 on a top-left edge (dy < 0, or dy = 0 and dx > 0, with image y pointing down
// and the vertices ordered so that the signed area is positive). Shared edges are thus covered
// exactly once. Exact in int64: vertex coordinates are kept within kGuardBandPx by clipping.
//
// This header holds only plain data and declarations: the SIMD translation units include it and
// must not pull in inline code compiled for another instruction set.
#pragma once

#include <cstddef>
#include <cstdint>

namespace cfrp::mapping::internal {

constexpr int kSubpixelBits = 8;
constexpr std::int64_t kSubpixelScale = std::int64_t{1} << kSubpixelBits;
constexpr double kGuardBandPx = 1 << 20;  // |u|, |v| beyond this are clipped away
constexpr int kMaxClipTriangles = 8;      // fan triangles from one clipped triangle

// A mesh vertex in the camera frame, projected and snapped.
struct CamVertex {
  double p[3];           // camera frame (m)
  std::int64_t X, Y;     // fixed-point pixel position (valid when flags == 0)
  std::uint32_t flags;   // kBehindNear | kOutsideGuard
  std::uint32_t outcode; // beyond the sample grid: 1 left, 2 right, 4 above, 8 below (0 if flagged)
};
constexpr std::uint32_t kBehindNear = 1;
constexpr std::uint32_t kOutsideGuard = 2;

// CamVertex fields as planes (entry i of each is vertex i), as the SIMD transforms write them.
struct CamVertexPlanes {
  double* x = nullptr;
  double* y = nullptr;
  double* z = nullptr;
  std::int64_t* X = nullptr;
  std::int64_t* Y = nullptr;
  std::uint32_t* flags = nullptr;
  std::uint32_t* outcode = nullptr;

  CamVertex get(std::size_t i) const {
    return CamVertex{{x[i], y[i], z[i]}, X[i], Y[i], flags[i], outcode[i]};
  }
  void set(std::size_t i, const CamVertex& v) const {
    x[i] = v.p[0], y[i] = v.p[1], z[i] = v.p[2];
    X[i] = v.X, Y[i] = v.Y;
    flags[i] = v.flags, outcode[i] = v.outcode;
  }
};

// Per-frame constants of the vertex transform and snap (CameraFrame::transform, whose arithmetic
// the SIMD transforms repeat operation for operation): p_cam = R^T (p - t), X = round(256 u) with
// u = fx x / z + cx evaluated as (fx x) (1 / z) + cx, likewise Y.
struct VertexTransform {
  double R[3][3];
  double t[3];
  double fx, fy, cx, cy;
  double near;
  std::int64_t xmax, ymax;  // fixed-point position of the last sample column / row
};

// Per-frame barycentric constants of one rasterized face. Perspective-correct
// barycentrics are b_k = Z · L_k(u, v), with L_k linear in the pixel coordinates:
//   L_k(u, v) = a_k (u - uc) + (b_k (v - vc) + g_k),   k = 1, 2,
// around an integer pixel (uc, vc) near the face so that u - uc, v - vc are exact in float.
// From b_k = (r · c_k) / (r · N) with c_1 = P2 × P0, c_2 = P0 × P1 (camera-frame vertices),
// r = ((u-cx)/fx, (v-cy)/fy, 1) and r · N = D / Z, D = P0 · (P1 × P2).
struct ResolveTriangle {
  float uc, vc;
  float a1, b1, g1;
  float a2, b2, g2;
};

// One triangle ready for scan conversion.
struct RasterTriangle {
  std::int64_t x[3], y[3];  // fixed-point pixel coordinates, positive signed area
  // Inverse depth 1/Z = w_a (u - uc) + (w_b (v - vc) + w_c), u, v in pixels, around the
  // reference pixel (uc, vc) = (bary.uc, bary.vc).
  float w_a, w_b, w_c;
  std::int32_t id;          // face index (written to the z-buffer)
  std::int32_t row_begin, row_end;  // pixel rows [begin, end), clipped to the image
  ResolveTriangle bary;     // L1, L2 are written to the z-buffer with 1/Z
};

// The internal z-buffer of one band of image rows [row0, row0 + rows): inverse depth (0 = empty;
// larger = closer), face id and the two barycentric numerators L1 = b1/Z, L2 = b2/Z of the
// closest face. Image row y is held at (y - row0) · stride (stride ≥ width + 16, so a SIMD group
// starting at any column stays in the row's storage). The kernels draw and resolve only the
// band's rows, so a frame is done band by band with a z-buffer small enough to stay in cache.
struct RasterTarget {
  float* w = nullptr;
  std::int32_t* id = nullptr;
  float* l1 = nullptr;
  float* l2 = nullptr;
  int stride = 0;
  int width = 0;
  int height = 0;  // of the image
  int row0 = 0;    // first image row of the band
  int rows = 0;    // rows of the band
};

// Per-frame constants of the resolve pass: the ray of pixel (u, v) in the part frame is
// o + Z (d0 + u du + v dv), Z = camera depth.
struct ResolveFrame {
  float o[3], d0[3], du[3], dv[3];
};

enum class ResolveLevel : int { kDepth = 0, kSurface = 1, kNormals = 2 };

struct ResolveOutput {
  std::int32_t* id = nullptr;
  float* depth = nullptr;
  float* px = nullptr;
  float* py = nullptr;
  float* pz = nullptr;
  float* b1 = nullptr;
  float* b2 = nullptr;
  float* nx = nullptr;
  float* ny = nullptr;
  float* nz = nullptr;
  ResolveLevel level = ResolveLevel::kDepth;
};

struct ResolveInput {
  const float* vertex_normals = nullptr;  // 9 floats per face: n0, n1, n2 (kNormals only)
};

// SIMD kernels (raster_sse2.cc, raster_avx2.cc, raster_avx512.cc); identical results bit for bit.
namespace sse2 {
void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target);
void resolve(const RasterTarget& target, const ResolveFrame& frame, const ResolveInput& input,
             const ResolveOutput& out);
}  // namespace sse2
namespace avx2 {
void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target);
void resolve(const RasterTarget& target, const ResolveFrame& frame, const ResolveInput& input,
             const ResolveOutput& out);
}  // namespace avx2
namespace avx512 {
void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target);
void resolve(const RasterTarget& target, const ResolveFrame& frame, const ResolveInput& input,
             const ResolveOutput& out);
}  // namespace avx512
// Scalar scanline (one pixel at a time), for the scanline-all baseline.
namespace scalar {
void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target);
}  // namespace scalar

// Vertex transforms (the same results as CameraFrame::transform, bit for bit): points
// (x[i], y[i], z[i]), i < n, to entry i of `out`. Whole SIMD groups are read and written: the
// inputs and `out` must hold n rounded up to 8 entries.
namespace avx2 {
void transform_vertices(const float* x, const float* y, const float* z, std::size_t n,
                        const VertexTransform& vt, const CamVertexPlanes& out);
}  // namespace avx2
namespace avx512 {
void transform_vertices(const float* x, const float* y, const float* z, std::size_t n,
                        const VertexTransform& vt, const CamVertexPlanes& out);
}  // namespace avx512

enum class Isa { kSse2, kAvx2, kAvx512 };
bool cpu_has_avx2_fma();
bool cpu_has_avx512();  // AVX-512 F and DQ

}  // namespace cfrp::mapping::internal
