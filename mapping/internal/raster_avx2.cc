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

// 4 doubles per step, for the vertex transform (masks as all-ones lanes).
struct Avx2Double {
  static constexpr int kLanes = 4;
  using V = __m256d;
  using Q = __m256i;
  using M = __m256i;
  CFRP_AVX2 static V dset(double a) { return _mm256_set1_pd(a); }
  CFRP_AVX2 static V dload_f(const float* p) { return _mm256_cvtps_pd(_mm_loadu_ps(p)); }
  CFRP_AVX2 static V dadd(V a, V b) { return _mm256_add_pd(a, b); }
  CFRP_AVX2 static V dsub(V a, V b) { return _mm256_sub_pd(a, b); }
  CFRP_AVX2 static V dmul(V a, V b) { return _mm256_mul_pd(a, b); }
  CFRP_AVX2 static V ddiv(V a, V b) { return _mm256_div_pd(a, b); }
  CFRP_AVX2 static M dge(V a, V b) { return _mm256_castpd_si256(_mm256_cmp_pd(a, b, _CMP_GE_OQ)); }
  CFRP_AVX2 static M dabs_le(V a, V b) {
    const V abs = _mm256_and_pd(a, _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffff)));
    return _mm256_castpd_si256(_mm256_cmp_pd(abs, b, _CMP_LE_OQ));
  }
  CFRP_AVX2 static M mand(M a, M b) { return _mm256_and_si256(a, b); }
  // Adding 1.5 · 2^52 leaves the rounded integer in the low mantissa bits.
  CFRP_AVX2 static Q round_i64(V a) {
    const V magic = _mm256_set1_pd(6755399441055744.0);
    return _mm256_sub_epi64(_mm256_castpd_si256(_mm256_add_pd(a, magic)),
                            _mm256_castpd_si256(magic));
  }
  CFRP_AVX2 static Q qset(std::int64_t a) { return _mm256_set1_epi64x(a); }
  CFRP_AVX2 static Q qselect(M m, Q a, Q b) { return _mm256_blendv_epi8(a, b, m); }
  CFRP_AVX2 static M qlt(Q a, Q b) { return _mm256_cmpgt_epi64(b, a); }
  CFRP_AVX2 static M qgt(Q a, Q b) { return _mm256_cmpgt_epi64(a, b); }
  CFRP_AVX2 static Q qor(Q a, Q b) { return _mm256_or_si256(a, b); }
  CFRP_AVX2 static void dstore(double* p, V v) { _mm256_storeu_pd(p, v); }
  CFRP_AVX2 static void qstore(std::int64_t* p, Q v) {
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), v);
  }
  CFRP_AVX2 static void store_low32(std::uint32_t* p, Q v) {
    const __m256i packed = _mm256_permutevar8x32_epi32(v, _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(p), _mm256_castsi256_si128(packed));
  }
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

CFRP_AVX2 void transform_vertices(const float* x, const float* y, const float* z, std::size_t n,
                                  const VertexTransform& vt, const CamVertexPlanes& out) {
  transform_vertices_impl<Avx2Double>(x, y, z, n, vt, out);
}

}  // namespace cfrp::mapping::internal::avx2
