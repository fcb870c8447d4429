#include "sim/fibre_field.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>
#include <stdexcept>

#include "geometry/validation.h"

// The model is documented in docs/fibre-field.md; the short version:
//
// Lattice. (s, t) = coordinates of the point's (x, y) along the warp direction d = (cos ψ, sin ψ)
// and across it (d⊥ = (−sin ψ, cos ψ)). The material lattice coordinates are displaced:
//   s' = s − v(s, t),   t' = t − u(s, t)
// where u (across the warp) and v (along the warp, i.e. across the weft) are the sums of the
// waviness random fields and the misalignment patch. Warp fibres are the lines t' = const, weft
// fibres the lines s' = const, so their in-plane directions are exactly
//   warp ∝ (1 − ∂u/∂t, ∂u/∂s),   weft ∝ (∂v/∂t, 1 − ∂v/∂s)        (in the (d, d⊥) basis)
// and tows, gaps and striations follow the fibres. Tow (i, j) = (⌊s'/w⌋, ⌊t'/w⌋).

namespace cfrp::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr int kWavinessModes = 24;

// splitmix64: deterministic hashing of (seed, tow index) for per-tow striation phases.
std::uint64_t mix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}
double unit_from_bits(std::uint64_t x) { return static_cast<double>(x >> 11) * 0x1.0p-53; }

// Portable draws (std::normal_distribution is implementation-defined): mt19937_64 + Box–Muller.
class Draws {
 public:
  explicit Draws(std::uint64_t seed) : engine_(seed) {}
  double uniform() { return unit_from_bits(engine_()); }
  double normal() {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }

 private:
  std::mt19937_64 engine_;
};

struct Displacement {
  double value = 0, d_ds = 0, d_dt = 0;
  Displacement& operator+=(const Displacement& o) {
    value += o.value;
    d_ds += o.d_ds;
    d_dt += o.d_dt;
    return *this;
  }
};

// sin and cos of x together, branch-free (libm's sincos was ~60 % of the renderer's time).
// Absolute error vs libm (measured): 2e−16 for |x| < 1e3, 2e−15 for |x| < 1e5, 2e−13 at 1e7
// (the long double π/2 limits the reduction); |x| ≥ 2^26 and non-finite x go to libm.
// Cody–Waite reduction by π/2 in three parts (26, 26 and 53 bits, so q·part is exact), then the
// Taylor series on [−π/4, π/4] (degree 17 for sin, 18 for cos: truncation < 1e−19) and the
// quadrant swap.
constexpr double truncate_mantissa(double x, int keep_bits) {
  const std::uint64_t mask = ~((std::uint64_t{1} << (52 - keep_bits)) - 1);
  return std::bit_cast<double>(std::bit_cast<std::uint64_t>(x) & mask);
}
constexpr long double kHalfPiL = 1.5707963267948966192313216916397514L;
constexpr double kHalfPiA = truncate_mantissa(static_cast<double>(kHalfPiL), 25);
constexpr double kHalfPiB = truncate_mantissa(static_cast<double>(kHalfPiL - kHalfPiA), 25);
constexpr double kHalfPiC = static_cast<double>(kHalfPiL - kHalfPiA - kHalfPiB);
constexpr double kTwoOverPi = static_cast<double>(1.0L / kHalfPiL);

struct SinCos {
  double s, c;
};

inline SinCos sincos_kernel(double x) {
  constexpr double kRound = 0x1.8p52;  // adding it rounds to an integer (|y| < 2^51)
  const double shifted = x * kTwoOverPi + kRound;
  // The low mantissa bits of `shifted` hold q (two's complement): its quadrant is q mod 4.
  const std::uint64_t q = std::bit_cast<std::uint64_t>(shifted);
  const double qf = shifted - kRound;
  const double r = ((x - qf * kHalfPiA) - qf * kHalfPiB) - qf * kHalfPiC;
  const double r2 = r * r;
  // sin r = r + r³·Σ_k a_k r^{2k}, cos r = 1 − r²/2 + r⁴·Σ_k b_k r^{2k} (Taylor: a_k =
  // (−1)^{k+1} / (2k+3)!, b_k = (−1)^k / (2k+4)!), by Horner.
  constexpr double kSin[] = {
      -1.0 / 6,        1.0 / 120,        -1.0 / 5040,          1.0 / 362880,
      -1.0 / 39916800, 1.0 / 6227020800, -1.0 / 1307674368000, 1.0 / 355687428096000};
  constexpr double kCos[] = {
      1.0 / 24,        -1.0 / 720,         1.0 / 40320,          -1.0 / 3628800,
      1.0 / 479001600, -1.0 / 87178291200, 1.0 / 20922789888000, -1.0 / 6402373705728000};
  double ps = kSin[7], pc = kCos[7];
  for (int k = 6; k >= 0; --k) {
    ps = kSin[k] + r2 * ps;
    pc = kCos[k] + r2 * pc;
  }
  const std::uint64_t sr = std::bit_cast<std::uint64_t>(r + r * r2 * ps);
  const std::uint64_t cr = std::bit_cast<std::uint64_t>(1.0 - 0.5 * r2 + r2 * r2 * pc);
  // Quadrant q: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s). Bit operations, no branches:
  // the quadrant is random from mode to mode.
  const std::uint64_t swap = std::uint64_t{0} - (q & 1);
  const std::uint64_t s_bits = ((sr & ~swap) | (cr & swap)) ^ ((q & 2) << 62);
  const std::uint64_t c_bits = ((cr & ~swap) | (sr & swap)) ^ (((q + 1) & 2) << 62);
  return {std::bit_cast<double>(s_bits), std::bit_cast<double>(c_bits)};
}

inline SinCos fast_sincos(double x) {
  if (!(std::abs(x) < 0x1.0p26)) return {std::sin(x), std::cos(x)};
  return sincos_kernel(x);
}

