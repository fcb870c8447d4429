#include "mapping/fibre_mapping.h"

#include <Eigen/Cholesky>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

#include "geometry/validation.h"
#include "mapping/fibre_estimator.h"
#include "mapping/internal/cone_fit.h"

// The vector kernels (internal/cone_fit.h) are instantiated for AVX2 and AVX-512 inside this
// file; GCC's -Wpsabi note about passing such vectors without AVX enabled is reported for the
// translation unit's end, where a push/pop cannot reach it. No vector crosses a call boundary.
#pragma GCC diagnostic ignored "-Wpsabi"

namespace cfrp::mapping {
namespace {

constexpr int kMaxImages = 32;

// Per-set light geometry and sample corrections (fibre_mapping.h), from the nominal sensor model
// and the calibrations only.
struct SetGeometry {
  int n = 0;
  Eigen::Vector3d light[kMaxImages], centre[kMaxImages], axis[kMaxImages];
  Eigen::Matrix3d R_camera_part[kMaxImages];
  double inv_gain[kMaxImages], falloff0[kMaxImages];

  SetGeometry(const RegisteredSet& set, const FibreEstimationConfig& cfg) : n(set.n) {
    const int ref = n / 2;
    for (int i = 0; i < n; ++i) {
      const geometry::Pose3& T =
          cfg.kind == FibreEstimatorKind::kMotion ? set.T_part_camera[i] : set.T_part_camera[ref];
      const auto led = static_cast<std::size_t>(set.led[i]);
      const Eigen::Vector3d& P = cfg.led_positions_camera[led];
      light[i] = T * P;
      centre[i] = T.translation();
      axis[i] = T.linear().col(2);
      R_camera_part[i] = T.linear().transpose();
      inv_gain[i] = cfg.led_gains.empty() ? 1.0 : 1.0 / cfg.led_gains[led];
      const Eigen::Vector3d d0 = Eigen::Vector3d(0, 0, cfg.standoff_m) - P;
      falloff0[i] = std::pow(d0.z() / d0.norm(), cfg.emission_exponent) / d0.squaredNorm();
    }
  }

  // Unit light direction of image i at X, and the fall-off F_i relative to the nominal point.
  double falloff(int i, const Eigen::Vector3d& X, double emission_exponent, Eigen::Vector3d& l) const {
    const Eigen::Vector3d to_led = light[i] - X;
    const double r2 = to_led.squaredNorm();
    l = to_led / std::sqrt(r2);
    const double cos_e = std::max(1e-3, -axis[i].dot(l));
    return std::pow(cos_e, emission_exponent) / r2 / falloff0[i];
  }

  // ρ² of X in image i: squared undistorted normalised radius.
  double radius2(int i, const Eigen::Vector3d& X) const {
    const Eigen::Vector3d Xc = R_camera_part[i] * (X - centre[i]);
    return (Xc.x() * Xc.x() + Xc.y() * Xc.y()) / (Xc.z() * Xc.z());
  }

  // Half vectors and light directions of every image in the tangent frame (t1, t2, n).
  void tangent_directions(const Eigen::Vector3d& X, const Eigen::Vector3d& t1,
                          const Eigen::Vector3d& t2, const Eigen::Vector3d& nrm,
                          Eigen::Vector3f* h, Eigen::Vector3f* l) const {
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d li = (light[i] - X).normalized();
      const Eigen::Vector3d hv = (li + (centre[i] - X).normalized()).normalized();
      h[i] = Eigen::Vector3f(static_cast<float>(hv.dot(t1)), static_cast<float>(hv.dot(t2)),
                             static_cast<float>(hv.dot(nrm)));
      l[i] = Eigen::Vector3f(static_cast<float>(li.dot(t1)), static_cast<float>(li.dot(t2)),
                             static_cast<float>(li.dot(nrm)));
    }
  }
};

// tangent_basis() in float.
void tangent_basis_f(const Eigen::Vector3f& n, Eigen::Vector3f& t1, Eigen::Vector3f& t2) {
  Eigen::Vector3f ref = Eigen::Vector3f::UnitX();
  if (std::abs(n.x()) > 0.99f) ref = Eigen::Vector3f::UnitY();
  t1 = (ref - ref.dot(n) * n).normalized();
  t2 = n.cross(t1);
}

// The view-inclination filter (SurfaceFilterConfig::max_inclination_deg): the cosine between
// the reference camera's optical axis and a surface normal, against the bound's cosine.
struct InclinationFilter {
  Eigen::Vector3f axis;
  float cos_max;
  InclinationFilter(const RegisteredSet& set, const SurfaceFilterConfig& filter)
      : axis(set.T_part_camera[static_cast<std::size_t>(set.n / 2)].linear().col(2).cast<float>()),
        cos_max(static_cast<float>(std::cos(filter.max_inclination_deg * 3.14159265358979323846 / 180.0))) {}
  float cosine(const Eigen::Vector3f& normal) const { return -axis.dot(normal.normalized()); }
  bool keeps(float cosine) const { return cosine >= cos_max; }  // false for NaN
};

double vignetting(const FibreEstimationConfig& cfg, double r2) {
  return std::max(0.05, 1.0 + r2 * (cfg.vignetting_r2 + r2 * cfg.vignetting_r4));
}

void check_config(const FibreEstimationConfig& cfg, const RegisteredSet& set) {
  geometry::throw_if_invalid(cfg.validate(), "fibre estimation config");
  if (set.n < 5 || set.n > kMaxImages) throw std::invalid_argument("estimate_fibres: set size out of range");
  for (int i = 0; i < set.n; ++i) {
    if (set.led[i] < 0 || set.led[i] >= static_cast<int>(cfg.led_positions_camera.size())) {
      throw std::invalid_argument("estimate_fibres: LED index out of range of the sensor model");
    }
  }
}

// A fit of any model, reduced to what the mapper needs.
struct AngleFit {
  double psi = 0, tilt = 0, modulation = 0, residual = 0;
  bool ok = false;
};

AngleFit fit_model(FibreModel model, const ConeModel& cone, int n, const float* y,
                   const Eigen::Vector3f* h, const Eigen::Vector3f* l) {
  const auto un = static_cast<std::size_t>(n);
  AngleFit a;
  switch (model) {
    case FibreModel::kCone: {
      const ConeFit f = fit_cone_model({y, un}, {h, un}, {l, un}, cone);
      double mean = 0;
      for (int i = 0; i < n; ++i) mean += y[i] / n;
      a = {f.psi_rad, f.tilt_rad, f.modulation, mean > 0 ? f.rms_residual / mean : 1.0, f.ok};
      break;
    }
    case FibreModel::kHalfVector: {
      Eigen::Vector2f ht[kMaxImages];
      for (int i = 0; i < n; ++i) ht[i] = h[i].head<2>();
      const HalfVectorFit f = fit_half_vector_model({y, un}, {ht, un});
      a = {f.angle_rad(), 0.0, f.modulation(), 0.0, f.ok};
      break;
    }
    case FibreModel::kHarmonic: {
      float phi[kMaxImages];
      for (int i = 0; i < n; ++i) phi[i] = std::atan2(h[i].y(), h[i].x());
      const HarmonicFit f = fit_harmonics({y, un}, {phi, un});
      a = {f.angle_rad(), 0.0, f.modulation(), 0.0, f.ok};
      break;
    }
  }
  return a;
}

}  // namespace

