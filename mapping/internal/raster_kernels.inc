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

// Depth-tests and writes samples x0..x1 (inclusive) of one row.
template <class S>
inline void fill_span(float* wrow, std::int32_t* idrow, int x0, int x1, float a, float crow,
                      std::int32_t id) {
  constexpr int L = S::kLanes;
  const typename S::F va = S::fset(a), vc = S::fset(crow);
  const typename S::I vid = S::iset(id);
  const typename S::I vx0 = S::iset(x0), vx1 = S::iset(x1);
  const typename S::I iota = S::iota();
  for (int gx = x0 & ~(L - 1); gx <= x1; gx += L) {
    const typename S::I lane = S::iadd(S::iset(gx), iota);
    // in range: !(x0 > lane) && !(lane > x1)
    const typename S::I out = S::ior(S::icmpgt(vx0, lane), S::icmpgt(lane, vx1));
    const typename S::F w = S::fadd(S::fmul(va, S::itof(lane)), vc);
    const typename S::F cur = S::floadu(wrow + gx);
    const typename S::F m = S::fandnot(S::fmask_of(out), S::fcmpgt(w, cur));
    S::fstoreu(wrow + gx, S::fblend(cur, w, m));
    S::istoreu(idrow + gx, S::iblend(S::iloadu(idrow + gx), vid, m));
  }
}

// Small triangles: every row tests the same `groups` groups starting at column c0 (unaligned),
// masked to [lo, hi]; a constant trip count per triangle keeps the branches predictable.
template <class S>
inline void fill_fixed(float* wrow, std::int32_t* idrow, int c0, int groups, int lo, int hi,
                       float a, float crow, std::int32_t id) {
  constexpr int L = S::kLanes;
  const typename S::F va = S::fset(a), vc = S::fset(crow);
  const typename S::I vid = S::iset(id);
  const typename S::I vlo = S::iset(lo), vhi = S::iset(hi);
  typename S::I lane = S::iadd(S::iset(c0), S::iota());
  const typename S::I step = S::iset(L);
  for (int g = 0; g < groups; ++g) {
    const int gx = c0 + g * L;
    const typename S::I out = S::ior(S::icmpgt(vlo, lane), S::icmpgt(lane, vhi));
    const typename S::F w = S::fadd(S::fmul(va, S::itof(lane)), vc);
    const typename S::F cur = S::floadu(wrow + gx);
    const typename S::F m = S::fandnot(S::fmask_of(out), S::fcmpgt(w, cur));
    S::fstoreu(wrow + gx, S::fblend(cur, w, m));
    S::istoreu(idrow + gx, S::iblend(S::iloadu(idrow + gx), vid, m));
    lane = S::iadd(lane, step);
  }
}

