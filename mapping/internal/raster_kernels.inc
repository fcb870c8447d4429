// Private to mapping/: scan conversion and resolve kernels, written once over a SIMD traits
// type `S` and included by raster_sse2.cc / raster_avx2.cc / raster_scalar.cc inside their own
// namespace (so each instruction set gets its own symbols; nothing here may be shared inline
// code). Every lane runs the same IEEE operations in the same order (no FMA: the AVX2 unit is
// compiled with -ffp-contract=off), so results do not depend on the vector width.
//
// S provides: kLanes; F (float vector), I (int32 vector); and static functions
//   fset(float) iset(int) iota() iramp(a) = (0, a, 2a, ...) floadu(p) fstoreu(p, v) iloadu(p) istoreu(p, v)
//   fadd fsub fmul fdiv fsqrt fcmpgt(a, b) fand fandnot(a, b)=~a&b for floats
//   icmpgt icmpeq iandnot(a, b)=~a&b itof(I) fmask_of(I) imask_of(F)
//   fblend(a, b, m) = m ? b : a   iblend(a, b, mF) = mF ? b : a   movemask(F) -> int
//   iand imask_of(F) igather(base, idx) = (base[idx_i])_i
//   M: the lane mask type of the raster pass (F, or a mask register); m_igt(a, b) (a > b),
//   m_fgt(a, b), m_in(v, lo, hi) (lo ≤ v ≤ hi), m_and(m, n);
//   fstore_masked(p, v, M) / istore_masked(p, v, M): store the lanes of v where the mask is set
//   (the other lanes of p keep their values; the groups of one row never overlap, so a
//   load-blend-store emulation is exact too)

// The including file provides <cstdint>, <cstring>, <limits> and raster_setup.h.

namespace {

// Local helpers instead of std:: templates: inline code shared between translation units
// compiled for different instruction sets must not be merged by the linker.
inline std::int64_t min3(std::int64_t a, std::int64_t b, std::int64_t c) {
  const std::int64_t m = a < b ? a : b;
  return m < c ? m : c;
}
inline std::int64_t max3(std::int64_t a, std::int64_t b, std::int64_t c) {
  const std::int64_t m = a > b ? a : b;
  return m > c ? m : c;
}

// Exact floor division, b > 0.
inline std::int64_t floor_div(std::int64_t a, std::int64_t b) {
  std::int64_t q = a / b;
  if ((a % b != 0) && (a < 0)) --q;
  return q;
}

// One edge's bound on a row: x ≥ -q (lower edge) or x ≤ q (upper edge), q = floor(M / den),
// 0 ≤ r < den, stepped exactly by (sq, sr) per row (Bresenham-style, no division per row).
struct EdgeWalk {
  std::int64_t q, r, den, sq, sr;
};
constexpr std::int64_t kFar = std::int64_t{1} << 40;  // neutral bound (far outside any image)
constexpr int kFixedGroups = 4;
constexpr std::int64_t kSmallExtentPx = 64;  // int32 per-sample edge functions below this size  // triangles up to this many SIMD groups wide: fixed groups per row

// Edge a→b of a positive-area triangle, dy ≠ 0: M(y) = dx (256 y - ya) + dy xa + bias; the sample
// (x, y) is inside the edge iff -256 dy x + M(y) ≥ 0, i.e. x ≥ -floor(M / 256|dy|) for dy < 0
// (a left edge) and x ≤ floor(M / 256|dy|) for dy > 0.
inline void init_edge(EdgeWalk& e, std::int64_t dx, std::int64_t dy, std::int64_t xa,
                      std::int64_t ya, std::int32_t row) {
  const std::int64_t bias = dy < 0 ? 0 : -1;  // top-left rule: left edges are inclusive
  const std::int64_t M = dx * (std::int64_t{row} * kSubpixelScale - ya) + dy * xa + bias;
  const std::int64_t step = dx * kSubpixelScale;
  e.den = (dy < 0 ? -dy : dy) * kSubpixelScale;
  e.q = floor_div(M, e.den);
  e.r = M - e.q * e.den;
  e.sq = floor_div(step, e.den);
  e.sr = step - e.sq * e.den;
}

inline void neutral_edge(EdgeWalk& e) {
  e.q = kFar;
  e.r = e.sq = e.sr = 0;
  e.den = 1;
}

inline void step_edge(EdgeWalk& e) {
  e.q += e.sq;
  e.r += e.sr;
  const std::int64_t carry = -static_cast<std::int64_t>(e.r >= e.den);  // 0 or all ones
  e.q -= carry;
  e.r -= e.den & carry;
}

// Per-row constants of one triangle and the masked depth test + write of one SIMD group:
//   w = w_a (u - uc) + (w_b (v - vc) + w_c),  L_k = a_k (u - uc) + (b_k (v - vc) + g_k).
template <class S>
struct RowWriter {
  typename S::F va, vc, vuc, va1, vr1, va2, vr2;
  typename S::I vid;
  float* w;
  std::int32_t* id;
  float* l1;
  float* l2;