std::vector<std::string> FibreEstimationConfig::validate() const {
  std::vector<std::string> e;
  if (led_positions_camera.size() < 5) e.push_back("the sensor model needs at least 5 LED positions");
  if (!led_gains.empty() && led_gains.size() != led_positions_camera.size()) {
    e.push_back("led_gains must have one entry per LED");
  }
  for (double g : led_gains) {
    if (!(g > 0)) {
      e.push_back("led_gains must be > 0");
      break;
    }
  }
  if (!(cone.lobe_sigma_rad > 0.01 && cone.lobe_sigma_rad < 1.5)) e.push_back("cone.lobe_sigma_rad must be in (0.01, 1.5)");
  if (!(cone.diffuse_ratio >= 0)) e.push_back("cone.diffuse_ratio must be >= 0");
  if (!(cone.max_tilt_rad >= 0 && cone.max_tilt_rad <= 0.5)) e.push_back("cone.max_tilt_rad must be in [0, 0.5]");
  if (cone.gauss_newton_iterations < 1 || cone.gauss_newton_iterations > 10) {
    e.push_back("cone.gauss_newton_iterations must be in [1, 10]");
  }
  if (cone.grid_psi_nodes < 6 || cone.grid_psi_nodes > 48) e.push_back("cone.grid_psi_nodes must be in [6, 48]");
  if (!std::isfinite(black_level_dn) || black_level_dn < 0) e.push_back("black_level_dn must be >= 0");
  if (!std::isfinite(vignetting_r2) || !std::isfinite(vignetting_r4)) e.push_back("vignetting coefficients must be finite");
  if (!(min_modulation >= 0)) e.push_back("min_modulation must be >= 0");
  if (!(max_residual > 0)) e.push_back("max_residual must be > 0");
  if (smoothing_radius_px < 0 || smoothing_radius_px > 8) e.push_back("smoothing_radius_px must be in [0, 8]");
  if (smoothing_max_radius_px < 0 || smoothing_max_radius_px > 8) e.push_back("smoothing_max_radius_px must be in [0, 8]");
  if (!(smoothing_target_sigma_deg > 0 && smoothing_target_sigma_deg <= 10)) {
    e.push_back("smoothing_target_sigma_deg must be in (0, 10]");
  }
  if (!(smoothing_gate_deg > 0 && smoothing_gate_deg <= 180)) e.push_back("smoothing_gate_deg must be in (0, 180]");
  for (const auto& m : refinement.validate()) e.push_back(m);
  return e;
}

namespace {

// True when the set can be estimated: sizes consistent, LEDs known to the sensor model, poses
// finite (the real-time path refuses such a set instead of throwing).
bool set_is_consistent(const RegisteredSet& set, const FibreEstimationConfig& cfg) {
  if (set.n < 5 || set.n > kMaxImages || set.width <= 0 || set.height <= 0) return false;
  const std::size_t np = static_cast<std::size_t>(set.width) * static_cast<std::size_t>(set.height);
  const auto n = static_cast<std::size_t>(set.n);
  if (set.values.size() < np * n || set.valid.size() < np || set.point.size() < np ||
      set.normal.size() < np || set.T_part_camera.size() < n || set.led.size() < n) {
    return false;
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (set.led[i] < 0 || set.led[i] >= static_cast<int>(cfg.led_positions_camera.size())) return false;
    if (!set.T_part_camera[i].matrix().allFinite()) return false;
  }
  return true;
}

// Lane j of a filled batch through fit_model, one pixel at a time (the samples un-normalised).
template <int L>
AngleFit fit_lane(FibreModel model, const ConeModel& cone, const internal::ConeBatch<L>& b,
                  int j, float mean_y) {
  float y[kMaxImages];
  Eigen::Vector3f hv[kMaxImages], lv[kMaxImages];
  for (int i = 0; i < b.n; ++i) {
    y[i] = b.y[i][j] * mean_y;
    hv[i] = {b.hx[i][j], b.hy[i][j], b.hz[i][j]};
    lv[i] = {b.lx[i][j], b.ly[i][j], b.lz[i][j]};
  }
  AngleFit f = fit_model(model, cone, b.n, y, hv, lv);
  if (mean_y <= 0) f.ok = false;
  return f;
}

// Per-set constants of the batched kernel (float).
struct SetConstants {
  float light[kMaxImages][3], centre[kMaxImages][3], axis[kMaxImages][3], R[kMaxImages][9];
  float inv_gain[kMaxImages], falloff0[kMaxImages];
};

// Fills the kernel inputs of one batch: tangent-frame half vectors and light directions of every
// image at its own pose, and the corrected samples y_i = (I_i − black) / (G_i F_i V_i) divided by
// their mean (fibre_mapping.h).
template <int L>
[[gnu::always_inline]] inline void fill_batch(const RegisteredSet& set, const FibreEstimationConfig& cfg, const SetConstants& k,
                const std::int32_t* pix, int count, internal::ConeBatch<L>& b, float* mean_y,
                float* mean_dn) {
  const int n = set.n;
  b.n = n;
  float X[3][L], N[3][L], T1[3][L], T2[3][L];
  for (int j = 0; j < L; ++j) {
    const std::size_t p = static_cast<std::size_t>(pix[j < count ? j : 0]);
    const Eigen::Vector3f& x = set.point[p];
    const Eigen::Vector3f nn = set.normal[p].normalized();
    for (int c = 0; c < 3; ++c) X[c][j] = x[c], N[c][j] = nn[c];
  }
  // Tangent basis (tangent_basis()): t₁ = +X (or +Y near ±X) projected on the plane, t₂ = n × t₁.
  for (int j = 0; j < L; ++j) {
    const bool use_y = std::abs(N[0][j]) > 0.99f;
    const float rx = use_y ? 0.0f : 1.0f, ry = use_y ? 1.0f : 0.0f;
    const float d = rx * N[0][j] + ry * N[1][j];
    float a = rx - d * N[0][j], bb = ry - d * N[1][j], c = -d * N[2][j];
    const float inv = internal::rsqrt(a * a + bb * bb + c * c);
    a *= inv, bb *= inv, c *= inv;
    T1[0][j] = a, T1[1][j] = bb, T1[2][j] = c;
    T2[0][j] = N[1][j] * c - N[2][j] * bb;
    T2[1][j] = N[2][j] * a - N[0][j] * c;
    T2[2][j] = N[0][j] * bb - N[1][j] * a;
  }
  const float black = static_cast<float>(cfg.black_level_dn);
  const float v1 = static_cast<float>(cfg.vignetting_r2), v2 = static_cast<float>(cfg.vignetting_r4);
  const bool unit_exponent = cfg.emission_exponent == 1.0;
  const float expo = static_cast<float>(cfg.emission_exponent);
  float sum[L], sum_dn[L];
  for (int j = 0; j < L; ++j) sum[j] = sum_dn[j] = 0;
  float I[L];
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < L; ++j) {
      const std::size_t p = static_cast<std::size_t>(pix[j < count ? j : 0]);
      I[j] = set.values[p * static_cast<std::size_t>(n) + static_cast<std::size_t>(i)];
      sum_dn[j] += I[j] - black;
    }
    float ce[L];
    for (int j = 0; j < L; ++j) {
      const float dx = k.light[i][0] - X[0][j], dy = k.light[i][1] - X[1][j], dz = k.light[i][2] - X[2][j];
      const float r2 = dx * dx + dy * dy + dz * dz;
      const float ir = internal::rsqrt(r2);
      const float lx = dx * ir, ly = dy * ir, lz = dz * ir;
      const float vx = k.centre[i][0] - X[0][j], vy = k.centre[i][1] - X[1][j], vz = k.centre[i][2] - X[2][j];
      const float iv = internal::rsqrt(vx * vx + vy * vy + vz * vz);
      float hx = lx + vx * iv, hy = ly + vy * iv, hz = lz + vz * iv;
      const float ih = internal::rsqrt(hx * hx + hy * hy + hz * hz);
      hx *= ih, hy *= ih, hz *= ih;
      b.hx[i][j] = hx * T1[0][j] + hy * T1[1][j] + hz * T1[2][j];
      b.hy[i][j] = hx * T2[0][j] + hy * T2[1][j] + hz * T2[2][j];
      b.hz[i][j] = hx * N[0][j] + hy * N[1][j] + hz * N[2][j];
      b.lx[i][j] = lx * T1[0][j] + ly * T1[1][j] + lz * T1[2][j];
      b.ly[i][j] = lx * T2[0][j] + ly * T2[1][j] + lz * T2[2][j];
      b.lz[i][j] = lx * N[0][j] + ly * N[1][j] + lz * N[2][j];
      // Fall-off (r₀/r)² (cos ε / cos ε₀)^e and vignetting at ρ² of X in image i.
      ce[j] = std::max(1e-3f, -(k.axis[i][0] * lx + k.axis[i][1] * ly + k.axis[i][2] * lz));
      const float* R = k.R[i];
      const float xc = -(R[0] * vx + R[1] * vy + R[2] * vz);
      const float yc = -(R[3] * vx + R[4] * vy + R[5] * vz);
      const float zc = -(R[6] * vx + R[7] * vy + R[8] * vz);
      const float rho2 = (xc * xc + yc * yc) / (zc * zc);
      const float V = std::max(0.05f, 1.0f + rho2 * (v1 + rho2 * v2));
      b.y[i][j] = (I[j] - black) * k.inv_gain[i] * k.falloff0[i] * r2 / V;  // ÷ cos^e below
    }
    if (unit_exponent) {
      for (int j = 0; j < L; ++j) b.y[i][j] /= ce[j];
    } else {
      for (int j = 0; j < L; ++j) b.y[i][j] /= std::pow(ce[j], expo);
    }
    for (int j = 0; j < L; ++j) sum[j] += b.y[i][j];
  }
  const float inv_n = 1.0f / static_cast<float>(n);
  for (int j = 0; j < L; ++j) {
    mean_y[j] = sum[j] * inv_n;
    mean_dn[j] = sum_dn[j] * inv_n;
    const float s = mean_y[j] > 0 ? 1.0f / mean_y[j] : 0.0f;
    for (int i = 0; i < n; ++i) b.y[i][j] *= s;
  }
}