template <class S>
void rasterize_impl(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  const std::int64_t last_col = target.width - 1;
  for (std::size_t k = 0; k < n; ++k) {
    const RasterTriangle& t = tris[k];
    std::int32_t row_begin = t.row_begin, row_end = t.row_end;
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
    float crow = 0;
    const float wb = t.w_b, wc = t.w_c;
    // Pixel columns of the bounding box.
    const std::int64_t bx0 = (min3(t.x[0], t.x[1], t.x[2]) + kSubpixelScale - 1) >> kSubpixelBits;
    const std::int64_t bx1 = max3(t.x[0], t.x[1], t.x[2]) >> kSubpixelBits;
    const int c0 = static_cast<int>(bx0 > 0 ? bx0 : 0);
    const int c1 = static_cast<int>(bx1 < last_col ? bx1 : last_col);
    const int groups = (c1 - c0) / S::kLanes + 1;
    // Small triangles: edge functions per sample in int32 SIMD lanes. Exact: with vertex extents
    // ≤ kSmallExtentPx the values within the scanned block stay below 2^30 in magnitude.
    const std::int64_t ext_x = max3(t.x[0], t.x[1], t.x[2]) - min3(t.x[0], t.x[1], t.x[2]);
    const std::int64_t ext_y = max3(t.y[0], t.y[1], t.y[2]) - min3(t.y[0], t.y[1], t.y[2]);
    if (ext_x <= kSmallExtentPx * kSubpixelScale && ext_y <= kSmallExtentPx * kSubpixelScale) {
      typename S::I e_row[3], e_dy[3], e_dx[3];
      const typename S::I iota = S::iota();
      for (int i = 0; i < 3; ++i) {
        const std::int64_t bias = (dys[i] < 0 || (dys[i] == 0 && dxs[i] > 0)) ? 0 : -1;
        // E_i(x, y) + bias at (c0, row_begin), and its steps per column and per row.
        const std::int64_t e0 = dxs[i] * (std::int64_t{t.row_begin} * kSubpixelScale - t.y[i]) -
                                dys[i] * (std::int64_t{c0} * kSubpixelScale - t.x[i]) + bias;
        const std::int32_t a = static_cast<std::int32_t>(-dys[i] * kSubpixelScale);
        e_row[i] = S::iadd(S::iset(static_cast<std::int32_t>(e0)), S::iramp(a));
        e_dy[i] = S::iset(static_cast<std::int32_t>(dxs[i] * kSubpixelScale));
        e_dx[i] = S::iset(a * S::kLanes);
      }
      const typename S::I minus1 = S::iset(-1);
      const typename S::I vid = S::iset(t.id);
      const typename S::F va = S::fset(t.w_a);
      const typename S::I step = S::iset(S::kLanes);
      const typename S::I lane0 = S::iadd(S::iset(c0), iota);
      for (std::int32_t y = t.row_begin; y < t.row_end; ++y) {
        const std::size_t row = static_cast<std::size_t>(y) * target.stride;
        float* wrow = target.w + row;
        std::int32_t* idrow = target.id + row;
        const typename S::F vc = S::fset(wb * static_cast<float>(y) + wc);
        typename S::I e0 = e_row[0], e1 = e_row[1], e2 = e_row[2], lane = lane0;
        for (int g = 0; g < groups; ++g) {
          const int gx = c0 + g * S::kLanes;
          const typename S::I inside = S::icmpgt(S::ior(S::ior(e0, e1), e2), minus1);
          const typename S::F w = S::fadd(S::fmul(va, S::itof(lane)), vc);
          const typename S::F cur = S::floadu(wrow + gx);
          const typename S::F m = S::fand(S::fmask_of(inside), S::fcmpgt(w, cur));
          S::fstoreu(wrow + gx, S::fblend(cur, w, m));
          S::istoreu(idrow + gx, S::iblend(S::iloadu(idrow + gx), vid, m));
          e0 = S::iadd(e0, e_dx[0]);
          e1 = S::iadd(e1, e_dx[1]);
          e2 = S::iadd(e2, e_dx[2]);
          lane = S::iadd(lane, step);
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
    if (groups <= kFixedGroups) {
      for (std::int32_t y = row_begin; y < row_end; ++y) {
        std::int64_t lo = -lower[0].q > -lower[1].q ? -lower[0].q : -lower[1].q;
        std::int64_t hi = upper[0].q < upper[1].q ? upper[0].q : upper[1].q;
        lo = lo > c0 ? lo : c0;
        hi = hi < c1 ? hi : c1;
        crow = wb * static_cast<float>(y) + wc;
        const std::size_t row = static_cast<std::size_t>(y) * target.stride;
        fill_fixed<S>(target.w + row, target.id + row, c0, groups, static_cast<int>(lo),
                      static_cast<int>(hi), t.w_a, crow, t.id);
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
        crow = wb * static_cast<float>(y) + wc;
        const std::size_t row = static_cast<std::size_t>(y) * target.stride;
        fill_span<S>(target.w + row, target.id + row, static_cast<int>(lo),
                     static_cast<int>(hi), t.w_a, crow, t.id);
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

template <class S>
void resolve_impl(const RasterTarget& target, const ResolveFrame& fr, const ResolveInput& in,
                  const ResolveOutput& out) {
  using F = typename S::F;
  using I = typename S::I;
  constexpr int L = S::kLanes;
  const int W = target.width;
  const F zero = S::fset(0.0f), one = S::fset(1.0f);
  const F nan = S::fset(std::numeric_limits<float>::quiet_NaN());
  const I minus_one = S::iset(-1);
  const I iota = S::iota();
  const F ox = S::fset(fr.o[0]), oy = S::fset(fr.o[1]), oz = S::fset(fr.o[2]);
  const F dux = S::fset(fr.du[0]), duy = S::fset(fr.du[1]), duz = S::fset(fr.du[2]);
  const bool surface = out.level != ResolveLevel::kDepth;
  const bool normals = out.level == ResolveLevel::kNormals;
  for (int y = 0; y < target.height; ++y) {
    const float yf = static_cast<float>(y);
    const F drx = S::fset(fr.d0[0] + yf * fr.dv[0]);
    const F dry = S::fset(fr.d0[1] + yf * fr.dv[1]);
    const F drz = S::fset(fr.d0[2] + yf * fr.dv[2]);
    const std::size_t src_row = static_cast<std::size_t>(y) * target.stride;
    const std::size_t dst_row = static_cast<std::size_t>(y) * W;
    for (int gx = 0; gx < W; gx += L) {
      const int count = W - gx < L ? W - gx : L;
      const std::size_t o = dst_row + gx;
      const I ids = S::iloadu(target.id + src_row + gx);
      const F w = S::floadu(target.w + src_row + gx);
      const F valid = S::fcmpgt(w, zero);
      const int vm = S::movemask(valid);
      const F z = S::fdiv(one, w);  // +inf where empty
      if (vm == 0) {
        store_i<S>(out.id + o, minus_one, count);
        store_f<S>(out.depth + o, z, count);
        if (!surface) continue;
        store_f<S>(out.px + o, nan, count);
        store_f<S>(out.py + o, nan, count);
        store_f<S>(out.pz + o, nan, count);
        store_f<S>(out.b1 + o, nan, count);
        store_f<S>(out.b2 + o, nan, count);
        if (normals) {
          store_f<S>(out.nx + o, nan, count);
          store_f<S>(out.ny + o, nan, count);
          store_f<S>(out.nz + o, nan, count);
        }
        continue;
      }
      alignas(64) std::int32_t idbuf[L];
      S::istoreu(idbuf, ids);
      if (!surface) {
        // Slots → face ids, one distinct slot at a time.
        I faces = minus_one;
        int remaining = vm;
        while (remaining != 0) {
          const std::int32_t id = idbuf[__builtin_ctz(static_cast<unsigned>(remaining))];
          const F m = S::fand(S::fmask_of(S::icmpeq(ids, S::iset(id))), valid);
          remaining &= ~S::movemask(m);
          faces = S::iblend(faces, S::iset(in.slot_face[id]), m);
        }
        store_i<S>(out.id + o, faces, count);
        store_f<S>(out.depth + o, z, count);
        continue;
      }
      store_f<S>(out.depth + o, z, count);
      // p = o + Z (d_row + u du)
      const F u = S::itof(S::iadd(S::iset(gx), iota));
      const F px = S::fadd(ox, S::fmul(z, S::fadd(drx, S::fmul(u, dux))));
      const F py = S::fadd(oy, S::fmul(z, S::fadd(dry, S::fmul(u, duy))));
      const F pz = S::fadd(oz, S::fmul(z, S::fadd(drz, S::fmul(u, duz))));
      F b1 = nan, b2 = nan, nx = nan, ny = nan, nz = nan;
      // Barycentrics (and the interpolated normal) of face `id` for all lanes.
      auto face_terms = [&](std::int32_t id, F& c1, F& c2, F* n) {
        const ResolveTriangle& rt = in.triangles[id];
        const F du = S::fsub(u, S::fset(rt.uc));
        const float dv = yf - rt.vc;
        const float r1 = rt.b1 * dv + rt.g1, r2 = rt.b2 * dv + rt.g2;
        c1 = S::fmul(S::fadd(S::fmul(S::fset(rt.a1), du), S::fset(r1)), z);
        c2 = S::fmul(S::fadd(S::fmul(S::fset(rt.a2), du), S::fset(r2)), z);
        if (normals) {
          const float* vn = in.vertex_normals + 9 * static_cast<std::size_t>(id);
          const F c0 = S::fsub(S::fsub(one, c1), c2);
          for (int k = 0; k < 3; ++k) {
            n[k] = S::fadd(S::fadd(S::fmul(c0, S::fset(vn[k])), S::fmul(c1, S::fset(vn[3 + k]))),
                           S::fmul(c2, S::fset(vn[6 + k])));
          }
        }
      };
      I faces = minus_one;
      int remaining = vm;
      while (remaining != 0) {
        const std::int32_t id = idbuf[__builtin_ctz(static_cast<unsigned>(remaining))];
        const F m = S::fand(S::fmask_of(S::icmpeq(ids, S::iset(id))), valid);
        remaining &= ~S::movemask(m);
        faces = S::iblend(faces, S::iset(in.slot_face[id]), m);
        F c1, c2, n[3];
        face_terms(id, c1, c2, n);
        b1 = S::fblend(b1, c1, m);
        b2 = S::fblend(b2, c2, m);
        if (normals) {
          nx = S::fblend(nx, n[0], m);
          ny = S::fblend(ny, n[1], m);
          nz = S::fblend(nz, n[2], m);
        }
      }
      store_i<S>(out.id + o, faces, count);
      store_f<S>(out.px + o, S::fblend(nan, px, valid), count);
      store_f<S>(out.py + o, S::fblend(nan, py, valid), count);
      store_f<S>(out.pz + o, S::fblend(nan, pz, valid), count);
      store_f<S>(out.b1 + o, b1, count);
      store_f<S>(out.b2 + o, b2, count);
      if (normals) {
        const F len = S::fsqrt(S::fadd(S::fadd(S::fmul(nx, nx), S::fmul(ny, ny)), S::fmul(nz, nz)));
        store_f<S>(out.nx + o, S::fdiv(nx, len), count);
        store_f<S>(out.ny + o, S::fdiv(ny, len), count);
        store_f<S>(out.nz + o, S::fdiv(nz, len), count);
      }
    }
  }
}

}  // namespace