// Smooth random field w(s, t) = a·Σ_m cos(k_m·(s, t) + φ_m), k_m ~ N(0, I/ℓ²) (Gaussian
// covariance with correlation length ℓ), φ_m ~ U(0, 2π). `a` is chosen so that the spatial std
// of the slope ∂w/∂s (axis 0) or ∂w/∂t (axis 1) equals slope_std exactly for this draw:
// var = a²·Σ k_axis² / 2.
class RandomField {
 public:
  RandomField() = default;
  RandomField(Draws& draws, double correlation_m, double slope_std, int axis) {
    double sum_k2 = 0;
    for (int m = 0; m < kWavinessModes; ++m) {
      ks_[m] = draws.normal() / correlation_m;
      kt_[m] = draws.normal() / correlation_m;
      phase_[m] = 2.0 * kPi * draws.uniform();
      sum_k2 += axis == 0 ? ks_[m] * ks_[m] : kt_[m] * kt_[m];
    }
    amplitude_ = sum_k2 > 0 ? slope_std / std::sqrt(0.5 * sum_k2) : 0.0;
    // Largest |argument| for which the fast sincos holds: |k|·(|s| + |t|) + 2π < 2^26.
    double k_max = 0;
    for (int m = 0; m < kWavinessModes; ++m) {
      k_max = std::max({k_max, std::abs(ks_[m]), std::abs(kt_[m])});
    }
    fast_limit_ = k_max > 0 ? (0x1.0p25 - 2.0 * kPi) / k_max : 1e300;
  }
  Displacement eval(double s, double t) const {
    double value = 0, d_ds = 0, d_dt = 0;
    if (std::abs(s) + std::abs(t) < fast_limit_) {
      for (int m = 0; m < kWavinessModes; ++m) {
        const SinCos sc = sincos_kernel(ks_[m] * s + kt_[m] * t + phase_[m]);
        value += sc.c;
        d_ds -= sc.s * ks_[m];
        d_dt -= sc.s * kt_[m];
      }
    } else {
      for (int m = 0; m < kWavinessModes; ++m) {
        const double arg = ks_[m] * s + kt_[m] * t + phase_[m];
        const double c = std::cos(arg), sn = std::sin(arg);
        value += c;
        d_ds -= sn * ks_[m];
        d_dt -= sn * kt_[m];
      }
    }
    return {value * amplitude_, d_ds * amplitude_, d_dt * amplitude_};
  }
  // On the n × n grid of nodes (s0 + i·h, t0 + j·h): w, h·∂w/∂s, h·∂w/∂t and h²·∂²w/∂s∂t, into
  // out[(j·n + i)·stride + 0 … 3]. Separable: e^{i(k_s s_i + k_t t_j + φ)} is the product of a
  // factor per column and one per row, so a tile costs 2n sincos per mode instead of n².
  void eval_grid(double s0, double t0, double h, int n, int stride, float* out) const {
    std::vector<double> acc(static_cast<std::size_t>(n) * n * 4, 0.0);
    std::vector<SinCos> col(static_cast<std::size_t>(n)), row(static_cast<std::size_t>(n));
    for (int m = 0; m < kWavinessModes; ++m) {
      for (int i = 0; i < n; ++i) col[i] = fast_sincos(ks_[m] * (s0 + i * h));
      for (int j = 0; j < n; ++j) row[j] = fast_sincos(kt_[m] * (t0 + j * h) + phase_[m]);
      const double hs = h * ks_[m], ht = h * kt_[m], hst = hs * ht;
      for (int j = 0; j < n; ++j) {
        double* a = &acc[static_cast<std::size_t>(j) * n * 4];
        for (int i = 0; i < n; ++i, a += 4) {
          // cos(α + β), sin(α + β)
          const double c = col[i].c * row[j].c - col[i].s * row[j].s;
          const double sn = col[i].s * row[j].c + col[i].c * row[j].s;
          a[0] += c;
          a[1] -= sn * hs;
          a[2] -= sn * ht;
          a[3] -= c * hst;
        }
      }
    }
    for (int node = 0; node < n * n; ++node) {
      for (int k = 0; k < 4; ++k) {
        out[node * stride + k] =
            static_cast<float>(acc[static_cast<std::size_t>(node) * 4 + k] * amplitude_);
      }
    }
  }

 private:
  double ks_[kWavinessModes] = {}, kt_[kWavinessModes] = {}, phase_[kWavinessModes] = {};
  double amplitude_ = 0;
  double fast_limit_ = 0;
};

// The waviness displacement of one or two families (u: warp, v: weft), as used by the sample:
// evaluating the 24 plane waves per family costs ~0.2 µs, which made the field most of the
// renderer's time. So the fields are tabulated on a square grid of spacing h = ℓ/8 (value,
// h·∂/∂s, h·∂/∂t and h²·∂²/∂s∂t per node, exact) and interpolated bicubically (Hermite): the
// interpolant is C¹ (displacement and fibre direction continuous), equals the field at the
// nodes, and deviates from it between them by ~1e−6 of the displacement and ≲ 1e−3° in the
// fibre angle (tests/sim/fibre_field_test.cc checks both). The grid is built lazily in tiles of
// 16 × 16 cells on first use (thread-safe: a tile is built completely, then published with a
// compare-and-swap; a tile's contents depend only on the field, so the result never depends on
// which thread built it). Memory ≈ 32 B per node over the area actually sampled (~4 MB for a
// 0.4 × 0.3 m part at ℓ = 8 mm, ∝ 1/ℓ²). Outside ±128 tiles around the origin (±2 m at
// ℓ = 8 mm), and for ℓ < 3 mm (too many nodes), the plane waves are evaluated directly.
class WavinessField {
 public:
  WavinessField() = default;
  WavinessField(RandomField warp, RandomField weft, bool woven, double correlation_m)
      : warp_(std::move(warp)), weft_(std::move(weft)), woven_(woven) {
    if (correlation_m >= kMinGridCorrelationM) {
      h_ = correlation_m / kNodesPerCorrelation;
      inv_h_ = 1.0 / h_;
      tiles_ = std::make_unique<std::atomic<Tile*>[]>(kTilesPerAxis * kTilesPerAxis);
      for (int i = 0; i < kTilesPerAxis * kTilesPerAxis; ++i) tiles_[i].store(nullptr);
    }
  }
  WavinessField(WavinessField&&) = default;
  WavinessField& operator=(WavinessField&&) = default;
  ~WavinessField() {
    if (!tiles_) return;
    for (int i = 0; i < kTilesPerAxis * kTilesPerAxis; ++i) delete tiles_[i].load();
  }

