// Private to mapping/: scan conversion and resolve kernels, written once over a SIMD traits
// type `S` and included by raster_sse2.cc / raster_avx2.cc / raster_scalar.cc inside their own
// namespace (so each instruction set gets its own symbols; nothing here may be shared inline
// code). Every lane runs the same IEEE operations in the same order (no FMA: the AVX2 unit is
// compiled with -ffp-contract=off), so results do not depend on the vector width.
//
// S provides: kLanes; F (float vector), I (int32 vector); and static functions
//   fset(float) iset(int) iota() floadu(p) fstoreu(p, v) iloadu(p) istoreu(p, v)
//   fadd fsub fmul fdiv fsqrt fcmpgt(a, b) fand fandnot(a, b)=~a&b for floats
//   icmpgt icmpeq iandnot(a, b)=~a&b itof(I) fmask_of(I) imask_of(F)
//   fblend(a, b, m) = m ? b : a   iblend(a, b, mF) = mF ? b : a   movemask(F) -> int

// The including file provides <cstdint>, <cstring>, <limits> and raster_setup.h.

namespace {

// Exact floor division, b > 0.
inline std::int64_t floor_div(std::int64_t a, std::int64_t b) {
  std::int64_t q = a / b;
  if ((a % b != 0) && (a < 0)) --q;
  return q;
}

// One edge's bound on a row: lower (x ≥ -q), upper (x ≤ q) or horizontal (row all/none).
struct EdgeWalk {
  enum Kind : int { kLower, kUpper, kFlat } kind;
  std::int64_t q, r, den, sq, sr;  // q = floor(M / den), 0 ≤ r < den; per-row step (sq, sr)
  std::int64_t m, ms;              // kFlat: M and its step
};

// Edge a→b of a positive-area triangle; M(y) = dx (256 y - ya) + dy xa + bias, and the sample
// (x, y) is inside the edge iff -256 dy x + M(y) ≥ 0.
inline void init_edge(EdgeWalk& e, std::int64_t xa, std::int64_t ya, std::int64_t xb,
                      std::int64_t yb, std::int32_t row) {
  const std::int64_t dx = xb - xa, dy = yb - ya;
  const std::int64_t bias = (dy < 0 || (dy == 0 && dx > 0)) ? 0 : -1;  // top-left rule
  const std::int64_t M = dx * (std::int64_t{row} * kSubpixelScale - ya) + dy * xa + bias;
  const std::int64_t step = dx * kSubpixelScale;
  if (dy == 0) {
    e.kind = EdgeWalk::kFlat;
    e.m = M;
    e.ms = step;
    e.q = e.r = e.den = e.sq = e.sr = 0;
    return;
  }
  e.kind = dy < 0 ? EdgeWalk::kLower : EdgeWalk::kUpper;
  e.den = (dy < 0 ? -dy : dy) * kSubpixelScale;
  e.q = floor_div(M, e.den);
  e.r = M - e.q * e.den;
  e.sq = floor_div(step, e.den);
  e.sr = step - e.sq * e.den;
  e.m = e.ms = 0;
}

inline void step_edge(EdgeWalk& e) {
  if (e.kind == EdgeWalk::kFlat) {
    e.m += e.ms;
    return;
  }
  e.q += e.sq;
  e.r += e.sr;
  if (e.r >= e.den) {
    ++e.q;
    e.r -= e.den;
  }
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

template <class S>
void rasterize_impl(const RasterTriangle* tris, std::size_t n, const RasterTarget& target) {
  const std::int64_t last_col = target.width - 1;
  for (std::size_t k = 0; k < n; ++k) {
    const RasterTriangle& t = tris[k];
    EdgeWalk e[3];
    init_edge(e[0], t.x[0], t.y[0], t.x[1], t.y[1], t.row_begin);
    init_edge(e[1], t.x[1], t.y[1], t.x[2], t.y[2], t.row_begin);
    init_edge(e[2], t.x[2], t.y[2], t.x[0], t.y[0], t.row_begin);
    for (std::int32_t y = t.row_begin; y < t.row_end; ++y) {
      std::int64_t lo = 0, hi = last_col;
      for (int i = 0; i < 3; ++i) {
        switch (e[i].kind) {
          case EdgeWalk::kLower:
            lo = -e[i].q > lo ? -e[i].q : lo;
            break;
          case EdgeWalk::kUpper:
            hi = e[i].q < hi ? e[i].q : hi;
            break;
          case EdgeWalk::kFlat:
            if (e[i].m < 0) hi = -1;
            break;
        }
      }
      if (lo <= hi) {
        const float crow = t.w_b * static_cast<float>(y) + t.w_c;
        const std::size_t row = static_cast<std::size_t>(y) * target.stride;
        fill_span<S>(target.w + row, target.id + row, static_cast<int>(lo),
                     static_cast<int>(hi), t.w_a, crow, t.id);
      }
      step_edge(e[0]);
      step_edge(e[1]);
      step_edge(e[2]);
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
      store_i<S>(out.id + o, S::iblend(minus_one, ids, valid), count);
      store_f<S>(out.depth + o, z, count);
      if (!surface) continue;
      if (vm == 0) {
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
      // p = o + Z (d_row + u du)
      const F u = S::itof(S::iadd(S::iset(gx), iota));
      const F px = S::fadd(ox, S::fmul(z, S::fadd(drx, S::fmul(u, dux))));
      const F py = S::fadd(oy, S::fmul(z, S::fadd(dry, S::fmul(u, duy))));
      const F pz = S::fadd(oz, S::fmul(z, S::fadd(drz, S::fmul(u, duz))));
      F b1 = nan, b2 = nan, nx = nan, ny = nan, nz = nan;
      alignas(64) std::int32_t idbuf[L];
      S::istoreu(idbuf, ids);
      int remaining = vm;
      while (remaining != 0) {
        const int lane = __builtin_ctz(static_cast<unsigned>(remaining));
        const std::int32_t id = idbuf[lane];
        const F m = S::fand(S::fmask_of(S::icmpeq(ids, S::iset(id))), valid);
        remaining &= ~S::movemask(m);
        const ResolveTriangle& rt = in.triangles[id];
        const F qx = S::fsub(px, S::fset(rt.p0[0]));
        const F qy = S::fsub(py, S::fset(rt.p0[1]));
        const F qz = S::fsub(pz, S::fset(rt.p0[2]));
        const F c1 = S::fadd(S::fadd(S::fmul(S::fset(rt.g1[0]), qx), S::fmul(S::fset(rt.g1[1]), qy)),
                             S::fmul(S::fset(rt.g1[2]), qz));
        const F c2 = S::fadd(S::fadd(S::fmul(S::fset(rt.g2[0]), qx), S::fmul(S::fset(rt.g2[1]), qy)),
                             S::fmul(S::fset(rt.g2[2]), qz));
        b1 = S::fblend(b1, c1, m);
        b2 = S::fblend(b2, c2, m);
        if (normals) {
          const float* vn = in.vertex_normals + 9 * static_cast<std::size_t>(id);
          const F c0 = S::fsub(S::fsub(one, c1), c2);
          for (int k = 0; k < 3; ++k) {
            const F v = S::fadd(S::fadd(S::fmul(c0, S::fset(vn[k])), S::fmul(c1, S::fset(vn[3 + k]))),
                                S::fmul(c2, S::fset(vn[6 + k])));
            if (k == 0) nx = S::fblend(nx, v, m);
            if (k == 1) ny = S::fblend(ny, v, m);
            if (k == 2) nz = S::fblend(nz, v, m);
          }
        }
      }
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
