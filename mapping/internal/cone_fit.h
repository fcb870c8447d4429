// Gauss–Newton fit of the cone model (fibre_estimator.h, ConeSolver::kGaussNewton) for a batch
// of L pixels at once, in float, written as loops over the L lanes with no library calls so the
// compiler vectorises them (exp, sqrt, sin/cos of small angles are polynomials here).
// Private to mapping/.
#pragma once

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>

namespace cfrp::mapping::internal {

constexpr int kConeMaxImages = 32;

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

// One batch. Inputs per image i and lane k: y (samples normalised by their mean), h and l (unit
// half vector and light direction in the tangent frame). Outputs per lane: the fibre axis as
// (cos ψ, sin ψ) with ψ ∈ [0, π), tilt θ, amplitude A and offset C (of the normalised samples),
// rss, min/max of g, ok (positive amplitude at the final angles).
template <int L>
struct ConeBatch {
  int n = 0;
  float y[kConeMaxImages][L];
  float hx[kConeMaxImages][L], hy[kConeMaxImages][L], hz[kConeMaxImages][L];
  float lx[kConeMaxImages][L], ly[kConeMaxImages][L], lz[kConeMaxImages][L];
  float cpsi[L], spsi[L], tilt[L], amp[L], off[L], rss[L], gmin[L], gmax[L];
  bool ok[L];
};

// Linear (A, C) for the model g at fixed angles, and its rss / range of g (per lane).
template <int L>
[[gnu::always_inline]] inline void cone_linear(ConeBatch<L>& b, const float (&c)[L], const float (&s)[L],
                        const float (&th)[L], float k2, float kappa, float (&A)[L],
                        float (&C)[L], float (&rss)[L], float (&gmin)[L], float (&gmax)[L]) {
  // Everything accumulated lives in local arrays (no possible alias with b or the outputs), so
  // the lane loops vectorise in every instantiation.
  float fx[L], fy[L], fz[L], sg[L], sgg[L], sgy[L], sy[L], syy[L], gmn[L], gmx[L];
  for (int k = 0; k < L; ++k) {
    const float ct = cos_small(th[k]), st = sin_small(th[k]);
    fx[k] = ct * c[k];
    fy[k] = ct * s[k];
    fz[k] = st;
    sg[k] = sgg[k] = sgy[k] = sy[k] = syy[k] = 0;
    gmn[k] = 1e30f;
    gmx[k] = -1e30f;
  }
  for (int i = 0; i < b.n; ++i) {
    for (int k = 0; k < L; ++k) {
      const float hf = fx[k] * b.hx[i][k] + fy[k] * b.hy[i][k] + fz[k] * b.hz[i][k];
      const float lf = fx[k] * b.lx[i][k] + fy[k] * b.ly[i][k] + fz[k] * b.lz[i][k];
      const float q2 = std::max(1e-12f, 1.0f - lf * lf);
      const float g = exp_nonpositive(-k2 * hf * hf) + kappa * q2 * rsqrt(q2);
      const float yi = b.y[i][k];
      sg[k] += g;
      sgg[k] += g * g;
      sgy[k] += g * yi;
      sy[k] += yi;
      syy[k] += yi * yi;
      gmn[k] = std::min(gmn[k], g);
      gmx[k] = std::max(gmx[k], g);
    }
  }
  const float nd = static_cast<float>(b.n);
  for (int k = 0; k < L; ++k) {
    const float det = nd * sgg[k] - sg[k] * sg[k];
    const float a = det > 1e-9f * nd * sgg[k] ? (nd * sgy[k] - sg[k] * sy[k]) / det : 0.0f;
    A[k] = a;
    C[k] = (sy[k] - a * sg[k]) / nd;
    // rss = Σ (A g + C − y)² expanded; the samples are normalised (mean 1), so float is enough.
    rss[k] = std::max(0.0f, syy[k] - a * sgy[k] - C[k] * sy[k]);
    gmin[k] = gmn[k];
    gmax[k] = gmx[k];
  }
}

// Damped Gauss–Newton on (ψ, θ, A, C) from the start (c, s) = (cos ψ, sin ψ), th, A, C (A > 0),
// then (A, C) re-solved linearly at the best angles; writes the outputs of `b`.
template <int L>
[[gnu::always_inline]] inline void gauss_newton_refine(ConeBatch<L>& b, float (&c)[L], float (&s)[L],
                                                       float (&th)[L], float (&A)[L], float (&C)[L],
                                                       float k2, float kappa, float tmax,
                                                       int iterations);

// The fit (fibre_estimator.h, kGaussNewton). tmax: tilt bound (0: in-plane). Always inlined, so
// it is compiled for the instruction set of its caller (fibre_mapping.cc: target clones).
template <int L>
[[gnu::always_inline]] inline void fit_cone_batch(ConeBatch<L>& b, float sigma, float kappa, float tmax, int iterations) {
  const float k2 = 1.0f / (2.0f * sigma * sigma);
  float c[L], s[L], th[L], A[L], C[L], rss0[L], gmn[L], gmx[L];
  // Start: second circular harmonic of the half-vector azimuths, with the mean removed.
  {
    float c2[L], s2[L];
    for (int k = 0; k < L; ++k) c2[k] = s2[k] = 0;
    for (int i = 0; i < b.n; ++i) {
      for (int k = 0; k < L; ++k) {
        const float x = b.hx[i][k], yv = b.hy[i][k];
        const float inv = 1.0f / std::max(1e-12f, x * x + yv * yv);
        const float d = b.y[i][k] - 1.0f;
        c2[k] += d * (x * x - yv * yv) * inv;
        s2[k] += d * 2.0f * x * yv * inv;
      }
    }
    for (int k = 0; k < L; ++k) {
      // (cos 2ψ, sin 2ψ) = −(c2, s2) / |·|; half angle with ψ ∈ (−π/2, π/2].
      const float r2 = c2[k] * c2[k] + s2[k] * s2[k];
      const float inv = r2 > 1e-30f ? rsqrt(r2) : 0.0f;
      const float C2 = r2 > 1e-30f ? -c2[k] * inv : 1.0f, S2 = -s2[k] * inv;
      c[k] = std::max(0.0f, 0.5f * (1.0f + C2));
      c[k] = c[k] * rsqrt(std::max(1e-30f, c[k]));
      const float sv = std::max(0.0f, 0.5f * (1.0f - C2));
      s[k] = (S2 < 0 ? -1.0f : 1.0f) * sv * rsqrt(std::max(1e-30f, sv));
      th[k] = 0;
    }
  }
  cone_linear(b, c, s, th, k2, kappa, A, C, rss0, gmn, gmx);
  for (int k = 0; k < L; ++k) {
    // A non-positive start amplitude: start from the perpendicular axis instead (the fit of a
    // negative cone is the cone turned by 90°).
    if (!(A[k] > 0)) {
      const float t = c[k];
      c[k] = -s[k];
      s[k] = t;
      A[k] = std::max(0.1f, -A[k]);
    }
  }
  gauss_newton_refine(b, c, s, th, A, C, k2, kappa, tmax, iterations);
}

// Scores the grid node (cn, sn, tn) of every lane by its linear (A, C) fit and keeps it where it
// is better than the best so far (A > 0 only).
template <int L>
[[gnu::always_inline]] inline void grid_score(ConeBatch<L>& b, const float (&cn)[L],
                                              const float (&sn)[L], const float (&tn)[L], float k2,
                                              float kappa, float (&best)[L], float (&c)[L],
                                              float (&s)[L], float (&th)[L], float (&A)[L],
                                              float (&C)[L]) {
  float An[L], Cn[L], rn[L], gmn[L], gmx[L];
  cone_linear(b, cn, sn, tn, k2, kappa, An, Cn, rn, gmn, gmx);
  for (int k = 0; k < L; ++k) {
    const bool better = An[k] > 0 && rn[k] < best[k];
    best[k] = better ? rn[k] : best[k];
    c[k] = better ? cn[k] : c[k];
    s[k] = better ? sn[k] : s[k];
    th[k] = better ? tn[k] : th[k];
    A[k] = better ? An[k] : A[k];
    C[k] = better ? Cn[k] : C[k];
  }
}

// The fit (fibre_estimator.h, kGridGaussNewton): nodes of a ψ × θ grid are scored by their
// linear (A, C) fit — psi_nodes in-plane nodes over [0, π), then the tilts ±tmax/2 at the best of
// them and its two neighbours — and the lowest residual with A > 0 starts Gauss–Newton. The ψ spacing (15° for 12 nodes) is below
// the cone's width in ψ (≥ 25° for σ ≥ 0.1 rad at the sensors of MODELS.md F), so the start lies
// in the global minimum's basin where the harmonic start of fit_cone_batch can miss it (oblique
// views, crimped tows).
template <int L>
[[gnu::always_inline]] inline void fit_cone_batch_grid(ConeBatch<L>& b, float sigma, float kappa,
                                                       float tmax, int psi_nodes, int iterations) {
  const float k2 = 1.0f / (2.0f * sigma * sigma);
  float c[L], s[L], th[L], A[L], C[L], best[L];
  for (int k = 0; k < L; ++k) {
    c[k] = 1, s[k] = 0, th[k] = 0, A[k] = 0.1f, C[k] = 0, best[k] = 3e38f;
  }
  // In-plane ψ nodes first, then the tilts ±tmax/2 at the best node and its two neighbours
  // (a crimp moves the two peaks of the cone, which the in-plane grid can place one node off).
  const float step = 3.14159265f / static_cast<float>(psi_nodes);
  float cn[L], sn[L], tn[L];
  for (int m = 0; m < psi_nodes; ++m) {
    const float cm = std::cos(step * static_cast<float>(m)), sm = std::sin(step * static_cast<float>(m));
    for (int k = 0; k < L; ++k) cn[k] = cm, sn[k] = sm, tn[k] = 0;
    grid_score(b, cn, sn, tn, k2, kappa, best, c, s, th, A, C);
  }
  if (tmax > 0) {
    float c0[L], s0[L];
    for (int k = 0; k < L; ++k) c0[k] = c[k], s0[k] = s[k];
    const float cd = std::cos(step), sd = std::sin(step);
    for (int d = -1; d <= 1; ++d) {
      for (int k = 0; k < L; ++k) {
        cn[k] = c0[k] * cd - static_cast<float>(d) * s0[k] * sd;  // rotate by d · step
        sn[k] = s0[k] * cd + static_cast<float>(d) * c0[k] * sd;
        if (d == 0) cn[k] = c0[k], sn[k] = s0[k];
      }
      for (const float t : {-0.5f * tmax, 0.5f * tmax}) {
        for (int k = 0; k < L; ++k) tn[k] = t;
        grid_score(b, cn, sn, tn, k2, kappa, best, c, s, th, A, C);
      }
    }
  }
  gauss_newton_refine(b, c, s, th, A, C, k2, kappa, tmax, iterations);
}

template <int L>
[[gnu::always_inline]] inline void gauss_newton_refine(ConeBatch<L>& b, float (&c)[L], float (&s)[L],
                                                       float (&th)[L], float (&A)[L], float (&C)[L],
                                                       float k2, float kappa, float tmax,
                                                       int iterations) {
  float gmn[L], gmx[L];
  const bool tilt = tmax > 0;
  // Best point so far (by the Gauss–Newton residual at its own A, C) and the last step from it:
  // a step that raises the residual is halved from the best point instead (backtracking).
  float bc[L], bs[L], bth[L], bA[L], bC[L], brss[L], sp[L], st[L], sa[L], sc[L];
  for (int k = 0; k < L; ++k) {
    bc[k] = c[k], bs[k] = s[k], bth[k] = th[k], bA[k] = A[k], bC[k] = C[k];
    brss[k] = 3e38f;
    sp[k] = st[k] = sa[k] = sc[k] = 0;
  }
  for (int it = 0; it <= iterations; ++it) {
    float fx[L], fy[L], fz[L], px[L], py[L], tx[L], ty[L], tz[L];
    float a[10][L], r[4][L], rs[L];
    for (int k = 0; k < L; ++k) {
      const float ct = cos_small(th[k]), stt = sin_small(th[k]);
      fx[k] = ct * c[k];
      fy[k] = ct * s[k];
      fz[k] = stt;
      px[k] = -ct * s[k];  // ∂f/∂ψ
      py[k] = ct * c[k];
      tx[k] = -stt * c[k];  // ∂f/∂θ
      ty[k] = -stt * s[k];
      tz[k] = ct;
      for (auto& v : a) v[k] = 0;
      for (auto& v : r) v[k] = 0;
      rs[k] = 0;
    }
    for (int i = 0; i < b.n; ++i) {
      for (int k = 0; k < L; ++k) {
        const float hxi = b.hx[i][k], hyi = b.hy[i][k], hzi = b.hz[i][k];
        const float lxi = b.lx[i][k], lyi = b.ly[i][k], lzi = b.lz[i][k];
        const float hf = fx[k] * hxi + fy[k] * hyi + fz[k] * hzi;
        const float hp = px[k] * hxi + py[k] * hyi;
        const float ht = tx[k] * hxi + ty[k] * hyi + tz[k] * hzi;
        const float lf = fx[k] * lxi + fy[k] * lyi + fz[k] * lzi;
        const float lp = px[k] * lxi + py[k] * lyi;
        const float lt = tx[k] * lxi + ty[k] * lyi + tz[k] * lzi;
        const float e = exp_nonpositive(-k2 * hf * hf);
        const float q2 = std::max(1e-12f, 1.0f - lf * lf);
        const float iq = rsqrt(q2);
        const float g = e + kappa * q2 * iq;
        const float de = -2.0f * k2 * hf * e, dq = -kappa * lf * iq;
        const float j0 = A[k] * (de * hp + dq * lp);
        const float j1 = tilt ? A[k] * (de * ht + dq * lt) : 0.0f;
        const float j2 = g;
        const float res = A[k] * g + C[k] - b.y[i][k];
        a[0][k] += j0 * j0;
        a[1][k] += j1 * j0;
        a[2][k] += j1 * j1;
        a[3][k] += j2 * j0;
        a[4][k] += j2 * j1;
        a[5][k] += j2 * j2;
        a[6][k] += j0;
        a[7][k] += j1;
        a[8][k] += j2;
        r[0][k] += j0 * res;
        r[1][k] += j1 * res;
        r[2][k] += j2 * res;
        r[3][k] += res;
        rs[k] += res * res;
      }
    }
    const float nd = static_cast<float>(b.n);
    for (int k = 0; k < L; ++k) {
      const bool improved = rs[k] < brss[k] && A[k] > 0;
      if (improved) {
        bc[k] = c[k], bs[k] = s[k], bth[k] = th[k], bA[k] = A[k], bC[k] = C[k];
        brss[k] = rs[k];
      }
      // (JᵀJ + λ diag) δ = −Jᵀr, 4×4 Cholesky; λ = 10⁻³ (Marquardt), θ column fixed if no tilt.
      const float lam = 1.001f;
      const float a00 = a[0][k] * lam + 1e-9f, a10 = a[1][k], a11 = tilt ? a[2][k] * lam + 1e-9f : 1.0f;
      const float a20 = a[3][k], a21 = a[4][k], a22 = a[5][k] * lam + 1e-9f;
      const float a30 = a[6][k], a31 = a[7][k], a32 = a[8][k], a33 = nd * lam;
      const float l00 = std::max(1e-12f, a00) * rsqrt(std::max(1e-12f, a00));
      const float i00 = 1.0f / l00;
      const float l10 = a10 * i00, l20 = a20 * i00, l30 = a30 * i00;
      const float d11 = std::max(1e-12f, a11 - l10 * l10);
      const float i11 = rsqrt(d11);
      const float l21 = (a21 - l20 * l10) * i11, l31 = (a31 - l30 * l10) * i11;
      const float d22 = std::max(1e-12f, a22 - l20 * l20 - l21 * l21);
      const float i22 = rsqrt(d22);
      const float l32 = (a32 - l30 * l20 - l31 * l21) * i22;
      const float d33 = std::max(1e-12f, a33 - l30 * l30 - l31 * l31 - l32 * l32);
      const float i33 = rsqrt(d33);
      // L z = −Jᵀr, Lᵀ δ = z.
      const float z0 = -r[0][k] * i00;
      const float z1 = (-r[1][k] - l10 * z0) * i11;
      const float z2 = (-r[2][k] - l20 * z0 - l21 * z1) * i22;
      const float z3 = (-r[3][k] - l30 * z0 - l31 * z1 - l32 * z2) * i33;
      const float d3 = z3 * i33;
      const float d2 = (z2 - l32 * d3) * i22;
      const float d1 = tilt ? (z1 - l21 * d2 - l31 * d3) * i11 : 0.0f;
      const float d0 = (z0 - l10 * d1 - l20 * d2 - l30 * d3) * i00;
      // Improved: the Gauss–Newton step from here (= the best point); else half the last step
      // from the best point.
      sp[k] = improved ? std::clamp(d0, -0.3f, 0.3f) : 0.5f * sp[k];
      st[k] = improved ? d1 : 0.5f * st[k];
      sa[k] = improved ? d2 : 0.5f * sa[k];
      sc[k] = improved ? d3 : 0.5f * sc[k];
      const float sd = sin_small(sp[k]), cd = cos_small(sp[k]);
      const float cn = bc[k] * cd - bs[k] * sd, sn = bs[k] * cd + bc[k] * sd;
      const float norm = rsqrt(cn * cn + sn * sn);
      c[k] = cn * norm;
      s[k] = sn * norm;
      th[k] = std::clamp(bth[k] + st[k], -tmax, tmax);
      A[k] = bA[k] + sa[k];
      C[k] = bC[k] + sc[k];
    }
  }
  // The last evaluation above moved to the best point's successor: re-solve (A, C) linearly at
  // the best point's angles (which can only lower its residual) and report that.
  float rss1[L];
  cone_linear(b, bc, bs, bth, k2, kappa, A, C, rss1, gmn, gmx);
  for (int k = 0; k < L; ++k) {
    // ψ ∈ [0, π): (ψ + π, −θ) is the same axis.
    const bool flip = bs[k] < 0 || (bs[k] == 0 && bc[k] < 0);
    b.cpsi[k] = flip ? -bc[k] : bc[k];
    b.spsi[k] = flip ? -bs[k] : bs[k];
    b.tilt[k] = flip ? -bth[k] : bth[k];
    b.amp[k] = A[k];
    b.off[k] = C[k];
    b.rss[k] = rss1[k];
    b.gmin[k] = gmn[k];
    b.gmax[k] = gmx[k];
    b.ok[k] = A[k] > 0;
  }
}

}  // namespace cfrp::mapping::internal