  // Adds the warp displacement to u and, for weaves, the weft displacement to v.
  void add(double s, double t, Displacement& u, Displacement& v) const {
    if (tiles_) {
      const double gs = s * inv_h_, gt = t * inv_h_;
      const double cs = std::floor(gs), ct = std::floor(gt);
      // Tile indices (offset so that the domain is centred on the origin).
      const double ts = std::floor(cs * (1.0 / kCells)) + kTilesPerAxis / 2;
      const double tt = std::floor(ct * (1.0 / kCells)) + kTilesPerAxis / 2;
      if (ts >= 0 && ts < kTilesPerAxis && tt >= 0 && tt < kTilesPerAxis) {
        const int its = static_cast<int>(ts), itt = static_cast<int>(tt);
        const Tile& tile = get_tile(its, itt);
        const int i = static_cast<int>(cs - (ts - kTilesPerAxis / 2) * kCells);
        const int j = static_cast<int>(ct - (tt - kTilesPerAxis / 2) * kCells);
        interpolate(tile, i, j, gs - cs, gt - ct, u, v);
        return;
      }
    }
    const Displacement du = warp_.eval(s, t);
    u += du;
    if (woven_) v += weft_.eval(s, t);
  }

 private:
  static constexpr double kNodesPerCorrelation = 8;
  static constexpr double kMinGridCorrelationM = 3e-3;
  static constexpr int kCells = 16;  // cells per tile side
  static constexpr int kNodes = kCells + 1;
  static constexpr int kTilesPerAxis = 256;
  // Per node: warp (w, h·w_s, h·w_t, h²·w_st), then weft (same).
  struct Tile {
    float node[kNodes * kNodes][8];
  };

  const Tile& get_tile(int ts, int tt) const {
    std::atomic<Tile*>& slot = tiles_[static_cast<std::size_t>(tt) * kTilesPerAxis + ts];
    Tile* tile = slot.load(std::memory_order_acquire);
    if (tile) return *tile;
    auto fresh = std::make_unique<Tile>();
    const double s0 = static_cast<double>((ts - kTilesPerAxis / 2) * kCells) * h_;
    const double t0 = static_cast<double>((tt - kTilesPerAxis / 2) * kCells) * h_;
    warp_.eval_grid(s0, t0, h_, kNodes, 8, &fresh->node[0][0]);
    if (woven_) {
      weft_.eval_grid(s0, t0, h_, kNodes, 8, &fresh->node[0][4]);
    } else {
      for (auto& node : fresh->node) std::fill(node + 4, node + 8, 0.0f);
    }
    if (slot.compare_exchange_strong(tile, fresh.get(), std::memory_order_acq_rel,
                                     std::memory_order_acquire)) {
      return *fresh.release();
    }
    return *tile;  // another thread published the same tile first
  }

  // Bicubic Hermite on the unit cell (x, y) ∈ [0, 1)², corner nodes (i, j) … (i + 1, j + 1).
  // Basis: value at the node 0 / 1: p0 = 2x³ − 3x² + 1, p1 = 3x² − 2x³; slope: m0 = x³ − 2x² + x,
  // m1 = x³ − x².
  void interpolate(const Tile& tile, int i, int j, double x, double y, Displacement& u,
                   Displacement& v) const {
    const double x2 = x * x, x3 = x2 * x, y2 = y * y, y3 = y2 * y;
    const double px[2] = {2 * x3 - 3 * x2 + 1, 3 * x2 - 2 * x3};
    const double mx[2] = {x3 - 2 * x2 + x, x3 - x2};
    const double dpx[2] = {6 * x2 - 6 * x, 6 * x - 6 * x2};
    const double dmx[2] = {3 * x2 - 4 * x + 1, 3 * x2 - 2 * x};
    const double py[2] = {2 * y3 - 3 * y2 + 1, 3 * y2 - 2 * y3};
    const double my[2] = {y3 - 2 * y2 + y, y3 - y2};
    const double dpy[2] = {6 * y2 - 6 * y, 6 * y - 6 * y2};
    const double dmy[2] = {3 * y2 - 4 * y + 1, 3 * y2 - 2 * y};
    const int families = woven_ ? 2 : 1;
    for (int fam = 0; fam < families; ++fam) {
      double value = 0, d_dx = 0, d_dy = 0;
      for (int b = 0; b < 2; ++b) {
        // Along x at row j + b: the coefficients of the y value basis (a) and y slope basis (c).
        double a = 0, c = 0, da = 0, dc = 0;
        for (int ai = 0; ai < 2; ++ai) {
          const float* n = tile.node[(j + b) * kNodes + i + ai] + 4 * fam;
          a += n[0] * px[ai] + n[1] * mx[ai];
          c += n[2] * px[ai] + n[3] * mx[ai];
          da += n[0] * dpx[ai] + n[1] * dmx[ai];
          dc += n[2] * dpx[ai] + n[3] * dmx[ai];
        }
        value += a * py[b] + c * my[b];
        d_dx += da * py[b] + dc * my[b];
        d_dy += a * dpy[b] + c * dmy[b];
      }
      Displacement& out = fam == 0 ? u : v;
      out += Displacement{value, d_dx * inv_h_, d_dy * inv_h_};
    }
  }

  RandomField warp_, weft_;
  bool woven_ = false;
  double h_ = 0, inv_h_ = 0;
  std::unique_ptr<std::atomic<Tile*>[]> tiles_;  // null: evaluate the plane waves directly
};

// Misalignment patch. Profile b(r) = (1 − r²/R²)² for r < R (b(0) = 1, b(R) = b'(R) = 0). The
// warp's across displacement is u(a, c) = T·∫_{−A}^{a} b dσ with T = tan δ, A² = R² − c² (a along
// the warp from the patch centre, c across), so ∂u/∂a = T·b: the warp turns by atan(T·b /
// (1 − ∂u/∂c)), exactly δ at the centre (∂u/∂c = 0 there) and 0 outside the disc. Downstream of
// the disc the tows stay shifted sideways by the integrated deviation (direction unchanged).
// The weft gets the same with the axes swapped and −T (a rotation by +δ turns d⊥ towards −d).
Displacement patch_displacement(double a, double c, double radius, double tan_delta) {
  Displacement d;
  const double r2 = radius * radius;
  const double big_a2 = r2 - c * c;
  if (big_a2 <= 0) return d;
  const double big_a = std::sqrt(big_a2);
  const double x = std::clamp(a, -big_a, big_a);
  auto p4 = [&](double s) {  // ∫ (A² − s²)² ds
    return big_a2 * big_a2 * s - 2.0 / 3.0 * big_a2 * s * s * s + std::pow(s, 5) / 5.0;
  };
  auto p2 = [&](double s) { return big_a2 * s - s * s * s / 3.0; };  // ∫ (A² − s²) ds
  const double inv_r4 = 1.0 / (r2 * r2);
  d.value = tan_delta * inv_r4 * (p4(x) - p4(-big_a));
  const double inside = std::abs(a) < big_a ? (big_a2 - a * a) : 0.0;
  d.d_ds = tan_delta * inv_r4 * inside * inside;
  d.d_dt = tan_delta * inv_r4 * (-4.0 * c) * (p2(x) - p2(-big_a));
  return d;
}

