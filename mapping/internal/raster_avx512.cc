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

// 8 doubles per step, for the vertex transform.
struct Avx512Double {
  static constexpr int kLanes = 8;
  using V = __m512d;
  using Q = __m512i;
  using M = __mmask8;
  CFRP_AVX512 static V dset(double a) { return _mm512_set1_pd(a); }
  CFRP_AVX512 static V dload_f(const float* p) { return _mm512_cvtps_pd(_mm256_loadu_ps(p)); }
  CFRP_AVX512 static V dadd(V a, V b) { return _mm512_add_pd(a, b); }
  CFRP_AVX512 static V dsub(V a, V b) { return _mm512_sub_pd(a, b); }
  CFRP_AVX512 static V dmul(V a, V b) { return _mm512_mul_pd(a, b); }
  CFRP_AVX512 static V ddiv(V a, V b) { return _mm512_div_pd(a, b); }
  CFRP_AVX512 static M dge(V a, V b) { return _mm512_cmp_pd_mask(a, b, _CMP_GE_OQ); }
  CFRP_AVX512 static M dabs_le(V a, V b) { return _mm512_cmp_pd_mask(_mm512_abs_pd(a), b, _CMP_LE_OQ); }
  CFRP_AVX512 static M mand(M a, M b) { return static_cast<M>(a & b); }
  CFRP_AVX512 static Q round_i64(V a) { return _mm512_cvtpd_epi64(a); }
  CFRP_AVX512 static Q qset(std::int64_t a) { return _mm512_set1_epi64(a); }
  CFRP_AVX512 static Q qselect(M m, Q a, Q b) { return _mm512_mask_blend_epi64(m, a, b); }
  CFRP_AVX512 static M qlt(Q a, Q b) { return _mm512_cmplt_epi64_mask(a, b); }
  CFRP_AVX512 static M qgt(Q a, Q b) { return _mm512_cmpgt_epi64_mask(a, b); }
  CFRP_AVX512 static Q qor(Q a, Q b) { return _mm512_or_si512(a, b); }
  CFRP_AVX512 static void dstore(double* p, V v) { _mm512_storeu_pd(p, v); }
  CFRP_AVX512 static void qstore(std::int64_t* p, Q v) { _mm512_storeu_si512(p, v); }
  CFRP_AVX512 static void store_low32(std::uint32_t* p, Q v) {
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), _mm512_cvtepi64_epi32(v));
  }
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
  transform_vertices_impl<Avx512Double>(x, y, z, n, vt, out);
}

}  // namespace cfrp::mapping::internal::avx512
