// AVX-512 kernels (F + DQ): 16 pixels per step. This file alone is compiled with
// -mavx512f -mavx512dq -ffp-contract=off (mapping/CMakeLists.txt); it is only called after
// cpu_has_avx512(). Masks are kept as vectors (all ones / zeros per lane) so the shared
// kernels in raster_kernels.inc run unchanged, with results identical to SSE2 and AVX2.
// GCC 12's AVX-512 headers trip -Wmaybe-uninitialized on their own _mm512_undefined_*()
// placeholders (a known false positive); silenced for this file only.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include <cstdint>
#include <cstring>
#include <limits>

#include "mapping/internal/raster_setup.h"

#define CFRP_AVX512 __attribute__((target("avx512f,avx512dq")))

namespace cfrp::mapping::internal::avx512 {
namespace {

struct Avx512 {
  static constexpr int kLanes = 16;
  using F = __m512;
  using I = __m512i;
  CFRP_AVX512 static __mmask16 k(F m) { return _mm512_movepi32_mask(_mm512_castps_si512(m)); }
  CFRP_AVX512 static F from_k(__mmask16 m) { return _mm512_castsi512_ps(_mm512_movm_epi32(m)); }
  CFRP_AVX512 static F fset(float a) { return _mm512_set1_ps(a); }
  CFRP_AVX512 static I iset(std::int32_t a) { return _mm512_set1_epi32(a); }
  CFRP_AVX512 static I iramp(std::int32_t a) {
    return _mm512_mullo_epi32(iota(), _mm512_set1_epi32(a));
  }
  CFRP_AVX512 static I iota() {
    return _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  }
  CFRP_AVX512 static F floadu(const float* p) { return _mm512_loadu_ps(p); }
  CFRP_AVX512 static void fstoreu(float* p, F v) { _mm512_storeu_ps(p, v); }
  CFRP_AVX512 static I iloadu(const std::int32_t* p) { return _mm512_loadu_si512(p); }
  CFRP_AVX512 static void istoreu(std::int32_t* p, I v) { _mm512_storeu_si512(p, v); }
  CFRP_AVX512 static F fadd(F a, F b) { return _mm512_add_ps(a, b); }
  CFRP_AVX512 static F fsub(F a, F b) { return _mm512_sub_ps(a, b); }
  CFRP_AVX512 static F fmul(F a, F b) { return _mm512_mul_ps(a, b); }
  CFRP_AVX512 static F fdiv(F a, F b) { return _mm512_div_ps(a, b); }
  CFRP_AVX512 static F fsqrt(F a) { return _mm512_sqrt_ps(a); }
  CFRP_AVX512 static F fcmpgt(F a, F b) { return from_k(_mm512_cmp_ps_mask(a, b, _CMP_GT_OQ)); }
  CFRP_AVX512 static F fand(F a, F b) { return _mm512_and_ps(a, b); }
  CFRP_AVX512 static F fandnot(F a, F b) { return _mm512_andnot_ps(a, b); }
  CFRP_AVX512 static I iand(I a, I b) { return _mm512_and_si512(a, b); }
  CFRP_AVX512 static I imask_of(F a) { return _mm512_castps_si512(a); }
  CFRP_AVX512 static I igather(const std::int32_t* base, I idx) {
    return _mm512_i32gather_epi32(idx, base, 4);
  }
  CFRP_AVX512 static I iadd(I a, I b) { return _mm512_add_epi32(a, b); }
  CFRP_AVX512 static I ior(I a, I b) { return _mm512_or_si512(a, b); }
  CFRP_AVX512 static I icmpgt(I a, I b) {
    return _mm512_movm_epi32(_mm512_cmpgt_epi32_mask(a, b));
  }
  CFRP_AVX512 static I icmpeq(I a, I b) {
    return _mm512_movm_epi32(_mm512_cmpeq_epi32_mask(a, b));
  }
  CFRP_AVX512 static F itof(I a) { return _mm512_cvtepi32_ps(a); }
  CFRP_AVX512 static F fmask_of(I a) { return _mm512_castsi512_ps(a); }
  CFRP_AVX512 static F fblend(F a, F b, F m) { return _mm512_mask_blend_ps(k(m), a, b); }
  CFRP_AVX512 static I iblend(I a, I b, F m) { return _mm512_mask_blend_epi32(k(m), a, b); }
  // The raster pass keeps its lane masks in mask registers.
  using M = __mmask16;
  CFRP_AVX512 static M m_igt(I a, I b) { return _mm512_cmpgt_epi32_mask(a, b); }
  CFRP_AVX512 static M m_fgt(F a, F b) { return _mm512_cmp_ps_mask(a, b, _CMP_GT_OQ); }
  CFRP_AVX512 static M m_in(I v, I lo, I hi) {
    return _mm512_mask_cmple_epi32_mask(_mm512_cmple_epi32_mask(lo, v), v, hi);
  }
  CFRP_AVX512 static M m_and(M a, M b) { return static_cast<M>(a & b); }
  CFRP_AVX512 static void fstore_masked(float* p, F v, M m) { _mm512_mask_storeu_ps(p, m, v); }
  CFRP_AVX512 static void istore_masked(std::int32_t* p, I v, M m) {
    _mm512_mask_storeu_epi32(p, m, v);
  }
  CFRP_AVX512 static int movemask(F m) { return static_cast<int>(k(m)); }
};

#include "mapping/internal/raster_kernels.inc"

}  // namespace

CFRP_AVX512 void rasterize(const RasterTriangle* tris, std::size_t n,
                           const RasterTarget& target) {
  rasterize_impl<Avx512>(tris, n, target);
}

CFRP_AVX512 void resolve(const RasterTarget& target, const ResolveFrame& frame,
                         const ResolveInput& input, const ResolveOutput& out) {
  resolve_impl<Avx512>(target, frame, input, out);
}

CFRP_AVX512 void transform_vertices(const float* x, const float* y, const float* z, std::size_t n,
                                    const VertexTransform& vt, const CamVertexPlanes& out) {
  __m512d r[3][3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r[i][j] = _mm512_set1_pd(vt.R[i][j]);
  }
  const __m512d t0 = _mm512_set1_pd(vt.t[0]), t1 = _mm512_set1_pd(vt.t[1]),
                t2 = _mm512_set1_pd(vt.t[2]);
  const __m512d fx = _mm512_set1_pd(vt.fx), fy = _mm512_set1_pd(vt.fy);
  const __m512d cx = _mm512_set1_pd(vt.cx), cy = _mm512_set1_pd(vt.cy);
  const __m512d near = _mm512_set1_pd(vt.near), one = _mm512_set1_pd(1.0);
  const __m512d guard = _mm512_set1_pd(kGuardBandPx);
  const __m512d scale = _mm512_set1_pd(static_cast<double>(kSubpixelScale));
  const __m512i xmax = _mm512_set1_epi64(vt.xmax), ymax = _mm512_set1_epi64(vt.ymax);
  const __m512i zero = _mm512_setzero_si512();
  for (std::size_t i = 0; i < n; i += 8) {
    const __m512d d0 = _mm512_sub_pd(_mm512_cvtps_pd(_mm256_loadu_ps(x + i)), t0);
    const __m512d d1 = _mm512_sub_pd(_mm512_cvtps_pd(_mm256_loadu_ps(y + i)), t1);
    const __m512d d2 = _mm512_sub_pd(_mm512_cvtps_pd(_mm256_loadu_ps(z + i)), t2);
    __m512d p[3];
    for (int k = 0; k < 3; ++k) {
      p[k] = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(r[0][k], d0), _mm512_mul_pd(r[1][k], d1)),
                           _mm512_mul_pd(r[2][k], d2));
    }
    const __mmask8 in_front = _mm512_cmp_pd_mask(p[2], near, _CMP_GE_OQ);
    const __m512d iz = _mm512_div_pd(one, p[2]);
    const __m512d u = _mm512_add_pd(_mm512_mul_pd(_mm512_mul_pd(fx, p[0]), iz), cx);
    const __m512d w = _mm512_add_pd(_mm512_mul_pd(_mm512_mul_pd(fy, p[1]), iz), cy);
    const __mmask8 in_guard =
        _mm512_cmp_pd_mask(_mm512_abs_pd(u), guard, _CMP_LE_OQ) &
        _mm512_cmp_pd_mask(_mm512_abs_pd(w), guard, _CMP_LE_OQ);
    const __mmask8 ok = in_front & in_guard;
    const __m512i X = _mm512_maskz_cvtpd_epi64(ok, _mm512_mul_pd(u, scale));
    const __m512i Y = _mm512_maskz_cvtpd_epi64(ok, _mm512_mul_pd(w, scale));
    const __m512i one64 = _mm512_set1_epi64(1);
    __m512i code = _mm512_maskz_mov_epi64(_mm512_cmplt_epi64_mask(X, zero), one64);
    code = _mm512_mask_or_epi64(code, _mm512_cmpgt_epi64_mask(X, xmax), code,
                                _mm512_set1_epi64(2));
    code = _mm512_mask_or_epi64(code, _mm512_cmplt_epi64_mask(Y, zero), code,
                                _mm512_set1_epi64(4));
    code = _mm512_mask_or_epi64(code, _mm512_cmpgt_epi64_mask(Y, ymax), code,
                                _mm512_set1_epi64(8));
    code = _mm512_maskz_mov_epi64(ok, code);
    const __m512i flags = _mm512_mask_blend_epi64(
        in_front, _mm512_set1_epi64(kBehindNear),
        _mm512_maskz_mov_epi64(static_cast<__mmask8>(~in_guard), _mm512_set1_epi64(kOutsideGuard)));
    _mm512_storeu_pd(out.x + i, p[0]);
    _mm512_storeu_pd(out.y + i, p[1]);
    _mm512_storeu_pd(out.z + i, p[2]);
    _mm512_storeu_si512(out.X + i, X);
    _mm512_storeu_si512(out.Y + i, Y);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.flags + i), _mm512_cvtepi64_epi32(flags));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.outcode + i), _mm512_cvtepi64_epi32(code));
  }
}

}  // namespace cfrp::mapping::internal::avx512
