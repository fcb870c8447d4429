// AVX2 kernels: 8 pixels per step. This file alone is compiled with -mavx2 -mfma
// -ffp-contract=off (mapping/CMakeLists.txt); it is only called after cpu_has_avx2_fma().
// See raster_kernels.inc.
#include <immintrin.h>

#include <cstdint>
#include <cstring>
#include <limits>

#include "mapping/internal/raster_setup.h"

#define CFRP_AVX2 __attribute__((target("avx2,fma")))

namespace cfrp::mapping::internal::avx2 {
namespace {

struct Avx2 {
  static constexpr int kLanes = 8;
  using F = __m256;
  using I = __m256i;
  CFRP_AVX2 static F fset(float a) { return _mm256_set1_ps(a); }
  CFRP_AVX2 static I iset(std::int32_t a) { return _mm256_set1_epi32(a); }
  CFRP_AVX2 static I iramp(std::int32_t a) {
    return _mm256_setr_epi32(0, a, 2 * a, 3 * a, 4 * a, 5 * a, 6 * a, 7 * a);
  }
  CFRP_AVX2 static I iota() { return _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7); }
  CFRP_AVX2 static F floadu(const float* p) { return _mm256_loadu_ps(p); }
  CFRP_AVX2 static void fstoreu(float* p, F v) { _mm256_storeu_ps(p, v); }
  CFRP_AVX2 static I iloadu(const std::int32_t* p) {
    return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
  }
  CFRP_AVX2 static void istoreu(std::int32_t* p, I v) {
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), v);
  }
  CFRP_AVX2 static F fadd(F a, F b) { return _mm256_add_ps(a, b); }
  CFRP_AVX2 static F fsub(F a, F b) { return _mm256_sub_ps(a, b); }
  CFRP_AVX2 static F fmul(F a, F b) { return _mm256_mul_ps(a, b); }
  CFRP_AVX2 static F fdiv(F a, F b) { return _mm256_div_ps(a, b); }
  CFRP_AVX2 static F fsqrt(F a) { return _mm256_sqrt_ps(a); }
  CFRP_AVX2 static F fcmpgt(F a, F b) { return _mm256_cmp_ps(a, b, _CMP_GT_OQ); }
  CFRP_AVX2 static F fand(F a, F b) { return _mm256_and_ps(a, b); }
  CFRP_AVX2 static F fandnot(F a, F b) { return _mm256_andnot_ps(a, b); }
  CFRP_AVX2 static I iand(I a, I b) { return _mm256_and_si256(a, b); }
  CFRP_AVX2 static I imask_of(F a) { return _mm256_castps_si256(a); }
  CFRP_AVX2 static I igather(const std::int32_t* base, I idx) {
    return _mm256_i32gather_epi32(base, idx, 4);
  }
  CFRP_AVX2 static I iadd(I a, I b) { return _mm256_add_epi32(a, b); }
  CFRP_AVX2 static I ior(I a, I b) { return _mm256_or_si256(a, b); }
  CFRP_AVX2 static I icmpgt(I a, I b) { return _mm256_cmpgt_epi32(a, b); }
  CFRP_AVX2 static I icmpeq(I a, I b) { return _mm256_cmpeq_epi32(a, b); }
  CFRP_AVX2 static F itof(I a) { return _mm256_cvtepi32_ps(a); }
  CFRP_AVX2 static F fmask_of(I a) { return _mm256_castsi256_ps(a); }
  CFRP_AVX2 static F fblend(F a, F b, F m) { return _mm256_blendv_ps(a, b, m); }
  CFRP_AVX2 static I iblend(I a, I b, F m) {
    return _mm256_castps_si256(
        _mm256_blendv_ps(_mm256_castsi256_ps(a), _mm256_castsi256_ps(b), m));
  }
  CFRP_AVX2 static void fstore_masked(float* p, F v, F m) { fstoreu(p, fblend(floadu(p), v, m)); }
  CFRP_AVX2 static void istore_masked(std::int32_t* p, I v, F m) {
    istoreu(p, iblend(iloadu(p), v, m));
  }
  using M = F;
  CFRP_AVX2 static M m_igt(I a, I b) { return fmask_of(icmpgt(a, b)); }
  CFRP_AVX2 static M m_fgt(F a, F b) { return fcmpgt(a, b); }
  CFRP_AVX2 static M m_in(I v, I lo, I hi) {
    return fandnot(fmask_of(ior(icmpgt(lo, v), icmpgt(v, hi))), fmask_of(iset(-1)));
  }
  CFRP_AVX2 static M m_and(M a, M b) { return fand(a, b); }
  CFRP_AVX2 static int movemask(F m) { return _mm256_movemask_ps(m); }
};

#include "mapping/internal/raster_kernels.inc"

}  // namespace

CFRP_AVX2 void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  rasterize_impl<Avx2>(tris, n, target);
}

CFRP_AVX2 void resolve(const RasterTarget& target, const ResolveFrame& frame,
                       const ResolveInput& input, const ResolveOutput& out) {
  resolve_impl<Avx2>(target, frame, input, out);
}