// The batched cone-model solvers (ConeSolver::kGaussNewton, kGridGaussNewton).
struct BatchSolver {
  bool grid_start = true;
  float sigma = 0.2f, kappa = 0.2f, tmax = 0;
  int iterations = 4, psi_nodes = 12;
};

// Pass 2 of estimate_fibres(): the fits of the candidate pixels in batches of L (one vector of
// the ISA the caller is compiled for) and the fit filters; accepted pixels get their angle,
// modulation, residual and tilt, (cos ψ, sin ψ) and m (cos 2ψ, sin 2ψ) for pass 3 (which
// writes angle_rad).
struct FitPass {
  const RegisteredSet* set;
  const FibreEstimationConfig* cfg;
  const SetConstants* kc;
  const std::int32_t* cand;
  std::size_t nc;
  BatchSolver solver;
  bool fast;          // cone model, batched solver
  FibreMeasurements* out;
  std::uint8_t* ok;
  float *cp, *sp, *c2, *s2;
  float* var;         // (JᵀJ)⁻¹_ψψ of the fit (batched solvers), 0 where unknown
  float* dn;          // mean of the pixel's samples above black (DN)
};

template <int L>
[[gnu::always_inline]] inline void fit_pass(const FitPass& a) {
  const RegisteredSet& set = *a.set;
  const FibreEstimationConfig& cfg = *a.cfg;
  FibreMeasurements& out = *a.out;
  const BatchSolver& solver = a.solver;
  const int n = set.n;
  const float max_res = static_cast<float>(cfg.max_residual);
  const float min_mod = static_cast<float>(cfg.min_modulation);
  const float inv_n = 1.0f / static_cast<float>(n);
  internal::ConeBatch<L> batch;
  alignas(64) float mean_y[L], mean_dn[L];
  for (std::size_t b0 = 0; b0 < a.nc; b0 += L) {
    const int count = static_cast<int>(std::min<std::size_t>(L, a.nc - b0));
    const std::int32_t* pix = a.cand + b0;
    struct LaneFit {
      float c = 1, s = 0, tilt = 0, modulation = 0, residual = 0, var = 0, dn = 0;
      bool ok = false;
    } fits[L];
    auto from_angle = [](const AngleFit& f, LaneFit& r) {
      r.ok = f.ok && std::isfinite(f.psi);
      r.c = static_cast<float>(std::cos(f.psi));
      r.s = static_cast<float>(std::sin(f.psi));
      // (cos ψ, sin ψ) with ψ ∈ [0, π) as the batched solvers return it.
      if (r.s < 0 || (r.s == 0 && r.c < 0)) r.c = -r.c, r.s = -r.s;
      r.tilt = static_cast<float>(f.tilt);
      r.modulation = static_cast<float>(f.modulation);
      r.residual = static_cast<float>(f.residual);
    };
    fill_batch(set, cfg, *a.kc, pix, count, batch, mean_y, mean_dn);
    if (a.fast) {
      if (solver.grid_start) {
        internal::fit_cone_batch_grid(batch, solver.sigma, solver.kappa, solver.tmax,
                                      solver.psi_nodes, solver.iterations);
      } else {
        internal::fit_cone_batch(batch, solver.sigma, solver.kappa, solver.tmax, solver.iterations);
      }
      for (int j = 0; j < count; ++j) {
        LaneFit& f = fits[j];
        if (!batch.ok[j] && mean_y[j] > 0 && !solver.grid_start) {
          // No positive amplitude: the grid search decides (rare: resin, gaps, noise).
          ConeModel grid = cfg.cone;
          grid.solver = ConeSolver::kGridSearch;
          from_angle(fit_lane(FibreModel::kCone, grid, batch, j, mean_y[j]), f);
          ++out.grid_fallbacks;
          continue;
        }
        f.ok = batch.ok[j] && mean_y[j] > 0 && std::isfinite(batch.cpsi[j]) &&
               std::isfinite(batch.spsi[j]);
        f.c = batch.cpsi[j];
        f.s = batch.spsi[j];
        f.tilt = batch.tilt[j];
        f.modulation = batch.amp[j] * (batch.gmax[j] - batch.gmin[j]);
        f.residual = std::sqrt(batch.rss[j] * inv_n);
        f.var = std::min(batch.var_psi[j], 1e6f);
        f.dn = mean_dn[j];
      }
    } else {
      for (int j = 0; j < count; ++j) from_angle(fit_lane(cfg.model, cfg.cone, batch, j, mean_y[j]), fits[j]);
    }
    for (int j = 0; j < count; ++j) {
      const std::size_t p = static_cast<std::size_t>(pix[j]);
      const LaneFit& f = fits[j];
      if (!f.ok) {
        ++out.rejected_ill_conditioned;
        continue;
      }
      if (!(f.modulation >= min_mod)) {
        ++out.rejected_low_modulation;
        out.no_fibre[p] = 1;
        continue;
      }
      if (!(f.residual <= max_res)) {
        ++out.rejected_residual;
        out.no_fibre[p] = 1;
        continue;
      }
      a.ok[p] = 1;
      const float m = f.modulation;
      out.modulation[p] = m;
      out.residual[p] = f.residual;
      out.tilt_rad[p] = f.tilt;
      a.cp[p] = f.c;
      a.sp[p] = f.s;
      a.var[p] = f.var;
      a.dn[p] = f.dn;
      a.c2[p] = m * (f.c * f.c - f.s * f.s);
      a.s2[p] = m * 2.0f * f.c * f.s;
    }
  }
}

// One instantiation per vector ISA; the best the CPU has is chosen once (fit_pass_for_cpu).
__attribute__((target("arch=x86-64-v4"))) void fit_pass_avx512(const FitPass& a) { fit_pass<16>(a); }
__attribute__((target("arch=x86-64-v3"))) void fit_pass_avx2(const FitPass& a) { fit_pass<8>(a); }
void fit_pass_baseline(const FitPass& a) { fit_pass<4>(a); }