long long floor_div(double x, double w) { return static_cast<long long>(std::floor(x / w)); }

// Tangent-plane projection of the in-plane direction d (MODELS.md A): f_t = normalize(d − (d·n)n).
// Where the surface is (nearly) perpendicular to d (|d·n| → 1, a wall facing the fibres) the
// projection vanishes; the fallback is the limit reached when the wall tilts about the horizontal
// axis d × Z: f_t = normalize(n × (d × Z)) — the fibre runs down the wall in the vertical plane
// that contains d, as a drape over an edge does.
Vector3d drape(const Vector3d& d, const Vector3d& n) {
  Vector3d ft = d - d.dot(n) * n;
  const double norm = ft.norm();
  if (norm > 1e-6) return ft / norm;
  ft = n.cross(d.cross(Vector3d::UnitZ()));
  const double norm2 = ft.norm();
  if (norm2 > 1e-9) return ft / norm2;
  return n.unitOrthogonal();  // unreachable for horizontal d; keeps f unit and tangent
}

// Texture constants (docs/fibre-field.md "Texture"): striation periods and the tow-edge
// darkening's Gaussian width as a fraction of the tow width.
constexpr double kStriationPeriod1M = 0.35e-3;
constexpr double kStriationPeriod2M = 0.13e-3;
constexpr double kEdgeWidthFraction = 0.12;

// sin(πx)/(πx) for 0 < x < 2^30 (x = filter width / period; the width is ≤ a tow width). Cheap:
// x = k + r with |r| ≤ 1/2, sin(πx) = (−1)^k sin(πr), sin by its Taylor series to degree 11
// (error < 6e−8: ample for a filter factor).
inline double box_sinc(double x) {
  const double k = std::nearbyint(x);
  const double a = kPi * (x - k), a2 = a * a;
  const double sin_a =
      a * (1.0 + a2 * (-1.0 / 6 +
                       a2 * (1.0 / 120 +
                             a2 * (-1.0 / 5040 + a2 * (1.0 / 362880 + a2 * (-1.0 / 39916800))))));
  const double sign = (static_cast<long long>(k) & 1) ? -1.0 : 1.0;
  return x < 1e-6 ? 1.0 : sign * sin_a / (kPi * x);
}

class ProceduralField final : public FibreField {
 public:
  explicit ProceduralField(const FibreFieldConfig& c)
      : type_(c.type),
        dir_(std::cos(c.angle_deg * kDeg), std::sin(c.angle_deg * kDeg)),
        tow_m_(c.tow_width_mm * 1e-3),
        crimp_rad_(c.type == FibreFieldType::kUnidirectional ? 0.0 : c.crimp_deg * kDeg),
        gap_half_m_(0.5 * c.gap_width_mm * 1e-3),
        contrast_(c.texture_contrast),
        seed_(c.seed),
        patch_radius_m_(c.patch.radius_mm * 1e-3),
        patch_tan_(std::tan(c.patch.delta_deg * kDeg)) {
    const Vector2d center(c.patch.center_x_mm * 1e-3, c.patch.center_y_mm * 1e-3);
    patch_s_ = center.dot(dir_);
    patch_t_ = center.dot(perp(dir_));
    if (c.waviness_std_deg > 0) {
      Draws draws(c.seed);
      const double slope = std::tan(c.waviness_std_deg * kDeg);
      const double corr = c.waviness_correlation_mm * 1e-3;
      RandomField warp(draws, corr, slope, 0);
      RandomField weft(draws, corr, slope, 1);
      waviness_field_ = WavinessField(std::move(warp), std::move(weft),
                                      c.type != FibreFieldType::kUnidirectional, corr);
      waviness_ = true;
    }
  }

  FibreSample sample(const Vector3d& p_part, const Vector3d& n_part, int face) const override {
    return sample_area(p_part, n_part, face, 0.0);
  }