  // Copies of the triangle's row constants and of the target's planes: the SIMD stores may
  // alias anything, so fields read through references would be reloaded on every row.
  float w_b, w_c, vcen, b1, g1, b2, g2;
  float* w0;
  std::int32_t* id0;
  float* l10;
  float* l20;
  std::size_t stride;
  std::int32_t row0;

  RowWriter(const RasterTriangle& t, const RasterTarget& target)
      : w_b(t.w_b), w_c(t.w_c), vcen(t.bary.vc), b1(t.bary.b1), g1(t.bary.g1), b2(t.bary.b2),
        g2(t.bary.g2), w0(target.w), id0(target.id), l10(target.l1), l20(target.l2),
        stride(static_cast<std::size_t>(target.stride)), row0(target.row0) {
    va = S::fset(t.w_a);
    vuc = S::fset(t.bary.uc);
    va1 = S::fset(t.bary.a1);
    va2 = S::fset(t.bary.a2);
    vid = S::iset(t.id);
  }
  void set_row(std::int32_t y) {
    const float yf = static_cast<float>(y);
    const float dv = yf - vcen;
    vc = S::fset(w_b * dv + w_c);
    vr1 = S::fset(b1 * dv + g1);
    vr2 = S::fset(b2 * dv + g2);
    const std::size_t row = static_cast<std::size_t>(y - row0) * stride;
    w = w0 + row;
    id = id0 + row;
    l1 = l10 + row;
    l2 = l20 + row;
  }

  // Offsets u - uc of the columns of the group at column gx (exact: integers far below 2^24, so
  // stepping them by the lane count is exact too).
  typename S::F offsets(int gx) const {
    return S::fsub(S::itof(S::iadd(S::iset(gx), S::iota())), vuc);
  }