using FitPassFn = void (*)(const FitPass&);
FitPassFn fit_pass_for_cpu() {
  __builtin_cpu_init();
  if (__builtin_cpu_supports("x86-64-v4")) return fit_pass_avx512;
  if (__builtin_cpu_supports("x86-64-v3")) return fit_pass_avx2;
  return fit_pass_baseline;
}

}  // namespace

void FibreMeasurements::begin(int w, int h, std::uint64_t registered_pixels) {
  const std::size_t np = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
  width = w;
  height = h;
  valid.assign(np, 0);
  no_fibre.assign(np, 0);
  angle_rad.assign(np, 0.0f);
  direction.assign(np, Eigen::Vector3f::Zero());
  modulation.assign(np, 0.0f);
  residual.assign(np, 0.0f);
  tilt_rad.assign(np, 0.0f);
  inclination_rad.assign(np, 0.0f);
  distance_m.assign(np, 0.0f);
  sigma_rad.assign(np, 0.0f);
  window_radius_px.assign(np, 0);
  registered = registered_pixels;
  accepted = rejected_dark = rejected_saturated = rejected_low_modulation = 0;
  rejected_residual = rejected_ill_conditioned = rejected_inclination = rejected_distance = 0;
  timing = {};
  grid_fallbacks = 0;
}

