// Scalar float approximations without library calls, shared by the batched fits
// (cone_fit.h) and the registration's smoothed samples. Private to mapping/.
#pragma once

#include <algorithm>
#include <bit>
#include <cstdint>

namespace cfrp::mapping::internal {

// exp(x) for x ≤ 0 (x < −87 gives ≈ 0): 2^k · 2^f, f ∈ [−½, ½), degree-6 Taylor series of 2^f
// (relative error < 2·10⁻⁷).
[[gnu::always_inline]] inline float exp_nonpositive(float x) {
  x = std::max(x, -87.0f);
  const float t = x * 1.4426950408889634f;
  const float tr = t - 0.5f;                   // round to nearest: floor(t + ½) = ceil(t − ½)…
  const int k = static_cast<int>(tr);          // truncation towards zero = ceil for tr < 0
  const float f = t - static_cast<float>(k);
  const float p =
      1.0f + f * (0.69314718f + f * (0.24022651f + f * (0.05550411f + f * (0.00961813f +
      f * (0.00133336f + f * 0.00015404f)))));
  return p * std::bit_cast<float>((k + 127) << 23);
}

// 1/√x for x > 0: bit-level estimate and three Newton steps (full float precision).
[[gnu::always_inline]] inline float rsqrt(float x) {
  float r = std::bit_cast<float>(0x5f3759df - (std::bit_cast<std::int32_t>(x) >> 1));
  r = r * (1.5f - 0.5f * x * r * r);
  r = r * (1.5f - 0.5f * x * r * r);
  r = r * (1.5f - 0.5f * x * r * r);
  return r;
}

// sin and cos of |a| ≤ 0.6 (Taylor to a⁹ / a⁸; error < 10⁻⁸).
[[gnu::always_inline]] inline float sin_small(float a) {
  const float a2 = a * a;
  return a * (1.0f - a2 * (1.0f / 6 - a2 * (1.0f / 120 - a2 * (1.0f / 5040 - a2 / 362880))));
}
[[gnu::always_inline]] inline float cos_small(float a) {
  const float a2 = a * a;
  return 1.0f - a2 * (0.5f - a2 * (1.0f / 24 - a2 * (1.0f / 720 - a2 / 40320)));
}

}  // namespace cfrp::mapping::internal