  FibreSample sample_area(const Vector3d& p_part, const Vector3d& n_part, int /*face*/,
                          double footprint_m) const override {
    Vector3d n = n_part;
    const double nn = n.norm();
    n = nn > 1e-12 && std::isfinite(nn) ? Vector3d(n / nn) : Vector3d::UnitZ();

    const Vector2d q(p_part.x(), p_part.y());
    const double s = q.dot(dir_), t = q.dot(perp(dir_));
    const bool woven = type_ != FibreFieldType::kUnidirectional;
    Displacement u, v;  // u: across the warp; v: along the warp (across the weft)
    if (waviness_) {
      waviness_field_.add(s, t, u, v);
    }
    if (patch_radius_m_ > 0) {
      const double a = s - patch_s_, c = t - patch_t_;
      u += patch_displacement(a, c, patch_radius_m_, patch_tan_);
      if (woven) {
        const Displacement w = patch_displacement(c, a, patch_radius_m_, -patch_tan_);
        v += Displacement{w.value, w.d_dt, w.d_ds};  // swap the derivative axes back
      }
    }
    const double sp = s - v.value, tp = t - u.value;
    const Vector2d warp(1.0 - u.d_dt, u.d_ds), weft(v.d_dt, 1.0 - v.d_ds);

    Vector2d dir_st = warp;
    double across = tp;
    int family = 0;
    double tilt = 0;
    if (woven) {
      const long long period = type_ == FibreFieldType::kPlainWeave ? 2 : 4;
      const long long i = floor_div(sp, tow_m_), j = floor_div(tp, tow_m_);
      const long long k = (i + j) & (period - 1);  // (i + j) mod period ≥ 0: period is 2 or 4
      const double float_len = tow_m_ * static_cast<double>(period / 2);
      double pos;  // along the visible tow from its float's start, metres
      if (k < period / 2) {
        pos = (static_cast<double>(k) + sp / tow_m_ - static_cast<double>(i)) * tow_m_;
      } else {
        dir_st = weft;
        across = sp;
        family = 1;
        pos = (static_cast<double>(k - period / 2) + tp / tow_m_ - static_cast<double>(j)) * tow_m_;
      }
      // Crimp: the tow rises towards its float's centre and dives at its ends; with s measured
      // from the float centre along +f_t, θ(s) = −θ_c·sin(π s / ℓ_float).
      tilt = -crimp_rad_ * fast_sincos(kPi * (pos - 0.5 * float_len) / float_len).s;
    }
    const Vector2d dxy = (dir_st.x() * dir_ + dir_st.y() * perp(dir_)).normalized();

    FibreSample out;
    const Vector3d ft = drape(Vector3d(dxy.x(), dxy.y(), 0.0), n);
    const SinCos tilt_sc = fast_sincos(tilt);
    out.direction = (tilt_sc.c * ft + tilt_sc.s * n).normalized();
    if (woven) {
      const Vector2d& o = family == 0 ? weft : warp;
      const Vector2d oxy = (o.x() * dir_ + o.y() * perp(dir_)).normalized();
      out.other_direction = drape(Vector3d(oxy.x(), oxy.y(), 0.0), n);
    }

    // Gaps: centred on the tow boundaries of the visible family, total width gap_width.
    const double to_boundary = std::abs(across - tow_m_ * std::round(across / tow_m_));
    out.coverage = to_boundary < gap_half_m_ ? 0.0 : 1.0;
    out.footprint_coverage = out.coverage;

    // Pixel footprint: its extent across the tows, in the lattice's across coordinate. The
    // footprint (diameter footprint_m on the surface) spans footprint_m·|g_t| of it, g_t = the
    // across direction g = (dxy)⊥ in the XY plane projected onto the tangent plane (|g_t| < 1
    // where the surface slopes across the tows). The filters are box filters of this width
    // centred on the point (docs/fibre-field.md "Pixel footprint").
    double width = 0;
    if (footprint_m > 0 && std::isfinite(footprint_m)) {
      const double gn = n.y() * dxy.x() - n.x() * dxy.y();  // g·n, g = (−dxy.y, dxy.x, 0)
      width = std::min(footprint_m * std::sqrt(std::max(0.0, 1.0 - gn * gn)), tow_m_);
    }
    if (width > 0 && gap_half_m_ > 0) {
      // Fraction of [d − W/2, d + W/2] (d = to_boundary, relative to the nearest boundary)
      // outside the gaps [−g/2, g/2] and [w − g/2, w + g/2] (W ≤ w: no other gap reachable).
      auto overlap = [&](double centre) {
        const double lo = std::max(to_boundary - 0.5 * width, centre - gap_half_m_);
        const double hi = std::min(to_boundary + 0.5 * width, centre + gap_half_m_);
        return std::max(0.0, hi - lo);
      };
      out.footprint_coverage =
          std::clamp(1.0 - (overlap(0.0) + overlap(tow_m_)) / width, 0.0, 1.0);
    }

    // Texture A = 1 + c·(0.6·striations − 0.4·edge darkening) ∈ [1 − c, 1 + 0.6c].
    if (contrast_ > 0) {
      const long long tow = floor_div(across, tow_m_);
      const double in_tow = across - static_cast<double>(tow) * tow_m_;
      const std::uint64_t h = mix64(
          seed_ ^ mix64(static_cast<std::uint64_t>(tow) * 2 + static_cast<std::uint64_t>(family)));
      const double ph1 = 2.0 * kPi * unit_from_bits(h), ph2 = 2.0 * kPi * unit_from_bits(mix64(h));
      const double edge_dist = std::max(0.0, std::min(in_tow, tow_m_ - in_tow) - gap_half_m_);
      if (width > 0) {
        // Box filter of width W: a sinusoid of period P keeps its phase, its amplitude is
        // multiplied by sinc(W/P) = sin(πW/P)/(πW/P) (exact, signed: negative = contrast
        // inversion). The edge Gaussian exp(−e²/σ²) convolved with the box is approximated by
        // the Gaussian of the same variance, σ'² = σ² + W²/6, and the same integral (× σ/σ').
        const double sinc1 = box_sinc(width * (1.0 / kStriationPeriod1M));
        const double sinc2 = box_sinc(width * (1.0 / kStriationPeriod2M));
        const double stri =
            (sinc1 * fast_sincos(2.0 * kPi * in_tow / kStriationPeriod1M + ph1).s +
             0.5 * sinc2 * fast_sincos(2.0 * kPi * in_tow / kStriationPeriod2M + ph2).s) /
            1.5;
        const double sigma = kEdgeWidthFraction * tow_m_;
        const double sigma2 = sigma * sigma + width * width * (1.0 / 6.0);
        const double edge = sigma / std::sqrt(sigma2) * std::exp(-edge_dist * edge_dist / sigma2);
        out.texture = 1.0 + contrast_ * (0.6 * stri - 0.4 * edge);
      } else {
        const double stri = (fast_sincos(2.0 * kPi * in_tow / kStriationPeriod1M + ph1).s +
                             0.5 * fast_sincos(2.0 * kPi * in_tow / kStriationPeriod2M + ph2).s) /
                            1.5;
        const double e = edge_dist / (kEdgeWidthFraction * tow_m_);
        out.texture = 1.0 + contrast_ * (0.6 * stri - 0.4 * std::exp(-e * e));
      }
    }
    return out;
  }

 private:
  static Vector2d perp(const Vector2d& d) { return {-d.y(), d.x()}; }

  FibreFieldType type_;
  Vector2d dir_;
  double tow_m_, crimp_rad_, gap_half_m_, contrast_;
  std::uint64_t seed_;
  double patch_radius_m_, patch_tan_, patch_s_ = 0, patch_t_ = 0;
  bool waviness_ = false;
  WavinessField waviness_field_;
};

// ------------------------------------------------------------------------------------------
// Per-face field from a PLY file.