  // Lanes gx.. (column offsets du = u - uc), where `inside` and closer: write.
  void group(int gx, typename S::F du, typename S::M inside) const {
    const typename S::F wn = S::fadd(S::fmul(va, du), vc);
    const typename S::F cur = S::floadu(w + gx);
    const typename S::M m = S::m_and(inside, S::m_fgt(wn, cur));
    S::fstore_masked(w + gx, wn, m);
    S::istore_masked(id + gx, vid, m);
    S::fstore_masked(l1 + gx, S::fadd(S::fmul(va1, du), vr1), m);
    S::fstore_masked(l2 + gx, S::fadd(S::fmul(va2, du), vr2), m);
  }
};

// Samples x0..x1 (inclusive) of one row, in groups aligned to the lane count.
template <class S>
inline void fill_span(const RowWriter<S>& rw, int x0, int x1) {
  constexpr int L = S::kLanes;
  const typename S::I vx0 = S::iset(x0), vx1 = S::iset(x1);
  const typename S::I iota = S::iota();
  const typename S::F fstep = S::fset(static_cast<float>(L));
  const int gx0 = x0 & ~(L - 1);
  typename S::F du = rw.offsets(gx0);
  for (int gx = gx0; gx <= x1; gx += L) {
    const typename S::I lane = S::iadd(S::iset(gx), iota);
    rw.group(gx, du, S::m_in(lane, vx0, vx1));
    du = S::fadd(du, fstep);
  }
}

// Small triangles: every row tests the same `groups` groups starting at column c0 (the
// triangle's first column, unaligned: fewer groups than from an aligned start),
// masked to [lo, hi]; a constant trip count per triangle keeps the branches predictable.
template <class S>
inline void fill_fixed(const RowWriter<S>& rw, int c0, int groups, int lo, int hi) {
  constexpr int L = S::kLanes;
  const typename S::I vlo = S::iset(lo), vhi = S::iset(hi);
  typename S::I lane = S::iadd(S::iset(c0), S::iota());
  const typename S::I step = S::iset(L);
  const typename S::F fstep = S::fset(static_cast<float>(L));
  typename S::F du = rw.offsets(c0);
  for (int g = 0; g < groups; ++g) {
    rw.group(c0 + g * L, du, S::m_in(lane, vlo, vhi));
    lane = S::iadd(lane, step);
    du = S::fadd(du, fstep);
  }
}

template <class S>
void rasterize_impl(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  const std::int64_t last_col = target.width - 1;
  const std::int32_t band_begin = target.row0, band_end = target.row0 + target.rows;
  for (std::size_t k = 0; k < n; ++k) {
    const RasterTriangle& t = tris[k];
    if (t.row_end <= band_begin || t.row_begin >= band_end) continue;
    // Rows of the triangle within the band.
    const std::int32_t tb = t.row_begin > band_begin ? t.row_begin : band_begin;
    const std::int32_t te = t.row_end < band_end ? t.row_end : band_end;
    std::int32_t row_begin = tb, row_end = te;
    // Horizontal edges only limit the rows: a top edge (dx > 0) includes its row, a bottom
    // edge (dx < 0) excludes it. The others bound x from below (dy < 0) or above (dy > 0).
    std::int64_t dxs[3], dys[3];
    for (int i = 0; i < 3; ++i) {
      const int j = i == 2 ? 0 : i + 1;
      dxs[i] = t.x[j] - t.x[i];
      dys[i] = t.y[j] - t.y[i];
      if (dys[i] == 0) {
        const std::int64_t r = (t.y[i] + kSubpixelScale - 1) >> kSubpixelBits;  // ceil
        if (dxs[i] > 0) {
          row_begin = r > row_begin ? static_cast<std::int32_t>(r) : row_begin;
        } else {
          row_end = r < row_end ? static_cast<std::int32_t>(r) : row_end;
        }
      }
    }
    if (row_begin >= row_end) continue;
    // Pixel columns of the bounding box.
    const std::int64_t bx0 = (min3(t.x[0], t.x[1], t.x[2]) + kSubpixelScale - 1) >> kSubpixelBits;
    const std::int64_t bx1 = max3(t.x[0], t.x[1], t.x[2]) >> kSubpixelBits;
    const int c0u = static_cast<int>(bx0 > 0 ? bx0 : 0);
    const int c1 = static_cast<int>(bx1 < last_col ? bx1 : last_col);
    // Small triangles: edge functions per sample in int32 SIMD lanes. Exact: with vertex extents
    // ≤ kSmallExtentPx the values within the scanned block stay below 2^30 in magnitude.
    const std::int64_t ext_x = max3(t.x[0], t.x[1], t.x[2]) - min3(t.x[0], t.x[1], t.x[2]);
    const std::int64_t ext_y = max3(t.y[0], t.y[1], t.y[2]) - min3(t.y[0], t.y[1], t.y[2]);
    if (ext_x <= kSmallExtentPx * kSubpixelScale && ext_y <= kSmallExtentPx * kSubpixelScale) {
      // Groups from the first column, unaligned: a triangle up to kLanes wide takes one group
      // per row (from an aligned start, nearly half of them take two).
      const int c0 = c0u;
      const int groups = (c1 - c0) / S::kLanes + 1;
      typename S::I e_row[3], e_dy[3], e_dx[3];
      for (int i = 0; i < 3; ++i) {
        const std::int64_t bias = (dys[i] < 0 || (dys[i] == 0 && dxs[i] > 0)) ? 0 : -1;
        // E_i(x, y) + bias at (c0, tb), and its steps per column and per row.
        const std::int64_t e0 = dxs[i] * (std::int64_t{tb} * kSubpixelScale - t.y[i]) -
                                dys[i] * (std::int64_t{c0} * kSubpixelScale - t.x[i]) + bias;
        const std::int32_t a = static_cast<std::int32_t>(-dys[i] * kSubpixelScale);
        e_row[i] = S::iadd(S::iset(static_cast<std::int32_t>(e0)), S::iramp(a));
        e_dy[i] = S::iset(static_cast<std::int32_t>(dxs[i] * kSubpixelScale));
        e_dx[i] = S::iset(a * S::kLanes);
      }
      const typename S::I minus1 = S::iset(-1);
      const typename S::F fstep = S::fset(static_cast<float>(S::kLanes));
      RowWriter<S> rw(t, target);
      const typename S::F du0 = rw.offsets(c0);
      for (std::int32_t y = tb; y < te; ++y) {
        rw.set_row(y);
        typename S::I e0 = e_row[0], e1 = e_row[1], e2 = e_row[2];
        typename S::F du = du0;
        for (int g = 0; g < groups; ++g) {
          rw.group(c0 + g * S::kLanes, du, S::m_igt(S::ior(S::ior(e0, e1), e2), minus1));
          e0 = S::iadd(e0, e_dx[0]);
          e1 = S::iadd(e1, e_dx[1]);
          e2 = S::iadd(e2, e_dx[2]);
          du = S::fadd(du, fstep);
        }
        e_row[0] = S::iadd(e_row[0], e_dy[0]);
        e_row[1] = S::iadd(e_row[1], e_dy[1]);
        e_row[2] = S::iadd(e_row[2], e_dy[2]);
      }
      continue;
    }
    EdgeWalk lower[2], upper[2];
    int nl = 0, nu = 0;
    for (int i = 0; i < 3; ++i) {
      if (dys[i] < 0) {
        init_edge(lower[nl++], dxs[i], dys[i], t.x[i], t.y[i], row_begin);
      } else if (dys[i] > 0) {
        init_edge(upper[nu++], dxs[i], dys[i], t.x[i], t.y[i], row_begin);
      }
    }
    // A positive-area triangle has at least one edge of each kind.
    if (nl == 0 || nu == 0) continue;
    if (nl == 1) neutral_edge(lower[1]);
    if (nu == 1) neutral_edge(upper[1]);
    RowWriter<S> rw(t, target);
    const int c0 = c0u;
    const int groups = (c1 - c0) / S::kLanes + 1;
    if (groups <= kFixedGroups) {
      for (std::int32_t y = row_begin; y < row_end; ++y) {
        std::int64_t lo = -lower[0].q > -lower[1].q ? -lower[0].q : -lower[1].q;
        std::int64_t hi = upper[0].q < upper[1].q ? upper[0].q : upper[1].q;
        lo = lo > c0 ? lo : c0;
        hi = hi < c1 ? hi : c1;
        rw.set_row(y);
        fill_fixed<S>(rw, c0, groups, static_cast<int>(lo), static_cast<int>(hi));
        step_edge(lower[0]);
        step_edge(lower[1]);
        step_edge(upper[0]);
        step_edge(upper[1]);
      }
      continue;
    }
    for (std::int32_t y = row_begin; y < row_end; ++y) {
      std::int64_t lo = -lower[0].q > -lower[1].q ? -lower[0].q : -lower[1].q;
      std::int64_t hi = upper[0].q < upper[1].q ? upper[0].q : upper[1].q;
      lo = lo > 0 ? lo : 0;
      hi = hi < last_col ? hi : last_col;
      if (lo <= hi) {
        rw.set_row(y);
        fill_span<S>(rw, static_cast<int>(lo), static_cast<int>(hi));
      }
      step_edge(lower[0]);
      step_edge(lower[1]);
      step_edge(upper[0]);
      step_edge(upper[1]);
    }
  }
}

// Stores L lanes at p, or only the first `count` of them.
template <class S>
inline void store_f(float* p, typename S::F v, int count) {
  if (count == S::kLanes) {
    S::fstoreu(p, v);
  } else {
    alignas(64) float tmp[S::kLanes];
    S::fstoreu(tmp, v);
    std::memcpy(p, tmp, sizeof(float) * static_cast<std::size_t>(count));
  }
}
template <class S>
inline void store_i(std::int32_t* p, typename S::I v, int count) {
  if (count == S::kLanes) {
    S::istoreu(p, v);
  } else {
    alignas(64) std::int32_t tmp[S::kLanes];
    S::istoreu(tmp, v);
    std::memcpy(p, tmp, sizeof(std::int32_t) * static_cast<std::size_t>(count));
  }
}

template <class S, ResolveLevel kLevel>
void resolve_level(const RasterTarget& target, const ResolveFrame& fr, const ResolveInput& in,
                   const ResolveOutput& out) {
  using F = typename S::F;
  using I = typename S::I;
  constexpr int L = S::kLanes;
  constexpr bool surface = kLevel != ResolveLevel::kDepth;
  constexpr bool normals = kLevel == ResolveLevel::kNormals;
  const int W = target.width;
  const int full_end = W - W % L;  // groups [0, full_end) are complete
  const F zero = S::fset(0.0f), one = S::fset(1.0f);
  const F nan = S::fset(std::numeric_limits<float>::quiet_NaN());
  const I minus_one = S::iset(-1);
  const I iota = S::iota();
  const F ox = S::fset(fr.o[0]), oy = S::fset(fr.o[1]), oz = S::fset(fr.o[2]);
  const F dux = S::fset(fr.du[0]), duy = S::fset(fr.du[1]), duz = S::fset(fr.du[2]);
  // Local copies: the partial-group stores (memcpy) could otherwise alias the structs, and the
  // compiler would reload every pointer per group.
  float* const src_w = target.w;
  const std::int32_t* const src_id = target.id;
  const float* const src_l1 = target.l1;
  const float* const src_l2 = target.l2;
  const float* const vnormals = in.vertex_normals;
  std::int32_t* const o_id = out.id;
  float* const o_depth = out.depth;
  float* const o_px = out.px;
  float* const o_py = out.py;
  float* const o_pz = out.pz;
  float* const o_b1 = out.b1;
  float* const o_b2 = out.b2;
  float* const o_nx = out.nx;
  float* const o_ny = out.ny;
  float* const o_nz = out.nz;
  const std::size_t stride = static_cast<std::size_t>(target.stride);
  for (int y = target.row0; y < target.row0 + target.rows; ++y) {
    const float yf = static_cast<float>(y);
    const F drx = S::fset(fr.d0[0] + yf * fr.dv[0]);
    const F dry = S::fset(fr.d0[1] + yf * fr.dv[1]);
    const F drz = S::fset(fr.d0[2] + yf * fr.dv[2]);
    const std::size_t src_row = static_cast<std::size_t>(y - target.row0) * stride;
    const std::size_t dst_row = static_cast<std::size_t>(y) * static_cast<std::size_t>(W);
    // One group of `count` pixels from column gx (count == L except at the end of a row).
    auto group = [&](int gx, int count) {
      const std::size_t o = dst_row + static_cast<std::size_t>(gx);
      const std::size_t si = src_row + static_cast<std::size_t>(gx);
      const I ids = S::iloadu(src_id + si);
      const F w = S::floadu(src_w + si);
      S::fstoreu(src_w + si, zero);  // clears the next frame's z-buffer (line in cache)
      const F valid = S::fcmpgt(w, zero);
      const int vm = S::movemask(valid);
      const F z = S::fdiv(one, w);  // +inf where empty
      if (vm == 0) {
        store_i<S>(o_id + o, minus_one, count);
        store_f<S>(o_depth + o, z, count);
        if constexpr (surface) {
          store_f<S>(o_px + o, nan, count);
          store_f<S>(o_py + o, nan, count);
          store_f<S>(o_pz + o, nan, count);
          store_f<S>(o_b1 + o, nan, count);
          store_f<S>(o_b2 + o, nan, count);
        }
        if constexpr (normals) {
          store_f<S>(o_nx + o, nan, count);
          store_f<S>(o_ny + o, nan, count);
          store_f<S>(o_nz + o, nan, count);
        }
        return;
      }
      store_i<S>(o_id + o, S::iblend(minus_one, ids, valid), count);
      store_f<S>(o_depth + o, z, count);
      if constexpr (surface) {
        // p = o + Z (d_row + u du)
        const F u = S::itof(S::iadd(S::iset(gx), iota));
        const F px = S::fadd(ox, S::fmul(z, S::fadd(drx, S::fmul(u, dux))));
        const F py = S::fadd(oy, S::fmul(z, S::fadd(dry, S::fmul(u, duy))));
        const F pz = S::fadd(oz, S::fmul(z, S::fadd(drz, S::fmul(u, duz))));
        // b_k = Z L_k, L_k interpolated by the raster pass.
        const F c1 = S::fmul(S::floadu(src_l1 + si), z);
        const F c2 = S::fmul(S::floadu(src_l2 + si), z);
        store_f<S>(o_px + o, S::fblend(nan, px, valid), count);
        store_f<S>(o_py + o, S::fblend(nan, py, valid), count);
        store_f<S>(o_pz + o, S::fblend(nan, pz, valid), count);
        store_f<S>(o_b1 + o, S::fblend(nan, c1, valid), count);
        store_f<S>(o_b2 + o, S::fblend(nan, c2, valid), count);
        if constexpr (normals) {
          // n = (1 - b1 - b2) n0 + b1 n1 + b2 n2 of each face in the group.
          F nx = nan, ny = nan, nz = nan;
          const F c0 = S::fsub(S::fsub(one, c1), c2);
          alignas(64) std::int32_t idbuf[L];
          S::istoreu(idbuf, ids);
          int remaining = vm;
          while (remaining != 0) {
            const std::int32_t id = idbuf[__builtin_ctz(static_cast<unsigned>(remaining))];
            const F m = S::fand(S::fmask_of(S::icmpeq(ids, S::iset(id))), valid);
            remaining &= ~S::movemask(m);
            const float* vn = vnormals + 9 * static_cast<std::size_t>(id);
            F n[3];
            for (int k = 0; k < 3; ++k) {
              n[k] = S::fadd(S::fadd(S::fmul(c0, S::fset(vn[k])), S::fmul(c1, S::fset(vn[3 + k]))),
                             S::fmul(c2, S::fset(vn[6 + k])));
            }
            nx = S::fblend(nx, n[0], m);
            ny = S::fblend(ny, n[1], m);
            nz = S::fblend(nz, n[2], m);
          }
          const F len =
              S::fsqrt(S::fadd(S::fadd(S::fmul(nx, nx), S::fmul(ny, ny)), S::fmul(nz, nz)));
          store_f<S>(o_nx + o, S::fdiv(nx, len), count);
          store_f<S>(o_ny + o, S::fdiv(ny, len), count);
          store_f<S>(o_nz + o, S::fdiv(nz, len), count);
        }
      }
    };
    for (int gx = 0; gx < full_end; gx += L) group(gx, L);
    if (full_end < W) group(full_end, W - full_end);
  }
}

template <class S>
void resolve_impl(const RasterTarget& target, const ResolveFrame& fr, const ResolveInput& in,
                  const ResolveOutput& out) {
  switch (out.level) {
    case ResolveLevel::kDepth:
      resolve_level<S, ResolveLevel::kDepth>(target, fr, in, out);
      break;
    case ResolveLevel::kSurface:
      resolve_level<S, ResolveLevel::kSurface>(target, fr, in, out);
      break;
    case ResolveLevel::kNormals:
      resolve_level<S, ResolveLevel::kNormals>(target, fr, in, out);
      break;
  }
}

// CameraFrame::transform (raster_frame.h) of n points given as coordinate planes, kLanes of D at
// a time, into the planes of `out` (whole groups: inputs and outputs hold n rounded up to the
// lane count). The scalar snap's double operations in the same order, so the same results bit
// for bit (tested). D provides: kLanes; V (double vector), Q (int64 vector), M (lane mask);
//   dset(double) dload_f(const float*) (kLanes floats, widened) dadd dsub dmul ddiv
//   dge(a, b) (a ≥ b, false for NaN) dabs_le(a, b) (|a| ≤ b, false for NaN) mand(m, n)
//   round_i64(V) (nearest, ties to even: cvtsd2si in the default mode; valid for |a| < 2^51)
//   qset(int64) qselect(m, a, b) = m ? b : a  qlt qgt (int64 compares → M) qor
//   dstore(double*, V) qstore(int64*, Q) store_low32(uint32*, Q) (values below 2^31)
template <class D>
void transform_vertices_impl(const float* x, const float* y, const float* z, std::size_t n,
                             const VertexTransform& vt, const CamVertexPlanes& out) {
  using V = typename D::V;
  using Q = typename D::Q;
  using M = typename D::M;
  V r[3][3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r[i][j] = D::dset(vt.R[i][j]);
  }
  const V t0 = D::dset(vt.t[0]), t1 = D::dset(vt.t[1]), t2 = D::dset(vt.t[2]);
  const V fx = D::dset(vt.fx), fy = D::dset(vt.fy), cx = D::dset(vt.cx), cy = D::dset(vt.cy);
  const V near = D::dset(vt.near), one = D::dset(1.0), guard = D::dset(kGuardBandPx);
  const V scale = D::dset(static_cast<double>(kSubpixelScale));
  const Q xmax = D::qset(vt.xmax), ymax = D::qset(vt.ymax), zero = D::qset(0);
  for (std::size_t i = 0; i < n; i += D::kLanes) {
    const V d0 = D::dsub(D::dload_f(x + i), t0);
    const V d1 = D::dsub(D::dload_f(y + i), t1);
    const V d2 = D::dsub(D::dload_f(z + i), t2);
    V p[3];
    for (int k = 0; k < 3; ++k) {
      p[k] = D::dadd(D::dadd(D::dmul(r[0][k], d0), D::dmul(r[1][k], d1)), D::dmul(r[2][k], d2));
    }
    const M in_front = D::dge(p[2], near);
    const V iz = D::ddiv(one, p[2]);
    const V u = D::dadd(D::dmul(D::dmul(fx, p[0]), iz), cx);
    const V w = D::dadd(D::dmul(D::dmul(fy, p[1]), iz), cy);
    const M in_guard = D::mand(D::dabs_le(u, guard), D::dabs_le(w, guard));
    const M ok = D::mand(in_front, in_guard);
    // Flagged lanes: X = Y = 0 and no outcode, as the scalar snap leaves them.
    const Q X = D::qselect(ok, zero, D::round_i64(D::dmul(u, scale)));
    const Q Y = D::qselect(ok, zero, D::round_i64(D::dmul(w, scale)));
    Q code = D::qselect(D::qlt(X, zero), zero, D::qset(1));
    code = D::qor(code, D::qselect(D::qgt(X, xmax), zero, D::qset(2)));
    code = D::qor(code, D::qselect(D::qlt(Y, zero), zero, D::qset(4)));
    code = D::qor(code, D::qselect(D::qgt(Y, ymax), zero, D::qset(8)));
    code = D::qselect(ok, zero, code);
    // In front: 0 in the guard band, else kOutsideGuard; behind the near plane: kBehindNear.
    const Q flags = D::qselect(in_front, D::qset(kBehindNear),
                               D::qselect(in_guard, D::qset(kOutsideGuard), zero));
    D::dstore(out.x + i, p[0]);
    D::dstore(out.y + i, p[1]);
    D::dstore(out.z + i, p[2]);
    D::qstore(out.X + i, X);
    D::qstore(out.Y + i, Y);
    D::store_low32(out.flags + i, flags);
    D::store_low32(out.outcode + i, code);
  }
}

}  // namespace