namespace {

// estimate_fibres() over the pixels of `mask` (all where null), averaging over `radius` px.
EstimateStatus estimate_impl(const RegisteredSet& set, const FibreEstimationConfig& cfg,
                             const SurfaceFilterConfig& filter, FibreMeasurements& out,
                             const std::uint8_t* mask, int radius, int max_radius) {
  geometry::throw_if_invalid(cfg.validate(), "fibre estimation config");
  const auto t_start = std::chrono::steady_clock::now();
  const bool consistent = set_is_consistent(set, cfg);
  const int n = consistent ? set.n : 0, w = set.width > 0 ? set.width : 0, h = set.height > 0 ? set.height : 0;
  const std::size_t np = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
  out.begin(w, h, consistent ? set.num_valid : 0);
  if (!consistent) {
    ++out.rejected_sets;
    return EstimateStatus::kBadSet;
  }

  const SetGeometry geo(set, cfg);
  SetConstants kc;
  for (int i = 0; i < n; ++i) {
    for (int c = 0; c < 3; ++c) {
      kc.light[i][c] = static_cast<float>(geo.light[i][c]);
      kc.centre[i][c] = static_cast<float>(geo.centre[i][c]);
      kc.axis[i][c] = static_cast<float>(geo.axis[i][c]);
    }
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) kc.R[i][3 * r + c] = static_cast<float>(geo.R_camera_part[i](r, c));
    }
    kc.inv_gain[i] = static_cast<float>(geo.inv_gain[i]);
    kc.falloff0[i] = static_cast<float>(geo.falloff0[i]);
  }
  const int ref = n / 2;
  const Eigen::Vector3f ref_centre = set.T_part_camera[ref].translation().cast<float>();
  const InclinationFilter inclination(set, filter);
  const float sat = static_cast<float>(cfg.saturation_dn);
  const float min_sum = static_cast<float>(cfg.min_mean_dn) * static_cast<float>(n);
  const float dmin = static_cast<float>(filter.min_distance_m), dmax = static_cast<float>(filter.max_distance_m);

  // Pass 1: raw-sample and view filters; the surviving pixels are fitted in batches.
  auto& ok = out.scratch_ok;
  ok.assign(np, 0);
  auto& cand = out.scratch_candidates;
  cand.resize(np + 16);
  std::size_t nc = 0;
  for (std::size_t p = 0; p < np; ++p) {
    if (!set.valid[p] || set.normal[p].squaredNorm() < 1e-12f || (mask && !mask[p])) continue;
    const float* v = &set.values[p * static_cast<std::size_t>(n)];
    bool saturated = false, finite = true;
    float sum = 0;
    for (int i = 0; i < n; ++i) {
      saturated = saturated || v[i] >= sat;
      finite = finite && std::isfinite(v[i]);
      sum += v[i];
    }
    if (saturated || !finite) {
      ++out.rejected_saturated;
      continue;
    }
    if (sum < min_sum) {
      ++out.rejected_dark;
      continue;
    }
    const float cos_incl = inclination.cosine(set.normal[p]);
    if (!inclination.keeps(cos_incl)) {
      ++out.rejected_inclination;
      continue;
    }
    const float dist = (set.point[p] - ref_centre).norm();
    if (dist < dmin || dist > dmax) {
      ++out.rejected_distance;
      continue;
    }
    out.inclination_rad[p] = std::acos(std::min(1.0f, cos_incl));
    out.distance_m[p] = dist;
    cand[nc++] = static_cast<std::int32_t>(p);
  }

  // Pass 2: per-pixel fits with the light geometry of each pixel, in batches (fit_pass).
  auto& c2 = out.scratch_c2;
  auto& s2 = out.scratch_s2;
  auto& cp = out.scratch_cpsi;
  auto& sp = out.scratch_spsi;
  auto& var = out.scratch_var;
  auto& dn = out.scratch_dn;
  c2.resize(np);
  s2.resize(np);
  cp.resize(np);
  sp.resize(np);
  var.resize(np);
  dn.resize(np);
  FitPass pass;
  pass.set = &set;
  pass.cfg = &cfg;
  pass.kc = &kc;
  pass.cand = cand.data();
  pass.nc = nc;
  pass.fast = cfg.model == FibreModel::kCone && cfg.cone.solver != ConeSolver::kGridSearch;
  pass.solver.grid_start = cfg.cone.solver == ConeSolver::kGridGaussNewton;
  pass.solver.sigma = static_cast<float>(cfg.cone.lobe_sigma_rad);
  pass.solver.kappa = static_cast<float>(cfg.cone.diffuse_ratio);
  pass.solver.tmax = static_cast<float>(std::clamp(cfg.cone.max_tilt_rad, 0.0, 0.5));
  pass.solver.iterations = std::clamp(cfg.cone.gauss_newton_iterations, 1, 10);
  pass.solver.psi_nodes = std::clamp(cfg.cone.grid_psi_nodes, 6, 48);
  pass.out = &out;
  pass.ok = ok.data();
  pass.cp = cp.data(), pass.sp = sp.data(), pass.c2 = c2.data(), pass.s2 = s2.data();
  pass.var = var.data();
  pass.dn = dn.data();
  static const FitPassFn fit_pass_best = fit_pass_for_cpu();
  fit_pass_best(pass);
  const auto t_mid = std::chrono::steady_clock::now();

  // Pass 3: average over the accepted pixels of the (2r+1)² neighbourhood as axial vectors
  // e^{2jψ} weighted by modulation, then the 3D direction cos θ (cos ψ t₁ + sin ψ t₂) + sin θ n.
  // θ of a neighbour whose ψ̂ sits across the 0/π wrap from the mean (axial distance > 90°,
  // i.e. (cos ψ_q, sin ψ_q)·(cos ψ̄, sin ψ̄) < 0) counts with its sign flipped.
  // Weights: the modulation, and with residual_weighting also 1 / (1 + (res / r₀)²), r₀ the
  // median residual of the set's accepted pixels (what the camera noise leaves): a pixel whose
  // samples the model explains worse than the noise (mixed tows near an edge, a crimp
  // reversal) counts less.
  auto& wt = out.scratch_weight;
  wt.resize(np);
  // The set's median residual r₀: the scale of the residual weights (and whether the set has
  // the residuals that the predicted σ below scales from).
  float r0 = 0;
  if (cfg.residual_weighting || pass.fast) {
    auto& res = out.scratch_residual;
    res.clear();
    res.reserve(np);
    for (std::size_t p = 0; p < np; ++p) {
      if (ok[p]) res.push_back(out.residual[p]);
    }
    if (!res.empty()) {
      std::nth_element(res.begin(), res.begin() + static_cast<long>(res.size() / 2), res.end());
      r0 = std::max(1e-5f, res[res.size() / 2]);
    }
  }
  const bool weigh = cfg.residual_weighting && r0 > 0;
  for (std::size_t p = 0; p < np; ++p) {
    if (!ok[p]) continue;
    float f = 1;
    if (weigh) {
      const float x = out.residual[p] / r0;
      f = 1.0f / (1.0f + x * x);
      c2[p] *= f, s2[p] *= f;
    }
    wt[p] = out.modulation[p] * f;
  }
  // Variance of each pixel's normalised samples' noise. The camera's is shot noise: var(I) ∝ I
  // in DN, so var(I / Ī) = c / Ī for a pixel of mean Ī (DN above black). A pixel's rss is its
  // σ² χ² with dof = n − the fit's unknowns (ψ, A, C and θ when tilted), so c = median(rss · Ī)
  // / (median of χ²_dof) (Wilson–Hilferty) over the set's accepted pixels. The averaged angle's
  // variance is then Σ w² σ² v / (Σ w)², v = (JᵀJ)⁻¹_ψψ of each pixel, w its weight (the axial
  // average is linear in the small deviations of its members); var below holds σ² v. It counts
  // the camera noise, not the model's bias.
  const int dof = n - (pass.solver.tmax > 0 ? 4 : 3);
  bool have_noise = false;
  if (pass.fast && dof >= 1 && r0 > 0) {
    auto& prod = out.scratch_residual;
    prod.clear();
    for (std::size_t p = 0; p < np; ++p) {
      if (ok[p]) prod.push_back(static_cast<float>(n) * out.residual[p] * out.residual[p] * std::max(1.0f, dn[p]));
    }
    std::nth_element(prod.begin(), prod.begin() + static_cast<long>(prod.size() / 2), prod.end());
    const double k = dof, chi2_median = k * std::pow(1.0 - 2.0 / (9.0 * k), 3);
    const float c = static_cast<float>(prod[prod.size() / 2] / chi2_median);
    for (std::size_t p = 0; p < np; ++p) {
      if (ok[p]) var[p] *= c / std::max(1.0f, dn[p]);
    }
    have_noise = c > 0;
  }
  const int r_max = std::max(radius, max_radius);
  const bool adaptive = r_max > radius && have_noise;
  const float target = static_cast<float>(cfg.smoothing_target_sigma_deg * M_PI / 180.0);
  const float target_var = target * target;
  // The gate: neighbour q joins p's average when cos 2(ψ_q − ψ_p) ≥ cos 2·gate, i.e. its axial
  // vector (cos 2ψ_q, sin 2ψ_q) = (c² − s², 2cs) is within 2·gate of p's.
  const bool gated = cfg.smoothing_gate_deg < 90;
  // The tilts are averaged with their signs against the mean axis (below). With a gate under
  // 45° every member is within the gate of p and the mean too, so within 90° of the mean: its
  // sign against the mean is its sign against p times p's, and the tilts sum in the same pass
  // as the axial vectors; otherwise a second pass over the window once the mean is known.
  const bool fused_tilt = gated && cfg.smoothing_gate_deg < 45;
  const float cos_gate2 = static_cast<float>(std::cos(2.0 * cfg.smoothing_gate_deg * M_PI / 180.0));
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (!ok[p]) continue;
      const float pc2 = cp[p] * cp[p] - sp[p] * sp[p], ps2 = 2 * cp[p] * sp[p];
      const auto joins = [&](std::size_t q) {
        return ok[q] && (!gated || (cp[q] * cp[q] - sp[q] * sp[q]) * pc2 + 2 * cp[q] * sp[q] * ps2 >= cos_gate2);
      };
      // Σ of the axial vectors, the weights, w² v and (when fused_tilt) the tilts signed
      // against p's own axis, over the members whose Chebyshev distance from p is in
      // (inner, outer].
      float sc = 0, ss = 0, sw = 0, swwv = 0, stp = 0;
      const auto add_ring = [&](int inner, int outer) {
        const int v0 = std::max(0, v - outer), v1 = std::min(h - 1, v + outer);
        const int u0 = std::max(0, u - outer), u1 = std::min(w - 1, u + outer);
        for (int vv = v0; vv <= v1; ++vv) {
          const std::size_t row = static_cast<std::size_t>(vv) * w;
          const bool inner_row = std::abs(vv - v) <= inner;
          for (int uu = u0; uu <= u1; ++uu) {
            if (inner_row && std::abs(uu - u) <= inner) continue;
            const std::size_t q = row + uu;
            if (!joins(q)) continue;
            sc += c2[q], ss += s2[q], sw += wt[q], swwv += wt[q] * wt[q] * var[q];
            if (fused_tilt) {
              const float sign = cp[q] * cp[p] + sp[q] * sp[p] < 0 ? -1.0f : 1.0f;
              stp += wt[q] * sign * out.tilt_rad[q];
            }
          }
        }
      };
      add_ring(-1, radius);
      int r = radius;
      while (adaptive && r < r_max && swwv > target_var * sw * sw) {
        add_ring(r, r + 1);
        ++r;
      }
      out.window_radius_px[p] = static_cast<std::uint8_t>(r);
      out.sigma_rad[p] = have_noise && sw > 0 ? std::sqrt(swwv) / sw : 0.0f;
      float ca = cp[p], sa = sp[p], th = out.tilt_rad[p];
      if (r > 0) {
        // Half angle of (sc, ss) with ψ̄ ∈ [0, π).
        const float norm = std::sqrt(sc * sc + ss * ss);
        const float C2 = norm > 0 ? sc / norm : 1.0f;
        ca = std::sqrt(std::max(0.0f, 0.5f * (1 + C2)));
        sa = std::sqrt(std::max(0.0f, 0.5f * (1 - C2)));
        if (ss < 0) ca = -ca;
        if (fused_tilt) {
          // The members' signs against the mean are their signs against p times p's.
          const float sign_p = cp[p] * ca + sp[p] * sa < 0 ? -1.0f : 1.0f;
          th = sw > 0 ? sign_p * stp / sw : 0.0f;
        } else {
          const int v0 = std::max(0, v - r), v1 = std::min(h - 1, v + r);
          const int u0 = std::max(0, u - r), u1 = std::min(w - 1, u + r);
          float st = 0, stw = 0;
          for (int vv = v0; vv <= v1; ++vv) {
            const std::size_t row = static_cast<std::size_t>(vv) * w;
            for (int uu = u0; uu <= u1; ++uu) {
              const std::size_t q = row + uu;
              if (!joins(q)) continue;
              const float sign = cp[q] * ca + sp[q] * sa < 0 ? -1.0f : 1.0f;
              st += wt[q] * sign * out.tilt_rad[q];
              stw += wt[q];
            }
          }
          th = stw > 0 ? st / stw : 0.0f;
        }
      }
      // Stored after the whole pass: neighbours still read the unsmoothed values.
      out.direction[p] = Eigen::Vector3f(ca, sa, th);  // (cos ψ̄, sin ψ̄), θ̄ parked until then
    }
  }
  for (std::size_t p = 0; p < np; ++p) {
    if (!ok[p]) continue;
    float ca = out.direction[p].x(), sa = out.direction[p].y();
    const float th = out.direction[p].z();
    if (sa < 0 || (sa == 0 && ca < 0)) ca = -ca, sa = -sa;  // ψ̄ ∈ [0, π)
    float a = std::atan2(sa, ca);
    if (a >= 3.14159265f) a -= 3.14159265f;
    const Eigen::Vector3f nrm = set.normal[p].normalized();
    Eigen::Vector3f t1, t2;
    tangent_basis_f(nrm, t1, t2);
    out.angle_rad[p] = a;
    out.tilt_rad[p] = th;
    out.valid[p] = 1;
    // |θ̄| ≤ max_tilt ≤ 0.5 rad: the small-angle series are exact in float there.
    out.direction[p] = internal::cos_small(th) * (ca * t1 + sa * t2) + internal::sin_small(th) * nrm;
    ++out.accepted;
  }
  const auto t_end = std::chrono::steady_clock::now();
  out.timing.estimation_s = std::chrono::duration<double>(t_mid - t_start).count();
  out.timing.mapping_s = std::chrono::duration<double>(t_end - t_mid).count();
  return EstimateStatus::kOk;
}

}  // namespace