// Round to nearest (even) of |a| < 2^51 as int64, like cvtsd2si in the default rounding mode:
// adding 1.5 * 2^52 leaves the rounded integer in the low mantissa bits.
CFRP_AVX2 static __m256i round_to_i64(__m256d a) {
  const __m256d magic = _mm256_set1_pd(6755399441055744.0);
  return _mm256_sub_epi64(_mm256_castpd_si256(_mm256_add_pd(a, magic)),
                          _mm256_castpd_si256(magic));
}

// The low 32 bits of each 64-bit lane (values below 2^31), packed.
CFRP_AVX2 static __m128i low_halves(__m256i a) {
  const __m256i packed = _mm256_permutevar8x32_epi32(a, _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0));
  return _mm256_castsi256_si128(packed);
}

CFRP_AVX2 void transform_vertices(const float* x, const float* y, const float* z, std::size_t n,
                                  const VertexTransform& vt, const CamVertexPlanes& out) {
  __m256d r[3][3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r[i][j] = _mm256_set1_pd(vt.R[i][j]);
  }
  const __m256d t0 = _mm256_set1_pd(vt.t[0]), t1 = _mm256_set1_pd(vt.t[1]),
                t2 = _mm256_set1_pd(vt.t[2]);
  const __m256d fx = _mm256_set1_pd(vt.fx), fy = _mm256_set1_pd(vt.fy);
  const __m256d cx = _mm256_set1_pd(vt.cx), cy = _mm256_set1_pd(vt.cy);
  const __m256d near = _mm256_set1_pd(vt.near), one = _mm256_set1_pd(1.0);
  const __m256d guard = _mm256_set1_pd(kGuardBandPx);
  const __m256d scale = _mm256_set1_pd(static_cast<double>(kSubpixelScale));
  const __m256d abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffff));
  const __m256i xmax = _mm256_set1_epi64x(vt.xmax), ymax = _mm256_set1_epi64x(vt.ymax);
  const __m256i zero = _mm256_setzero_si256();
  for (std::size_t i = 0; i < n; i += 4) {
    const __m256d d0 = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(x + i)), t0);
    const __m256d d1 = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(y + i)), t1);
    const __m256d d2 = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(z + i)), t2);
    __m256d p[3];
    for (int k = 0; k < 3; ++k) {
      p[k] = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(r[0][k], d0), _mm256_mul_pd(r[1][k], d1)),
                           _mm256_mul_pd(r[2][k], d2));
    }
    const __m256i in_front = _mm256_castpd_si256(_mm256_cmp_pd(p[2], near, _CMP_GE_OQ));
    const __m256d iz = _mm256_div_pd(one, p[2]);
    const __m256d u = _mm256_add_pd(_mm256_mul_pd(_mm256_mul_pd(fx, p[0]), iz), cx);
    const __m256d w = _mm256_add_pd(_mm256_mul_pd(_mm256_mul_pd(fy, p[1]), iz), cy);
    const __m256i in_guard = _mm256_castpd_si256(
        _mm256_and_pd(_mm256_cmp_pd(_mm256_and_pd(u, abs_mask), guard, _CMP_LE_OQ),
                      _mm256_cmp_pd(_mm256_and_pd(w, abs_mask), guard, _CMP_LE_OQ)));
    const __m256i ok = _mm256_and_si256(in_front, in_guard);
    const __m256i X = _mm256_and_si256(ok, round_to_i64(_mm256_mul_pd(u, scale)));
    const __m256i Y = _mm256_and_si256(ok, round_to_i64(_mm256_mul_pd(w, scale)));
    __m256i code = _mm256_and_si256(_mm256_cmpgt_epi64(zero, X), _mm256_set1_epi64x(1));
    code = _mm256_or_si256(code, _mm256_and_si256(_mm256_cmpgt_epi64(X, xmax),
                                                  _mm256_set1_epi64x(2)));
    code = _mm256_or_si256(code, _mm256_and_si256(_mm256_cmpgt_epi64(zero, Y),
                                                  _mm256_set1_epi64x(4)));
    code = _mm256_or_si256(code, _mm256_and_si256(_mm256_cmpgt_epi64(Y, ymax),
                                                  _mm256_set1_epi64x(8)));
    code = _mm256_and_si256(ok, code);
    // in front: 0 in the guard band, else kOutsideGuard; behind the near plane: kBehindNear.
    const __m256i flags = _mm256_or_si256(
        _mm256_and_si256(in_front, _mm256_andnot_si256(in_guard, _mm256_set1_epi64x(kOutsideGuard))),
        _mm256_andnot_si256(in_front, _mm256_set1_epi64x(kBehindNear)));
    _mm256_storeu_pd(out.x + i, p[0]);
    _mm256_storeu_pd(out.y + i, p[1]);
    _mm256_storeu_pd(out.z + i, p[2]);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.X + i), X);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.Y + i), Y);
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.flags + i), low_halves(flags));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out.outcode + i), low_halves(code));
  }
}

}  // namespace cfrp::mapping::internal::avx2