class PerFaceField final : public FibreField {
 public:
  PerFaceField(std::vector<Eigen::Vector3f> directions, std::vector<float> coverage,
               std::vector<Eigen::Vector3f> others)
      : directions_(std::move(directions)),
        coverage_(std::move(coverage)),
        others_(std::move(others)) {}
  FibreSample sample(const Vector3d&, const Vector3d&, int face) const override {
    FibreSample s;
    if (face < 0 || static_cast<std::size_t>(face) >= directions_.size()) {
      s.coverage = 0.0;  // unknown face: resin, never a crash on the render path
      s.footprint_coverage = 0.0;
      return s;
    }
    s.direction = directions_[static_cast<std::size_t>(face)].cast<double>();
    s.coverage = coverage_[static_cast<std::size_t>(face)];
    s.footprint_coverage = s.coverage;
    if (!others_.empty()) s.other_direction = others_[static_cast<std::size_t>(face)].cast<double>();
    return s;
  }

 private:
  std::vector<Eigen::Vector3f> directions_;  // unit
  std::vector<float> coverage_;
  std::vector<Eigen::Vector3f> others_;      // empty, or per face: unit or zero (none)
};

struct PlyType {
  int size = 0;
  char kind = 0;  // 'i' signed, 'u' unsigned, 'f' floating
};

bool parse_ply_type(const std::string& name, PlyType& type) {
  static const std::pair<const char*, PlyType> kTypes[] = {
      {"char", {1, 'i'}},  {"int8", {1, 'i'}},    {"uchar", {1, 'u'}},  {"uint8", {1, 'u'}},
      {"short", {2, 'i'}}, {"int16", {2, 'i'}},   {"ushort", {2, 'u'}}, {"uint16", {2, 'u'}},
      {"int", {4, 'i'}},   {"int32", {4, 'i'}},   {"uint", {4, 'u'}},   {"uint32", {4, 'u'}},
      {"float", {4, 'f'}}, {"float32", {4, 'f'}}, {"double", {8, 'f'}}, {"float64", {8, 'f'}},
  };
  for (const auto& [n, t] : kTypes) {
    if (name == n) {
      type = t;
      return true;
    }
  }
  return false;
}

struct PlyProperty {
  std::string name;
  PlyType type;
  bool is_list = false;
  PlyType count_type;
};

struct PlyElement {
  std::string name;
  std::size_t count = 0;
  std::vector<PlyProperty> properties;
};

enum class PlyFormat { kAscii, kBinaryLittle, kBinaryBig };

class PlyReader {
 public:
  explicit PlyReader(const std::filesystem::path& path) : path_(path) {
    in_.open(path, std::ios::binary);
    if (!in_) fail("cannot open the file (missing or unreadable)");
    read_header();
  }

  [[noreturn]] void fail(const std::string& what) const {
    throw std::runtime_error("fibre field file '" + path_.string() + "': " + what);
  }

  const std::vector<PlyElement>& elements() const { return elements_; }

  double read(const PlyType& type) {
    if (format_ == PlyFormat::kAscii) {
      std::string token;
      if (!(in_ >> token)) fail("truncated data (unexpected end of file)");
      const char* begin = token.c_str();
      char* end = nullptr;
      const double value = std::strtod(begin, &end);
      if (end == begin || *end != '\0') fail("data value '" + token + "' is not a number");
      return value;
    }
    unsigned char bytes[8];
    if (!in_.read(reinterpret_cast<char*>(bytes), type.size)) {
      fail("truncated data (unexpected end of file)");
    }
    const bool file_little = format_ == PlyFormat::kBinaryLittle;
    if (file_little != (std::endian::native == std::endian::little)) {
      std::reverse(bytes, bytes + type.size);
    }
    switch (type.kind) {
      case 'f':
        if (type.size == 4) {
          float f;
          std::memcpy(&f, bytes, 4);
          return f;
        } else {
          double d;
          std::memcpy(&d, bytes, 8);
          return d;
        }
      case 'i': {
        std::int64_t v = 0;
        if (type.size == 1) {
          std::int8_t x;
          std::memcpy(&x, bytes, 1);
          v = x;
        }
        if (type.size == 2) {
          std::int16_t x;
          std::memcpy(&x, bytes, 2);
          v = x;
        }
        if (type.size == 4) {
          std::int32_t x;
          std::memcpy(&x, bytes, 4);
          v = x;
        }
        return static_cast<double>(v);
      }
      default: {
        std::uint64_t v = 0;
        if (type.size == 1) {
          std::uint8_t x;
          std::memcpy(&x, bytes, 1);
          v = x;
        }
        if (type.size == 2) {
          std::uint16_t x;
          std::memcpy(&x, bytes, 2);
          v = x;
        }
        if (type.size == 4) {
          std::uint32_t x;
          std::memcpy(&x, bytes, 4);
          v = x;
        }
        return static_cast<double>(v);
      }
    }
  }

  // Reads one item's list count, validating it.
  std::size_t read_count(const PlyProperty& p) {
    const double c = read(p.count_type);
    if (!(c >= 0) || c > 1e6 || c != std::floor(c)) {
      fail("invalid list length " + std::to_string(c) + " in property '" + p.name + "'");
    }
    return static_cast<std::size_t>(c);
  }

 private:
  void read_header() {
    std::string line;
    auto next_line = [&]() {
      if (!std::getline(in_, line)) fail("truncated header (no end_header)");
      if (!line.empty() && line.back() == '\r') line.pop_back();
    };
    next_line();
    if (line != "ply") fail("not a PLY file (first line is not 'ply')");
    bool have_format = false;
    for (;;) {
      next_line();
      std::istringstream ls(line);
      std::string key;
      ls >> key;
      if (key.empty() || key == "comment" || key == "obj_info") continue;
      if (key == "end_header") break;
      if (key == "format") {
        std::string fmt, version;
        ls >> fmt >> version;
        if (fmt == "ascii") {
          format_ = PlyFormat::kAscii;
        } else if (fmt == "binary_little_endian") {
          format_ = PlyFormat::kBinaryLittle;
        } else if (fmt == "binary_big_endian") {
          format_ = PlyFormat::kBinaryBig;
        } else {
          fail("unknown PLY format '" + fmt +
               "' (valid: ascii, binary_little_endian, binary_big_endian)");
        }
        have_format = true;
      } else if (key == "element") {
        PlyElement e;
        long long count = -1;
        ls >> e.name >> count;
        if (e.name.empty() || count < 0) fail("malformed header line '" + line + "'");
        e.count = static_cast<std::size_t>(count);
        elements_.push_back(e);
      } else if (key == "property") {
        if (elements_.empty()) fail("property before any element: '" + line + "'");
        PlyProperty p;
        std::string type;
        ls >> type;
        if (type == "list") {
          std::string ct, it;
          ls >> ct >> it >> p.name;
          p.is_list = true;
          if (!parse_ply_type(ct, p.count_type) || !parse_ply_type(it, p.type)) {
            fail("unknown property type in '" + line + "'");
          }
        } else {
          ls >> p.name;
          if (!parse_ply_type(type, p.type)) fail("unknown property type in '" + line + "'");
        }
        if (p.name.empty()) fail("malformed header line '" + line + "'");
        elements_.back().properties.push_back(p);
      } else {
        fail("unknown header line '" + line + "'");
      }
    }
    if (!have_format) fail("header has no format line");
  }