EstimateStatus estimate_fibres(const RegisteredSet& set, const FibreEstimationConfig& cfg,
                               const SurfaceFilterConfig& filter, FibreMeasurements& out) {
  // The radii are in reference pixels: on a coarser grid (RegisteredSet::step), rounded to
  // whole set pixels (each set pixel already averages its step × step cell).
  const int step = std::max(1, set.step);
  return estimate_impl(set, cfg, filter, out, nullptr, (cfg.smoothing_radius_px + step / 2) / step,
                       (cfg.smoothing_max_radius_px + step / 2) / step);
}

namespace {

// g_i(ψ, θ) of the cone model (fibre_estimator.h) for tangent-frame h, l, and its derivatives
// with respect to ψ and θ; f, f_ψ, f_θ: the fibre axis and its derivatives.
void cone_g(const Eigen::Vector3f& h, const Eigen::Vector3f& l, const Eigen::Vector3d& f,
            const Eigen::Vector3d& f_psi, const Eigen::Vector3d& f_tilt, double inv_2s2, double kappa,
            double& g, double& g_psi, double& g_tilt) {
  const Eigen::Vector3d hd = h.cast<double>(), ld = l.cast<double>();
  const double hf = hd.dot(f), lf = ld.dot(f);
  const double e = std::exp(-hf * hf * inv_2s2);
  const double q = std::sqrt(std::max(1e-12, 1.0 - lf * lf));
  g = e + kappa * q;
  const double de = -2 * inv_2s2 * hf * e, dq = -kappa * lf / q;
  g_psi = de * hd.dot(f_psi) + dq * ld.dot(f_psi);
  g_tilt = de * hd.dot(f_tilt) + dq * ld.dot(f_tilt);
}

}  // namespace

std::vector<std::string> ShiftRefinementConfig::validate() const {
  std::vector<std::string> e;
  if (iterations < 0 || iterations > 20) e.push_back("refinement iterations must be in [0, 20]");
  if (stride_px < 1 || stride_px > 64) e.push_back("refinement stride_px must be in [1, 64]");
  if (target_pixels < 100) e.push_back("refinement target_pixels must be >= 100");
  if (!(max_residual > 0 && max_residual <= 1)) e.push_back("refinement max_residual must be in (0, 1]");
  if (!(prior_sigma_px > 0 && prior_sigma_px <= 100)) e.push_back("refinement prior_sigma_px must be in (0, 100]");
  if (!(max_shift_px > 0 && max_shift_px <= 50)) e.push_back("refinement max_shift_px must be in (0, 50]");
  if (min_pixels < 1) e.push_back("refinement min_pixels must be >= 1");
  if (!(smoothing_sigma_px > 0 && smoothing_sigma_px <= 8)) e.push_back("refinement smoothing_sigma_px must be in (0, 8]");
  if (!(min_step_px >= 0 && min_step_px < 1)) e.push_back("refinement min_step_px must be in [0, 1)");
  return e;
}

RegistrationRefiner::RegistrationRefiner() = default;
RegistrationRefiner::~RegistrationRefiner() = default;

EstimateStatus RegistrationRefiner::estimate(Registration& reg, RegisteredSet& set,
                                             const FibreEstimationConfig& cfg,
                                             const SurfaceFilterConfig& filter, FibreMeasurements& meas,
                                             SampleLocations* where, ShiftRefinementStats* stats) {
  ShiftRefinementStats st;
  refine(reg, set, cfg, filter, meas, where, st);
  if (stats) *stats = st;
  return estimate_fibres(set, cfg, filter, meas);
}

