// Scalar scan conversion (one pixel per step) for the scanline-all baseline, plus the CPU
// feature check. Same arithmetic as the SIMD kernels. See raster_kernels.inc.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#include "mapping/internal/raster_setup.h"

namespace cfrp::mapping::internal {

bool cpu_has_avx2_fma() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq");
}

namespace scalar {
namespace {

struct Scalar {
  static constexpr int kLanes = 1;
  using F = float;
  using I = std::int32_t;
  static std::uint32_t bits(float a) {
    std::uint32_t b;
    std::memcpy(&b, &a, 4);
    return b;
  }
  static float from_bits(std::uint32_t b) {
    float a;
    std::memcpy(&a, &b, 4);
    return a;
  }
  static F fset(float a) { return a; }
  static I iset(std::int32_t a) { return a; }
  static I iramp(std::int32_t) { return 0; }
  static I iota() { return 0; }
  static F floadu(const float* p) { return *p; }
  static void fstoreu(float* p, F v) { *p = v; }
  static I iloadu(const std::int32_t* p) { return *p; }
  static void istoreu(std::int32_t* p, I v) { *p = v; }
  static F fadd(F a, F b) { return a + b; }
  static F fsub(F a, F b) { return a - b; }
  static F fmul(F a, F b) { return a * b; }
  static F fdiv(F a, F b) { return a / b; }
  static F fsqrt(F a) { return std::sqrt(a); }
  static F fcmpgt(F a, F b) { return from_bits(a > b ? ~0u : 0u); }
  static F fand(F a, F b) { return from_bits(bits(a) & bits(b)); }
  static F fandnot(F a, F b) { return from_bits(~bits(a) & bits(b)); }
  static I iand(I a, I b) { return a & b; }
  static I imask_of(F a) { return static_cast<I>(bits(a)); }
  static I igather(const std::int32_t* base, I idx) { return base[idx]; }
  static I iadd(I a, I b) { return a + b; }
  static I ior(I a, I b) { return a | b; }
  static I icmpgt(I a, I b) { return a > b ? -1 : 0; }
  static I icmpeq(I a, I b) { return a == b ? -1 : 0; }
  static F itof(I a) { return static_cast<float>(a); }
  static F fmask_of(I a) { return from_bits(static_cast<std::uint32_t>(a)); }
  static F fblend(F a, F b, F m) { return bits(m) != 0 ? b : a; }
  static I iblend(I a, I b, F m) { return bits(m) != 0 ? b : a; }
  static void fstore_masked(float* p, F v, F m) {
    if (bits(m) != 0) *p = v;
  }
  static void istore_masked(std::int32_t* p, I v, F m) {
    if (bits(m) != 0) *p = v;
  }
  using M = F;
  static M m_igt(I a, I b) { return fmask_of(icmpgt(a, b)); }
  static M m_fgt(F a, F b) { return fcmpgt(a, b); }
  static M m_in(I v, I lo, I hi) {
    return fandnot(fmask_of(ior(icmpgt(lo, v), icmpgt(v, hi))), fmask_of(iset(-1)));
  }
  static M m_and(M a, M b) { return fand(a, b); }
  static int movemask(F m) { return static_cast<int>(bits(m) >> 31); }
};

#include "mapping/internal/raster_kernels.inc"

}  // namespace

void rasterize(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  rasterize_impl<Scalar>(tris, n, target);
}

}  // namespace scalar
}  // namespace cfrp::mapping::internal