  std::filesystem::path path_;
  std::ifstream in_;
  PlyFormat format_ = PlyFormat::kAscii;
  std::vector<PlyElement> elements_;
};

template <typename T>
void put(std::ofstream& out, T value) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if constexpr (std::endian::native != std::endian::little) std::reverse(bytes, bytes + sizeof(T));
  out.write(reinterpret_cast<const char*>(bytes), sizeof(T));
}

std::string format_vec(const Eigen::Vector3d& v) {
  std::ostringstream os;
  os << '(' << v.x() << ", " << v.y() << ", " << v.z() << ')';
  return os.str();
}

}  // namespace

FibreSample FibreField::sample_area(const Eigen::Vector3d& p_part, const Eigen::Vector3d& n_part,
                                   int face, double /*footprint_m*/) const {
  FibreSample s = sample(p_part, n_part, face);
  s.footprint_coverage = s.coverage;
  return s;
}

std::vector<std::string> FibreFieldConfig::validate() const {
  std::vector<std::string> errors;
  auto check = [&](bool ok, const std::string& name, double value, const std::string& rule) {
    if (!ok) {
      std::ostringstream os;
      os << name << " = " << value << ": " << rule;
      errors.push_back(os.str());
    }
  };
  switch (type) {
    case FibreFieldType::kUnidirectional:
    case FibreFieldType::kPlainWeave:
    case FibreFieldType::kTwill:
      break;
    default:
      errors.push_back("type: unknown FibreFieldType value");
  }
  check(std::isfinite(angle_deg), "angle_deg", angle_deg, "must be finite");
  check(std::isfinite(tow_width_mm) && tow_width_mm > 0, "tow_width_mm", tow_width_mm,
        "must be > 0 (typical 2–5)");
  check(std::isfinite(crimp_deg) && std::abs(crimp_deg) < 30, "crimp_deg", crimp_deg,
        "must be in (−30, 30) (typical 2–8)");
  check(std::isfinite(waviness_std_deg) && waviness_std_deg >= 0 && waviness_std_deg < 20,
        "waviness_std_deg", waviness_std_deg, "must be in [0, 20) (typical 1–3)");
  check(std::isfinite(waviness_correlation_mm) &&
            (waviness_correlation_mm > 0 || waviness_std_deg == 0),
        "waviness_correlation_mm", waviness_correlation_mm, "must be > 0 when waviness is on");
  check(std::isfinite(gap_width_mm) && gap_width_mm >= 0 &&
            !(std::isfinite(tow_width_mm) && tow_width_mm > 0 && gap_width_mm >= tow_width_mm),
        "gap_width_mm", gap_width_mm, "must be in [0, tow_width_mm)");
  check(std::isfinite(texture_contrast) && texture_contrast >= 0 && texture_contrast < 1,
        "texture_contrast", texture_contrast, "must be in [0, 1)");
  check(std::isfinite(patch.center_x_mm), "patch.center_x_mm", patch.center_x_mm, "must be finite");
  check(std::isfinite(patch.center_y_mm), "patch.center_y_mm", patch.center_y_mm, "must be finite");
  check(std::isfinite(patch.radius_mm) && patch.radius_mm >= 0, "patch.radius_mm", patch.radius_mm,
        "must be >= 0 (0 disables the patch)");
  check(std::isfinite(patch.delta_deg) && std::abs(patch.delta_deg) < 45, "patch.delta_deg",
        patch.delta_deg, "must be in (−45, 45)");
  return errors;
}

std::unique_ptr<FibreField> make_fibre_field(const FibreFieldConfig& config) {
  geometry::throw_if_invalid(config.validate(), "fibre field config");
  return std::make_unique<ProceduralField>(config);
}

FibreFieldConfig fibre_field_preset(const std::string& name) {
  static const std::string kValid =
      "valid presets: ud0, ud45, ud90, ud<angle deg> (e.g. ud30, ud-22.5), weave (0/90 plain), "
      "twill (±45 2/2); append +patch for a 5° misalignment patch (radius 30 mm) at the origin";
  std::string base = name;
  bool patch = false;
  constexpr std::string_view kPatch = "+patch";
  if (base.size() > kPatch.size() && base.ends_with(kPatch)) {
    base.resize(base.size() - kPatch.size());
    patch = true;
  }
  FibreFieldConfig c;
  if (base == "weave") {
    c.type = FibreFieldType::kPlainWeave;
    c.angle_deg = 0;
  } else if (base == "twill") {
    c.type = FibreFieldType::kTwill;
    c.angle_deg = 45;
  } else if (base.size() > 2 && base.starts_with("ud")) {
    c.type = FibreFieldType::kUnidirectional;
    c.crimp_deg = 0;
    double angle = 0;
    const char* first = base.data() + 2;
    const char* last = base.data() + base.size();
    const auto [ptr, ec] = std::from_chars(first, last, angle);
    if (ec != std::errc() || ptr != last || !std::isfinite(angle)) {
      throw std::invalid_argument("unknown fibre field preset '" + name + "'; " + kValid);
    }
    c.angle_deg = angle;
  } else {
    throw std::invalid_argument("unknown fibre field preset '" + name + "'; " + kValid);
  }
  if (patch) {
    c.patch.radius_mm = 30;
    c.patch.delta_deg = 5;
  }
  return c;
}