void RegistrationRefiner::refine(Registration& reg, RegisteredSet& set, const FibreEstimationConfig& cfg,
                                 const SurfaceFilterConfig& filter, FibreMeasurements& meas,
                                 SampleLocations* where, ShiftRefinementStats& st) {
  const ShiftRefinementConfig& rc = cfg.refinement;
  const int n = set.n;
  const auto un = static_cast<std::size_t>(n);
  if (rc.iterations <= 0 || cfg.model != FibreModel::kCone || !set_is_consistent(set, cfg) ||
      set.sample_shift_px.size() != un) {
    return;
  }
  // The subset: one valid pixel per stride × stride cell, at a hashed position in the cell (a
  // regular grid would alias with a weave's lattice: 3 mm tows are 10 px at 400×200, and every
  // 5th pixel would fall on the same two places across each tow). Stride: at least stride_px,
  // and coarse enough for about target_pixels. Buffers sized for the whole grid once.
  const std::size_t np = static_cast<std::size_t>(set.width) * static_cast<std::size_t>(set.height);
  // The pixels the view filter will keep (on a curved part often a small part of the valid ones).
  const InclinationFilter inclination(set, filter);
  std::size_t eligible = 0;
  for (std::size_t p = 0; p < np; ++p) {
    eligible += set.valid[p] && set.normal[p].squaredNorm() >= 1e-12f &&
                inclination.keeps(inclination.cosine(set.normal[p]));
  }
  const int stride = std::max(rc.stride_px, static_cast<int>(std::ceil(std::sqrt(
                                                static_cast<double>(eligible) / rc.target_pixels))));
  const std::size_t max_pixels = static_cast<std::size_t>((set.width + stride - 1) / stride) *
                                 static_cast<std::size_t>((set.height + stride - 1) / stride);
  // At most `cap` pixels enter the steps (the buffers are sized for that once; a large image
  // whose view filter keeps few pixels has many cells and few usable ones).
  const std::size_t cap = 4 * static_cast<std::size_t>(rc.target_pixels);
  pixels_.reserve(max_pixels);
  term_k_.reserve(cap);
  term_kf_.reserve(cap * un);
  term_g_.reserve(cap * un);
  term_P_.reserve(cap * un * un);
  values_.reserve(cap * un);
  grad_.reserve(cap * un);
  reg.reserve_subset(cap);
  mask_.assign(np, 0);
  for (int v0 = 0; v0 < set.height; v0 += stride) {
    for (int u0 = 0; u0 < set.width; u0 += stride) {
      std::uint32_t hsh = static_cast<std::uint32_t>(u0) * 73856093u ^ static_cast<std::uint32_t>(v0) * 19349663u;
      hsh ^= hsh >> 13;
      hsh *= 0x5bd1e995u;
      hsh ^= hsh >> 15;
      const int u = u0 + static_cast<int>(hsh % static_cast<std::uint32_t>(stride));
      const int v = v0 + static_cast<int>((hsh / static_cast<std::uint32_t>(stride)) % static_cast<std::uint32_t>(stride));
      if (u >= set.width || v >= set.height) continue;
      mask_[static_cast<std::size_t>(v) * static_cast<std::size_t>(set.width) + static_cast<std::size_t>(u)] = 1;
    }
  }
  // Their own fits (per pixel: no averaging over the sparse subset); the well-fitted ones are used.
  estimate_impl(set, cfg, filter, meas, mask_.data(), 0, 0);
  pixels_.clear();
  for (std::size_t p = 0; p < np; ++p) {
    if (mask_[p] && meas.valid[p] && meas.residual[p] <= rc.max_residual) pixels_.push_back(static_cast<std::int32_t>(p));
  }
  if (static_cast<int>(pixels_.size()) < rc.min_pixels) return;
  if (pixels_.size() > cap) {  // evenly thinned
    const std::size_t m = pixels_.size();
    for (std::size_t k = 0; k < cap; ++k) pixels_[k] = pixels_[k * m / cap];
    pixels_.resize(cap);
  }

  const SetGeometry geo(set, cfg);
  const double inv_2s2 = 0.5 / (cfg.cone.lobe_sigma_rad * cfg.cone.lobe_sigma_rad);
  const double kappa = cfg.cone.diffuse_ratio;
  term_k_.resize(pixels_.size());
  term_kf_.resize(pixels_.size() * un);
  term_g_.resize(pixels_.size() * un);
  term_P_.resize(pixels_.size() * un * un);
  std::size_t nt = 0;
  Eigen::Vector3f hv[kMaxImages], lv[kMaxImages];
  for (std::size_t k = 0; k < pixels_.size(); ++k) {
    const auto p = static_cast<std::size_t>(pixels_[k]);
    // Per pixel, once per set (the fitted angles stay fixed; P depends only on the span of the
    // model's derivatives, not on A or the step): y_i = (I_i − black) · kf_i, g_i(ψ̂, θ̂), and
    // P = I − J (JᵀJ)⁻¹ Jᵀ, J = [∂g/∂ψ, ∂g/∂θ, g, 1].
    float* kf = term_kf_.data() + nt * un;
    float* g_fit = term_g_.data() + nt * un;
    float* P = term_P_.data() + nt * un * un;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    Eigen::Vector3d t1, t2;
    tangent_basis(nrm, t1, t2);
    geo.tangent_directions(X, t1, t2, nrm, hv, lv);
    const double psi = meas.angle_rad[p], tilt = meas.tilt_rad[p];
    const double cp = std::cos(psi), sp = std::sin(psi), ct = std::cos(tilt), stl = std::sin(tilt);
    const Eigen::Vector3d f(ct * cp, ct * sp, stl), f_psi(-ct * sp, ct * cp, 0), f_tilt(-stl * cp, -stl * sp, ct);
    Eigen::Matrix<double, Eigen::Dynamic, 4, 0, kMaxImages, 4> J(n, 4);
    for (int i = 0; i < n; ++i) {
      Eigen::Vector3d l;
      const double F = geo.falloff(i, X, cfg.emission_exponent, l);
      kf[i] = static_cast<float>(geo.inv_gain[i] / (F * vignetting(cfg, geo.radius2(i, X))));
      double g0, g_psi, g_tilt;
      cone_g(hv[i], lv[i], f, f_psi, f_tilt, inv_2s2, kappa, g0, g_psi, g_tilt);
      g_fit[i] = static_cast<float>(g0);
      J(i, 0) = g_psi, J(i, 1) = g_tilt, J(i, 2) = g0, J(i, 3) = 1;
    }
    const Eigen::Matrix4d JtJ = J.transpose() * J;
    const Eigen::LDLT<Eigen::Matrix4d> ldlt(JtJ);
    if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * JtJ.trace())) continue;
    const Eigen::Matrix<double, 4, Eigen::Dynamic, 0, 4, kMaxImages> JtInv = ldlt.solve(J.transpose());
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        P[i * n + j] = static_cast<float>((i == j ? 1.0 : 0.0) - J.row(i).dot(JtInv.col(j)));
      }
    }
    term_k_[nt] = static_cast<std::int32_t>(k);
    ++nt;
  }
  if (static_cast<int>(nt) < rc.min_pixels) return;
  // Only the pixels with a term are sampled in the steps (term_k_ increases: compacted in place).
  for (std::size_t q = 0; q < nt; ++q) {
    pixels_[q] = pixels_[static_cast<std::size_t>(term_k_[q])];
    term_k_[q] = static_cast<std::int32_t>(q);
  }
  pixels_.resize(nt);

  // Gauss–Newton on the shifts: the reference's fixed (the gauge), the prior centred on the
  // shifts the set came with (the poses' registration).
  const int ref = n / 2;
  start_.assign(set.sample_shift_px.begin(), set.sample_shift_px.end());
  const double prior = 1.0 / (rc.prior_sigma_px * rc.prior_sigma_px);
  constexpr int kMax = 2 * kMaxImages;
  using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMax, kMax>;
  using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMax, 1>;
  for (int it = 0; it < rc.iterations; ++it) {
    reg.sample_subset(set, pixels_, static_cast<float>(rc.smoothing_sigma_px), values_, grad_);
    Mat H = Mat::Zero(2 * n, 2 * n);
    Vec g = Vec::Zero(2 * n);
    double sum_r2 = 0;
    int used = 0;
    for (std::size_t q = 0; q < nt; ++q) {
      const float* kf = term_kf_.data() + q * un;
      const float* g_fit = term_g_.data() + q * un;
      const float* P = term_P_.data() + q * un * un;
      const std::size_t base = static_cast<std::size_t>(term_k_[q]) * un;
      double y[kMaxImages], r[kMaxImages], Pr[kMaxImages], bu[kMaxImages], bv[kMaxImages];
      bool good = true;
      double sg = 0, sgg = 0, sy = 0, sgy = 0;
      for (int i = 0; i < n; ++i) {
        good = good && grad_[base + static_cast<std::size_t>(i)] != Eigen::Vector2f::Zero();
        y[i] = (values_[base + static_cast<std::size_t>(i)] - cfg.black_level_dn) * kf[i];
        sg += g_fit[i], sgg += g_fit[i] * g_fit[i], sy += y[i], sgy += g_fit[i] * y[i];
      }
      const double mean = sy / n, det = n * sgg - sg * sg;
      if (!good || !(mean > 0) || !(det > 0)) continue;
      // (A, C) at the fitted angles; the residual, normalised by the mean sample.
      const double A = (n * sgy - sg * sy) / det, C = (sy - A * sg) / n;
      const double inv_mean = 1.0 / mean;
      double rr = 0;
      for (int i = 0; i < n; ++i) {
        r[i] = (y[i] - A * g_fit[i] - C) * inv_mean;
        rr += r[i] * r[i];
        const Eigen::Vector2f& gr = grad_[base + static_cast<std::size_t>(i)];
        bu[i] = kf[i] * gr.x() * inv_mean, bv[i] = kf[i] * gr.y() * inv_mean;
      }
      if (!(A > 0) || rr > rc.max_residual * rc.max_residual * n) continue;
      for (int i = 0; i < n; ++i) {
        double s = 0;
        for (int j = 0; j < n; ++j) s += P[i * n + j] * r[j];
        Pr[i] = s;
      }
      for (int i = 0; i < n; ++i) {
        g[2 * i] += bu[i] * Pr[i], g[2 * i + 1] += bv[i] * Pr[i];
        for (int j = i; j < n; ++j) {
          const double pij = P[i * n + j];
          H(2 * i, 2 * j) += pij * bu[i] * bu[j];
          H(2 * i, 2 * j + 1) += pij * bu[i] * bv[j];
          H(2 * i + 1, 2 * j) += pij * bv[i] * bu[j];
          H(2 * i + 1, 2 * j + 1) += pij * bv[i] * bv[j];
        }
      }
      sum_r2 += rr;
      ++used;
    }
    st.pixels = used;
    st.rms_residual = used > 0 ? std::sqrt(sum_r2 / (used * n)) : 0.0;
    if (it == 0) st.rms_residual_start = st.rms_residual;
    if (used < rc.min_pixels) break;
    // The data term in units of the residual variance per sample (the pixel's 4 parameters
    // taken out of its degrees of freedom), so the prior weighs against the evidence.
    H.triangularView<Eigen::StrictlyLower>() = H.transpose().triangularView<Eigen::StrictlyLower>();
    const double inv_var = 1.0 / std::max(1e-12, sum_r2 / (static_cast<double>(used) * std::max(1, n - 4)));
    H *= inv_var;
    g *= inv_var;
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector2f off = set.sample_shift_px[static_cast<std::size_t>(i)] - start_[static_cast<std::size_t>(i)];
      H(2 * i, 2 * i) += prior, H(2 * i + 1, 2 * i + 1) += prior;
      g[2 * i] += prior * off.x(), g[2 * i + 1] += prior * off.y();
    }
    for (int c = 0; c < 2; ++c) {
      H.row(2 * ref + c).setZero();
      H.col(2 * ref + c).setZero();
      H(2 * ref + c, 2 * ref + c) = 1;
      g[2 * ref + c] = 0;
    }
    const Vec d = -H.ldlt().solve(g);
    if (!d.allFinite()) break;
    double max_step = 0;
    for (int i = 0; i < n; ++i) {
      Eigen::Vector2f& s = set.sample_shift_px[static_cast<std::size_t>(i)];
      const Eigen::Vector2f step = d.segment<2>(2 * i).cast<float>();
      max_step = std::max(max_step, static_cast<double>(step.norm()));
      s += step;
      const Eigen::Vector2f off = s - start_[static_cast<std::size_t>(i)];
      const float len = off.norm();
      if (len > rc.max_shift_px) s = start_[static_cast<std::size_t>(i)] + off * static_cast<float>(rc.max_shift_px / len);
    }
    st.max_step_px = max_step;
    st.applied = true;
    ++st.iterations;
    if (max_step < rc.min_step_px) break;
  }
  if (!st.applied) {
    std::copy(start_.begin(), start_.end(), set.sample_shift_px.begin());
    return;
  }
  shifts_.assign(set.sample_shift_px.begin(), set.sample_shift_px.end());
  std::copy(start_.begin(), start_.end(), set.sample_shift_px.begin());
  if (reg.resample_latest(set, shifts_, where) != SetStatus::kOk) st.applied = false;
}

