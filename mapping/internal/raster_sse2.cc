// SSE2 kernels (the x86-64 baseline): 4 pixels per step. See raster_kernels.inc.
#include <emmintrin.h>

#include <cstdint>
#include <cstring>
#include <limits>

#include "mapping/internal/raster_setup.h"

namespace cfrp::mapping::internal::sse2 {
namespace {

struct Sse2 {
  static constexpr int kLanes = 4;
  using F = __m128;
  using I = __m128i;
  static F fset(float a) { return _mm_set1_ps(a); }
  static I iset(std::int32_t a) { return _mm_set1_epi32(a); }
  static I iramp(std::int32_t a) { return _mm_setr_epi32(0, a, 2 * a, 3 * a); }
  static I iota() { return _mm_setr_epi32(0, 1, 2, 3); }
  static F floadu(const float* p) { return _mm_loadu_ps(p); }
  static void fstoreu(float* p, F v) { _mm_storeu_ps(p, v); }
  static I iloadu(const std::int32_t* p) { return _mm_loadu_si128(reinterpret_cast<const __m128i*>(p)); }
  static void istoreu(std::int32_t* p, I v) { _mm_storeu_si128(reinterpret_cast<__m128i*>(p), v); }
  static F fadd(F a, F b) { return _mm_add_ps(a, b); }
  static F fsub(F a, F b) { return _mm_sub_ps(a, b); }
  static F fmul(F a, F b) { return _mm_mul_ps(a, b); }
  static F fdiv(F a, F b) { return _mm_div_ps(a, b); }
  static F fsqrt(F a) { return _mm_sqrt_ps(a); }
  static F fcmpgt(F a, F b) { return _mm_cmpgt_ps(a, b); }
  static F fand(F a, F b) { return _mm_and_ps(a, b); }
  static F fandnot(F a, F b) { return _mm_andnot_ps(a, b); }
  static I iand(I a, I b) { return _mm_and_si128(a, b); }
  static I imask_of(F a) { return _mm_castps_si128(a); }
  static I igather(const std::int32_t* base, I idx) {
    alignas(16) std::int32_t i[4];
    _mm_store_si128(reinterpret_cast<__m128i*>(i), idx);
    return _mm_setr_epi32(base[i[0]], base[i[1]], base[i[2]], base[i[3]]);
  }
  static I iadd(I a, I b) { return _mm_add_epi32(a, b); }
  static I ior(I a, I b) { return _mm_or_si128(a, b); }
  static I icmpgt(I a, I b) { return _mm_cmpgt_epi32(a, b); }
  static I icmpeq(I a, I b) { return _mm_cmpeq_epi32(a, b); }
  static F itof(I a) { return _mm_cvtepi32_ps(a); }
  static F fmask_of(I a) { return _mm_castsi128_ps(a); }
  static F fblend(F a, F b, F m) { return _mm_or_ps(_mm_andnot_ps(m, a), _mm_and_ps(m, b)); }
  static I iblend(I a, I b, F m) {
    const I mi = _mm_castps_si128(m);
    return _mm_or_si128(_mm_andnot_si128(mi, a), _mm_and_si128(mi, b));
  }
  static void fstore_masked(float* p, F v, F m) { fstoreu(p, fblend(floadu(p), v, m)); }
  static void istore_masked(std::int32_t* p, I v, F m) { istoreu(p, iblend(iloadu(p), v, m)); }
  using M = F;
  static M m_igt(I a, I b) { return fmask_of(icmpgt(a, b)); }
  static M m_fgt(F a, F b) { return fcmpgt(a, b); }
  static M m_in(I v, I lo, I hi) {
    return fandnot(fmask_of(ior(icmpgt(lo, v), icmpgt(v, hi))), fmask_of(iset(-1)));
  }
  static M m_and(M a, M b) { return fand(a, b); }
  static int movemask(F m) { return _mm_movemask_ps(m); }
};

#include "mapping/internal/raster_kernels.inc"

}  // namespace

void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  rasterize_impl<Sse2>(tris, n, target);
}

void resolve(const RasterTarget& target, const ResolveFrame& frame, const ResolveInput& input,
             const ResolveOutput& out) {
  resolve_impl<Sse2>(target, frame, input, out);
}

}  // namespace cfrp::mapping::internal::sse2