std::unique_ptr<FibreField> load_fibre_field(const std::filesystem::path& path,
                                             const geometry::TriangleMesh& mesh) {
  PlyReader reader(path);
  const auto& elements = reader.elements();
  const auto face_it = std::find_if(elements.begin(), elements.end(),
                                    [](const PlyElement& e) { return e.name == "face"; });
  if (face_it == elements.end()) {
    reader.fail("no 'face' element (needs face properties fx fy fz, optional coverage)");
  }
  const PlyElement& face = *face_it;
  int ix = -1, iy = -1, iz = -1, ic = -1, iv = -1, iwx = -1, iwy = -1, iwz = -1;
  for (std::size_t k = 0; k < face.properties.size(); ++k) {
    const PlyProperty& p = face.properties[k];
    const int idx = static_cast<int>(k);
    if (p.is_list) {
      if (p.name == "vertex_indices" || p.name == "vertex_index") iv = idx;
      continue;
    }
    if (p.name == "fx") ix = idx;
    if (p.name == "fy") iy = idx;
    if (p.name == "fz") iz = idx;
    if (p.name == "coverage") ic = idx;
    if (p.name == "wx") iwx = idx;
    if (p.name == "wy") iwy = idx;
    if (p.name == "wz") iwz = idx;
  }
  const bool has_other = iwx >= 0 || iwy >= 0 || iwz >= 0;
  if (has_other && (iwx < 0 || iwy < 0 || iwz < 0)) {
    reader.fail("face element has only some of wx, wy, wz (the other yarn family's axis needs all three)");
  }
  if (ix < 0 || iy < 0 || iz < 0) {
    reader.fail("face element lacks property fx, fy or fz (needs fx fy fz, optional coverage)");
  }
  if (face.count != mesh.num_faces()) {
    reader.fail("has " + std::to_string(face.count) + " faces but the mesh has " +
                std::to_string(mesh.num_faces()) + " (face order and count must match the mesh)");
  }
  // Skip the elements stored before the faces.
  for (auto it = elements.begin(); it != face_it; ++it) {
    for (std::size_t item = 0; item < it->count; ++item) {
      for (const PlyProperty& p : it->properties) {
        const std::size_t n = p.is_list ? reader.read_count(p) : 1;
        for (std::size_t m = 0; m < n; ++m) reader.read(p.type);
      }
    }
  }
  std::vector<Eigen::Vector3f> dirs(face.count);
  std::vector<float> coverage(face.count, 1.0f);
  std::vector<Eigen::Vector3f> others(has_other ? face.count : 0, Eigen::Vector3f::Zero());
  std::vector<double> values(face.properties.size(), 0.0);
  for (std::size_t f = 0; f < face.count; ++f) {
    for (std::size_t k = 0; k < face.properties.size(); ++k) {
      const PlyProperty& p = face.properties[k];
      if (p.is_list) {
        const std::size_t n = reader.read_count(p);
        if (static_cast<int>(k) == iv && n != 3) {
          reader.fail("face " + std::to_string(f) + " has " + std::to_string(n) +
                      " vertices (triangles only, matching the mesh)");
        }
        for (std::size_t m = 0; m < n; ++m) reader.read(p.type);
      } else {
        values[k] = reader.read(p.type);
      }
    }
    const Eigen::Vector3d d(values[ix], values[iy], values[iz]);
    if (!d.allFinite()) {
      reader.fail("face " + std::to_string(f) + ": direction " + format_vec(d) + " is not finite");
    }
    const double norm = d.norm();
    if (!(norm > 1e-6)) {
      reader.fail("face " + std::to_string(f) + ": direction " + format_vec(d) +
                  " is zero (needs a non-zero fibre axis)");
    }
    dirs[f] = (d / norm).cast<float>();
    if (ic >= 0) {
      const double c = values[ic];
      if (!(c >= 0 && c <= 1)) {
        reader.fail("face " + std::to_string(f) + ": coverage " + std::to_string(c) +
                    " is outside [0, 1]");
      }
      coverage[f] = static_cast<float>(c);
    }
    if (has_other) {
      const Eigen::Vector3d w(values[iwx], values[iwy], values[iwz]);
      if (!w.allFinite()) {
        reader.fail("face " + std::to_string(f) + ": other yarn axis " + format_vec(w) +
                    " is not finite");
      }
      // Zero: this face has a single family.
      if (w.norm() > 1e-6) others[f] = w.normalized().cast<float>();
    }
  }
  return std::make_unique<PerFaceField>(std::move(dirs), std::move(coverage), std::move(others));
}

void write_fibre_field(const std::filesystem::path& path, const geometry::TriangleMesh& mesh,
                       const FibreField& field) {
  std::vector<FibreSample> samples(mesh.num_faces());
  bool has_other = false;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const int fi = static_cast<int>(f);
    const Vector3d centroid =
        (mesh.vertex(fi, 0).cast<double>() + mesh.vertex(fi, 1).cast<double>() +
         mesh.vertex(fi, 2).cast<double>()) /
        3.0;
    Vector3d n = mesh.face_normals()[f].cast<double>();
    if (n.squaredNorm() < 0.5) n = Vector3d::UnitZ();
    samples[f] = field.sample(centroid, n, fi);
    has_other = has_other || samples[f].other_direction.squaredNorm() > 0;
  }
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) {
    throw std::runtime_error("fibre field file '" + path.string() + "': cannot open for writing");
  }
  out << "ply\nformat binary_little_endian 1.0\n"
      << "comment cfrp-inspect fibre field (docs/fibre-field.md); vertices in metres, part frame\n"
      << "element vertex " << mesh.num_vertices() << "\n"
      << "property float x\nproperty float y\nproperty float z\n"
      << "element face " << mesh.num_faces() << "\n"
      << "property list uchar int vertex_indices\n"
      << "property float fx\nproperty float fy\nproperty float fz\nproperty float coverage\n"
      << (has_other ? "property float wx\nproperty float wy\nproperty float wz\n" : "")
      << "end_header\n";
  for (const Eigen::Vector3f& v : mesh.vertices()) {
    for (int k = 0; k < 3; ++k) put<float>(out, v[k]);
  }
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const Eigen::Vector3i& idx = mesh.faces()[f];
    const FibreSample& s = samples[f];
    put<std::uint8_t>(out, 3);
    for (int k = 0; k < 3; ++k) put<std::int32_t>(out, idx[k]);
    for (int k = 0; k < 3; ++k) put<float>(out, static_cast<float>(s.direction[k]));
    put<float>(out, static_cast<float>(s.coverage));
    if (has_other) {
      for (int k = 0; k < 3; ++k) put<float>(out, static_cast<float>(s.other_direction[k]));
    }
  }
  out.flush();
  if (!out) throw std::runtime_error("fibre field file '" + path.string() + "': write failed");
}

}  // namespace cfrp::sim
