// Fits of the cone model (fibre_estimator.h, ConeSolver::kGaussNewton, kGridGaussNewton) for a
// batch of L pixels at once, in float, on explicit GCC vector types of L lanes (one register
// for L = 4 / 8 / 16 on SSE2 / AVX2 / AVX-512): every step is a vector expression with no library
// call (exp, 1/√x, sin/cos of small angles are polynomials here), and the accumulators stay in
// registers. Written with auto-vectorised lane loops before (float[L] arrays, L = 16), GCC kept
// the accumulators on the stack and spilled (≈ 4× the instruction count's time). The caller picks
// L for the ISA it is compiled for (fibre_mapping.cc: one instantiation per ISA, chosen at load
// time). Private to mapping/.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "mapping/internal/fast_math.h"

namespace cfrp::mapping::internal {

constexpr int kConeMaxImages = 32;

// ---- Vectors of L floats (GCC vector extensions) ---------------------------------------------
// Vector arguments of always-inlined helpers trip -Wpsabi ("AVX vector return without AVX enabled
// changes the ABI") in the baseline instantiation; nothing here crosses a call boundary.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"

template <int L>
struct Lanes {
  typedef float F __attribute__((vector_size(4 * L)));
  typedef std::int32_t I __attribute__((vector_size(4 * L)));
};
template <int L>
using VF = typename Lanes<L>::F;

template <class V>
[[gnu::always_inline]] inline V vload(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <class V>
[[gnu::always_inline]] inline void vstore(float* p, V v) {
  std::memcpy(p, &v, sizeof v);
}
template <class V>
[[gnu::always_inline]] inline V vsplat(float x) {
  return V{} + x;
}
template <class V>
[[gnu::always_inline]] inline V vmin(V a, V b) {
  return a < b ? a : b;
}
template <class V>
[[gnu::always_inline]] inline V vmax(V a, V b) {
  return a > b ? a : b;
}

// exp_nonpositive() per lane.
template <class V>
[[gnu::always_inline]] inline V vexp_nonpositive(V x) {
  using I = decltype(x < x);
  x = vmax(x, vsplat<V>(-87.0f));
  const V t = x * 1.4426950408889634f;
  const I k = __builtin_convertvector(t - 0.5f, I);  // truncation towards zero = ceil (< 0)
  const V f = t - __builtin_convertvector(k, V);
  const V p =
      1.0f + f * (0.69314718f + f * (0.24022651f + f * (0.05550411f + f * (0.00961813f +
      f * (0.00133336f + f * 0.00015404f)))));
  return p * reinterpret_cast<V>((k + 127) << 23);
}

// 1/√x per lane, x > 0: bit-level estimate and `steps` Newton steps (relative error 1.8·10⁻³,
// 4.6·10⁻⁶, full float precision after 1, 2, 3).
template <int kSteps, class V>
[[gnu::always_inline]] inline V vrsqrt(V x) {
  using I = decltype(x < x);
  V r = reinterpret_cast<V>(0x5f3759df - (reinterpret_cast<I>(x) >> 1));
  const V hx = 0.5f * x;
  for (int s = 0; s < kSteps; ++s) r = r * (1.5f - hx * r * r);
  return r;
}

template <class V>
[[gnu::always_inline]] inline V vsin_small(V a) {
  const V a2 = a * a;
  return a * (1.0f - a2 * (1.0f / 6 - a2 * (1.0f / 120 - a2 * (1.0f / 5040 - a2 / 362880))));
}
template <class V>
[[gnu::always_inline]] inline V vcos_small(V a) {
  const V a2 = a * a;
  return 1.0f - a2 * (0.5f - a2 * (1.0f / 24 - a2 * (1.0f / 720 - a2 / 40320)));
}

// One batch. Inputs per image i and lane k: y (samples normalised by their mean), h and l (unit
// half vector and light direction in the tangent frame). Outputs per lane: the fibre axis as
// (cos ψ, sin ψ) with ψ ∈ [0, π), tilt θ, amplitude A and offset C (of the normalised samples),
// rss, min/max of g, ok (positive amplitude at the final angles), and var_psi: the ψψ entry of
// (JᵀJ)⁻¹ at the best point (Gauss–Newton solvers), so that σ² · var_psi is the variance of ψ̂
// for samples (normalised) with noise of variance σ².
template <int L>
struct ConeBatch {
  int n = 0;
  alignas(64) float y[kConeMaxImages][L];
  alignas(64) float hx[kConeMaxImages][L], hy[kConeMaxImages][L], hz[kConeMaxImages][L];
  alignas(64) float lx[kConeMaxImages][L], ly[kConeMaxImages][L], lz[kConeMaxImages][L];
  alignas(64) float cpsi[L], spsi[L], tilt[L], amp[L], off[L], rss[L], gmin[L], gmax[L];
  alignas(64) float var_psi[L];
  bool ok[L];
};

// The model g_i = exp(−k2 (h_i·f)²) + κ √(1 − (l_i·f)²) at f = (c cos θ, s cos θ, sin θ) for every
// image, fitted linearly: (A, C) minimising Σ (A g_i + C − y_i)², its rss = Σ y² − A Σ gy − C Σ y
// (sy, syy: Σ y, Σ y² of the lanes), and with kRange the range of g. kTilt = false: θ ≡ 0.
// √q is q · (1/√q) with two Newton steps (error 5·10⁻⁶ of a term ≤ κ).
template <bool kTilt, bool kRange, class V>
[[gnu::always_inline]] inline void vcone_linear(const V* hx, const V* hy, const V* hz, const V* lx,
                                                const V* ly, const V* lz, const V* y, int n, V c,
                                                V s, V th, V sy, V syy, float k2, float kappa,
                                                V& A, V& C, V& rss, V& gmin, V& gmax) {
  V fx = c, fy = s, fz = V{};
  if constexpr (kTilt) {
    const V ct = vcos_small(th);
    fx = ct * c;
    fy = ct * s;
    fz = vsin_small(th);
  }
  V sg = V{}, sgg = V{}, sgy = V{};
  V gmn = vsplat<V>(1e30f), gmx = vsplat<V>(-1e30f);
  for (int i = 0; i < n; ++i) {
    V hf = fx * hx[i] + fy * hy[i];
    V lf = fx * lx[i] + fy * ly[i];
    if constexpr (kTilt) {
      hf += fz * hz[i];
      lf += fz * lz[i];
    }
    const V q2 = vmax(vsplat<V>(1e-12f), 1.0f - lf * lf);
    const V g = vexp_nonpositive(-k2 * hf * hf) + kappa * q2 * vrsqrt<2>(q2);
    sg += g;
    sgg += g * g;
    sgy += g * y[i];
    if constexpr (kRange) {
      gmn = vmin(gmn, g);
      gmx = vmax(gmx, g);
    }
  }
  const float nd = static_cast<float>(n);
  const V det = nd * sgg - sg * sg;
  const V a = det > 1e-9f * nd * sgg ? (nd * sgy - sg * sy) / (det > 0 ? det : 1.0f) : V{};
  A = a;
  C = (sy - a * sg) / nd;
  // rss = Σ (A g + C − y)² expanded; the samples are normalised (mean 1), so float is enough.
  rss = vmax(V{}, syy - a * sgy - C * sy);
  gmin = gmn;
  gmax = gmx;
}

// The batch's inputs as vectors (pointers into b) and Σ y, Σ y² per lane.
template <int L>
struct ConeInputs {
  using V = VF<L>;
  int n = 0;
  V y[kConeMaxImages], hx[kConeMaxImages], hy[kConeMaxImages], hz[kConeMaxImages];
  V lx[kConeMaxImages], ly[kConeMaxImages], lz[kConeMaxImages];
  V sy, syy;

  [[gnu::always_inline]] explicit ConeInputs(const ConeBatch<L>& b) : n(b.n) {
    sy = syy = V{};
    for (int i = 0; i < n; ++i) {
      y[i] = vload<V>(b.y[i]);
      hx[i] = vload<V>(b.hx[i]), hy[i] = vload<V>(b.hy[i]), hz[i] = vload<V>(b.hz[i]);
      lx[i] = vload<V>(b.lx[i]), ly[i] = vload<V>(b.ly[i]), lz[i] = vload<V>(b.lz[i]);
      sy += y[i];
      syy += y[i] * y[i];
    }
  }
  template <bool kTilt, bool kRange>
  [[gnu::always_inline]] void linear(V c, V s, V th, float k2, float kappa, V& A, V& C, V& rss,
                                     V& gmin, V& gmax) const {
    vcone_linear<kTilt, kRange>(hx, hy, hz, lx, ly, lz, y, n, c, s, th, sy, syy, k2, kappa, A, C,
                                rss, gmin, gmax);
  }
};

// Damped Gauss–Newton on (ψ, θ, A, C) from the start (c, s) = (cos ψ, sin ψ), th, A, C (A > 0),
// then (A, C) re-solved linearly at the best angles; writes the outputs of `b`.
template <int L>
[[gnu::always_inline]] inline void gauss_newton_refine(const ConeInputs<L>& in, ConeBatch<L>& b,
                                                       VF<L> c, VF<L> s, VF<L> th, VF<L> A,
                                                       VF<L> C, float k2, float kappa, float tmax,
                                                       int iterations) {
  using V = VF<L>;
  const bool tilt = tmax > 0;
  const int n = in.n;
  // Best point so far (by the Gauss–Newton residual at its own A, C) and the last step from it:
  // a step that raises the residual is halved from the best point instead (backtracking).
  V bc = c, bs = s, bth = th, bA = A, bC = C, brss = vsplat<V>(3e38f), bvar = vsplat<V>(3e38f);
  V sp = V{}, st = V{}, sa = V{}, sc = V{};
  for (int it = 0; it <= iterations; ++it) {
    const V ct = vcos_small(th), stt = vsin_small(th);
    const V fx = ct * c, fy = ct * s, fz = stt;
    const V px = -ct * s, py = ct * c;                 // ∂f/∂ψ
    const V tx = -stt * c, ty = -stt * s, tz = ct;    // ∂f/∂θ
    V a00 = V{}, a10 = V{}, a11 = V{}, a20 = V{}, a21 = V{}, a22 = V{}, a30 = V{}, a31 = V{},
      a32 = V{};
    V r0 = V{}, r1 = V{}, r2 = V{}, r3 = V{}, rs = V{};
    for (int i = 0; i < n; ++i) {
      const V hxi = in.hx[i], hyi = in.hy[i], hzi = in.hz[i];
      const V lxi = in.lx[i], lyi = in.ly[i], lzi = in.lz[i];
      const V hf = fx * hxi + fy * hyi + fz * hzi;
      const V hp = px * hxi + py * hyi;
      const V lf = fx * lxi + fy * lyi + fz * lzi;
      const V lp = px * lxi + py * lyi;
      const V e = vexp_nonpositive(-k2 * hf * hf);
      const V q2 = vmax(vsplat<V>(1e-12f), 1.0f - lf * lf);
      const V iq = vrsqrt<2>(q2);
      const V g = e + kappa * q2 * iq;
      const V de = -2.0f * k2 * hf * e, dq = -kappa * lf * iq;
      const V j0 = A * (de * hp + dq * lp);
      const V res = A * g + C - in.y[i];
      a00 += j0 * j0;
      a20 += g * j0;
      a22 += g * g;
      a30 += j0;
      a32 += g;
      r0 += j0 * res;
      r2 += g * res;
      r3 += res;
      rs += res * res;
      if (tilt) {
        const V ht = tx * hxi + ty * hyi + tz * hzi;
        const V lt = tx * lxi + ty * lyi + tz * lzi;
        const V j1 = A * (de * ht + dq * lt);
        a10 += j1 * j0;
        a11 += j1 * j1;
        a21 += g * j1;
        a31 += j1;
        r1 += j1 * res;
      }
    }
    const float nd = static_cast<float>(n);
    // Masks are combined by selects, not by & or |: in a function compiled with
    // __attribute__((target)) GCC 12 lowers & and | of AVX-512 comparison masks lane by lane
    // (scalar compares and branches: 3× the time of the whole fit).
    const auto improved = rs < (A > 0.0f ? brss : vsplat<V>(-3e38f));
    bc = improved ? c : bc;
    bs = improved ? s : bs;
    bth = improved ? th : bth;
    bA = improved ? A : bA;
    bC = improved ? C : bC;
    brss = improved ? rs : brss;
    // (JᵀJ + λ diag) δ = −Jᵀr, 4×4 Cholesky, θ column fixed if no tilt. λ = 10⁻⁵ (Marquardt):
    // JᵀJ is ill-conditioned along the tilt (θ trades against ψ, A and C at oblique views), and
    // λ = 10⁻³ made the steps there converge linearly (by ≈ 0.6 per step: 8 steps left 0.04° of
    // a 6° crimp); with 10⁻⁵ the convergence is quadratic (3 steps reach float precision).
    const float lam = 1.00001f;
    const V m00 = a00 * lam + 1e-9f;
    const V m11 = tilt ? a11 * lam + 1e-9f : vsplat<V>(1.0f);
    const V m22 = a22 * lam + 1e-9f, m33 = vsplat<V>(nd * lam);
    // Pivots 1/√d to 5·10⁻⁶ (two Newton steps): the step direction needs no more, and the
    // Cholesky chain is latency-bound.
    const V d00 = vmax(vsplat<V>(1e-12f), m00);
    const V i00 = vrsqrt<2>(d00);
    const V l10 = a10 * i00, l20 = a20 * i00, l30 = a30 * i00;
    const V i11 = vrsqrt<2>(vmax(vsplat<V>(1e-12f), m11 - l10 * l10));
    const V l21 = (a21 - l20 * l10) * i11, l31 = (a31 - l30 * l10) * i11;
    const V i22 = vrsqrt<2>(vmax(vsplat<V>(1e-12f), m22 - l20 * l20 - l21 * l21));
    const V l32 = (a32 - l30 * l20 - l31 * l21) * i22;
    const V i33 = vrsqrt<2>(vmax(vsplat<V>(1e-12f), m33 - l30 * l30 - l31 * l31 - l32 * l32));
    // L z = −Jᵀr, Lᵀ δ = z.
    const V z0 = -r0 * i00;
    const V z1 = (-r1 - l10 * z0) * i11;
    const V z2 = (-r2 - l20 * z0 - l21 * z1) * i22;
    const V z3 = (-r3 - l30 * z0 - l31 * z1 - l32 * z2) * i33;
    const V d3 = z3 * i33;
    const V d2 = (z2 - l32 * d3) * i22;
    const V d1 = tilt ? (z1 - l21 * d2 - l31 * d3) * i11 : V{};
    const V d0 = (z0 - l10 * d1 - l20 * d2 - l30 * d3) * i00;
    // (JᵀJ)⁻¹₀₀ = |L⁻¹ e₀|² (e₀ = the ψ axis), at the point just evaluated: kept with the best.
    const V w0 = i00, w1 = -l10 * w0 * i11, w2 = (-l20 * w0 - l21 * w1) * i22;
    const V w3 = (-l30 * w0 - l31 * w1 - l32 * w2) * i33;
    bvar = improved ? w0 * w0 + (tilt ? w1 * w1 : V{}) + w2 * w2 + w3 * w3 : bvar;
    // Improved: the Gauss–Newton step from here (= the best point); else half the last step
    // from the best point.
    sp = improved ? vmin(vmax(d0, vsplat<V>(-0.3f)), vsplat<V>(0.3f)) : 0.5f * sp;
    st = improved ? d1 : 0.5f * st;
    sa = improved ? d2 : 0.5f * sa;
    sc = improved ? d3 : 0.5f * sc;
    const V sd = vsin_small(sp), cd = vcos_small(sp);
    const V cn = bc * cd - bs * sd, sn = bs * cd + bc * sd;
    // |(cn, sn)|² = cd² + sd² = 1 + O(sp¹⁰): one Newton step of 1/√x from 1 is exact in float.
    const V norm = 1.5f - 0.5f * (cn * cn + sn * sn);
    c = cn * norm;
    s = sn * norm;
    th = vmin(vmax(bth + st, vsplat<V>(-tmax)), vsplat<V>(tmax));
    A = bA + sa;
    C = bC + sc;
  }
  // The last evaluation above moved to the best point's successor: re-solve (A, C) linearly at
  // the best point's angles (which can only lower its residual) and report that.
  V rss1, gmn, gmx;
  in.template linear<true, true>(bc, bs, bth, k2, kappa, A, C, rss1, gmn, gmx);
  // ψ ∈ [0, π): (ψ + π, −θ) is the same axis.
  const auto flip = (bs == 0.0f ? bc : bs) < 0.0f;
  vstore(b.cpsi, flip ? -bc : bc);
  vstore(b.spsi, flip ? -bs : bs);
  vstore(b.tilt, flip ? -bth : bth);
  vstore(b.amp, A);
  vstore(b.off, C);
  vstore(b.rss, rss1);
  vstore(b.gmin, gmn);
  vstore(b.gmax, gmx);
  vstore(b.var_psi, bvar);
  alignas(64) float a[L];
  vstore(a, A);
  for (int k = 0; k < L; ++k) b.ok[k] = a[k] > 0;
}

// The fit (fibre_estimator.h, kGaussNewton). tmax: tilt bound (0: in-plane). Always inlined, so
// it is compiled for the instruction set of its caller (fibre_mapping.cc).
template <int L>
[[gnu::always_inline]] inline void fit_cone_batch(ConeBatch<L>& b, float sigma, float kappa,
                                                  float tmax, int iterations) {
  using V = VF<L>;
  const float k2 = 1.0f / (2.0f * sigma * sigma);
  const ConeInputs<L> in(b);
  // Start: second circular harmonic of the half-vector azimuths, with the mean removed.
  V c2 = V{}, s2 = V{};
  for (int i = 0; i < in.n; ++i) {
    const V x = in.hx[i], yv = in.hy[i];
    const V inv = 1.0f / vmax(vsplat<V>(1e-12f), x * x + yv * yv);
    const V d = in.y[i] - 1.0f;
    c2 += d * (x * x - yv * yv) * inv;
    s2 += d * 2.0f * x * yv * inv;
  }
  // (cos 2ψ, sin 2ψ) = −(c2, s2) / |·|; half angle with ψ ∈ (−π/2, π/2].
  const V r2 = c2 * c2 + s2 * s2;
  const auto big = r2 > 1e-30f;
  const V inv = big ? vrsqrt<3>(big ? r2 : 1.0f) : V{};
  const V C2 = big ? -c2 * inv : vsplat<V>(1.0f), S2 = -s2 * inv;
  const V cv = vmax(V{}, 0.5f * (1.0f + C2));
  V c = cv * vrsqrt<3>(vmax(vsplat<V>(1e-30f), cv));
  const V sv = vmax(V{}, 0.5f * (1.0f - C2));
  V s = (S2 < 0.0f ? vsplat<V>(-1.0f) : vsplat<V>(1.0f)) * sv * vrsqrt<3>(vmax(vsplat<V>(1e-30f), sv));
  const V th = V{};
  V A, C, rss0, gmn, gmx;
  in.template linear<false, false>(c, s, th, k2, kappa, A, C, rss0, gmn, gmx);
  // A non-positive start amplitude: start from the perpendicular axis instead (the fit of a
  // negative cone is the cone turned by 90°).
  const auto neg = !(A > 0.0f);
  const V t = c;
  c = neg ? -s : c;
  s = neg ? t : s;
  A = neg ? vmax(vsplat<V>(0.1f), -A) : A;
  gauss_newton_refine(in, b, c, s, th, A, C, k2, kappa, tmax, iterations);
}

// The fit (fibre_estimator.h, kGridGaussNewton): nodes of a ψ × θ grid are scored by their
// linear (A, C) fit — psi_nodes in-plane nodes over [0, π), then the tilts ±tmax/2 at the best of
// them and its two neighbours — and the lowest residual with A > 0 starts Gauss–Newton. The ψ
// spacing (15° for the default 12 nodes) is below the cone's width in ψ (≥ 25° for σ ≥ 0.1 rad at the sensors
// of MODELS.md F), so the start lies in the global minimum's basin where the harmonic start of
// fit_cone_batch can miss it (oblique views, crimped tows).
template <int L>
[[gnu::always_inline]] inline void fit_cone_batch_grid(ConeBatch<L>& b, float sigma, float kappa,
                                                       float tmax, int psi_nodes, int iterations) {
  using V = VF<L>;
  const float k2 = 1.0f / (2.0f * sigma * sigma);
  const ConeInputs<L> in(b);
  V c = vsplat<V>(1.0f), s = V{}, th = V{}, A = vsplat<V>(0.1f), C = V{},
    best = vsplat<V>(3e38f);
  // Scores node (cn, sn, tn) and keeps it where it is better than the best so far (A > 0 only).
  auto score = [&](auto tilt, V cn, V sn, V tn) __attribute__((always_inline)) {
    V An, Cn, rn, gmn, gmx;
    in.template linear<decltype(tilt)::value, false>(cn, sn, tn, k2, kappa, An, Cn, rn, gmn, gmx);
    const auto better = rn < (An > 0.0f ? best : vsplat<V>(-3e38f));  // (see improved)
    best = better ? rn : best;
    c = better ? cn : c;
    s = better ? sn : s;
    th = better ? tn : th;
    A = better ? An : A;
    C = better ? Cn : C;
  };
  // In-plane ψ nodes first, then the tilts ±tmax/2 at the best node and its two neighbours
  // (a crimp moves the two peaks of the cone, which the in-plane grid can place one node off).
  const float step = 3.14159265f / static_cast<float>(psi_nodes);
  for (int m = 0; m < psi_nodes; ++m) {
    const float cm = std::cos(step * static_cast<float>(m)), sm = std::sin(step * static_cast<float>(m));
    score(std::false_type{}, vsplat<V>(cm), vsplat<V>(sm), V{});
  }
  if (tmax > 0) {
    const V c0 = c, s0 = s;
    const float cd = std::cos(step), sd = std::sin(step);
    for (int d = -1; d <= 1; ++d) {
      // Rotated by d · step.
      const V cn = d == 0 ? c0 : c0 * cd - static_cast<float>(d) * sd * s0;
      const V sn = d == 0 ? s0 : s0 * cd + static_cast<float>(d) * sd * c0;
      score(std::true_type{}, cn, sn, vsplat<V>(-0.5f * tmax));
      score(std::true_type{}, cn, sn, vsplat<V>(0.5f * tmax));
    }
  }
  gauss_newton_refine(in, b, c, s, th, A, C, k2, kappa, tmax, iterations);
}

#pragma GCC diagnostic pop

}  // namespace cfrp::mapping::internal