void calibrate_flat_field(const RegisteredSet& set, double black_level_dn,
                          FibreEstimationConfig& cfg) {
  FibreEstimationConfig base = cfg;
  base.kind = FibreEstimatorKind::kMotion;
  base.led_gains.clear();
  base.black_level_dn = black_level_dn;
  base.vignetting_r2 = base.vignetting_r4 = 0;
  check_config(base, set);
  const int n = set.n;
  const std::size_t np = static_cast<std::size_t>(set.width) * set.height;
  const SetGeometry geo(set, base);
  // q = (I − black) / (F · n·l) = ρ G_i V(ρ²), sampled on every 3rd pixel.
  struct Sample {
    float r2, q[kMaxImages];
  };
  std::vector<Sample> samples;
  for (std::size_t p = 0; p < np; p += 3) {
    if (!set.valid[p]) continue;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    Sample s{};
    bool good = true;
    double r2 = 0;
    for (int i = 0; i < n && good; ++i) {
      Eigen::Vector3d l;
      const double F = geo.falloff(i, X, base.emission_exponent, l) * nrm.dot(l);
      good = F > 1e-3;
      s.q[i] = static_cast<float>((set.value(p, i) - black_level_dn) / F);
      r2 += geo.radius2(i, X) / n;
    }
    s.r2 = static_cast<float>(r2);
    if (good) samples.push_back(s);
  }
  if (samples.size() < 1000) throw std::invalid_argument("calibrate_flat_field: too few valid pixels");
  // Per LED, linear least squares q = a_i + b_i ρ² + c_i ρ⁴; then s_i = a_i, v₁ = b_i / a_i and
  // v₂ = c_i / a_i averaged over the LEDs (the lens is the same for all).
  double scale[kMaxImages];
  double v1 = 0, v2 = 0;
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (const Sample& s : samples) {
      const Eigen::Vector3d row(1.0, s.r2, static_cast<double>(s.r2) * s.r2);
      A += row * row.transpose();
      b += row * static_cast<double>(s.q[i]);
    }
    const Eigen::Vector3d x = A.ldlt().solve(b);
    scale[i] = x[0];
    v1 += x[1] / x[0] / n;
    v2 += x[2] / x[0] / n;
  }
  double mean = 0;
  for (int i = 0; i < n; ++i) mean += scale[i] / n;
  cfg.led_gains.assign(cfg.led_positions_camera.size(), 1.0);
  for (int i = 0; i < n; ++i) cfg.led_gains[static_cast<std::size_t>(set.led[i])] = scale[i] / mean;
  cfg.black_level_dn = black_level_dn;
  cfg.vignetting_r2 = v1;
  cfg.vignetting_r4 = v2;
}

ConeModel calibrate_cone_model(std::span<const RegisteredSet* const> coupons,
                               std::span<const double> coupon_psi_rad,
                               const FibreEstimationConfig& cfg) {
  if (coupons.size() != coupon_psi_rad.size() || coupons.empty()) {
    throw std::invalid_argument("calibrate_cone_model: one angle per coupon set");
  }
  // Corrected samples and tangent-frame directions of the central pixels (ρ² < 0.02).
  struct Sample {
    int n = 0;
    double psi = 0;
    float y[kMaxImages];
    Eigen::Vector3f h[kMaxImages], l[kMaxImages];
  };
  std::vector<Sample> samples;
  for (std::size_t c = 0; c < coupons.size(); ++c) {
    const RegisteredSet& set = *coupons[c];
    check_config(cfg, set);
    const SetGeometry geo(set, cfg);
    const int n = set.n;
    const std::size_t np = static_cast<std::size_t>(set.width) * set.height;
    for (std::size_t p = 0; p < np; p += 7) {
      if (!set.valid[p]) continue;
      const Eigen::Vector3d X = set.point[p].cast<double>();
      if (geo.radius2(n / 2, X) > 0.02) continue;
      const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
      Sample s;
      s.n = n;
      s.psi = coupon_psi_rad[c];
      bool good = true;
      for (int i = 0; i < n; ++i) {
        const float v = set.value(p, i);
        good = good && v < cfg.saturation_dn;
        Eigen::Vector3d l;
        const double F = geo.falloff(i, X, cfg.emission_exponent, l) * vignetting(cfg, geo.radius2(i, X));
        s.y[i] = static_cast<float>((v - cfg.black_level_dn) * geo.inv_gain[i] / F);
      }
      if (!good) continue;
      Eigen::Vector3d t1, t2;
      tangent_basis(nrm, t1, t2);
      geo.tangent_directions(X, t1, t2, nrm, s.h, s.l);
      samples.push_back(s);
    }
  }
  if (samples.size() < 100) throw std::invalid_argument("calibrate_cone_model: too few central pixels");
  // Residual of y = A g(σ, κ) + C at the known angle, normalised per pixel by its mean.
  auto cost = [&](double sigma, double kappa) {
    const double k2 = 1.0 / (2 * sigma * sigma);
    double total = 0;
    for (const Sample& s : samples) {
      const double c = std::cos(s.psi), sn = std::sin(s.psi);
      double sg = 0, sgg = 0, sgy = 0, sy = 0, syy = 0;
      for (int i = 0; i < s.n; ++i) {
        const double hf = c * s.h[i].x() + sn * s.h[i].y(), lf = c * s.l[i].x() + sn * s.l[i].y();
        const double g = std::exp(-hf * hf * k2) + kappa * std::sqrt(std::max(0.0, 1 - lf * lf));
        sg += g, sgg += g * g, sgy += g * s.y[i], sy += s.y[i], syy += s.y[i] * s.y[i];
      }
      const double nd = s.n, det = nd * sgg - sg * sg;
      const double A = det > 0 ? (nd * sgy - sg * sy) / det : 0.0, C = (sy - A * sg) / nd;
      total += (syy - A * sgy - C * sy) / (sy * sy / nd + 1e-9);
    }
    return total;
  };
  ConeModel best = cfg.cone;  // keeps max_tilt_rad
  double best_cost = 1e300;
  for (double sigma = 0.05; sigma <= 0.6; sigma += 0.005) {
    for (double kappa = 0; kappa <= 0.6; kappa += 0.025) {
      const double e = cost(sigma, kappa);
      if (e < best_cost) {
        best_cost = e;
        best.lobe_sigma_rad = sigma;
        best.diffuse_ratio = kappa;
      }
    }
  }
  return best;
}

}  // namespace cfrp::mapping
