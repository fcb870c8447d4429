#include "mapping/fibre_estimator.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

#include "mapping/internal/cone_fit.h"

namespace cfrp::mapping {
namespace {

constexpr double kPi = 3.14159265358979323846;

double wrap_axial(double a) {
  a = std::fmod(a, kPi);
  return a < 0 ? a + kPi : a;
}

}  // namespace

double HarmonicFit::angle_rad() const { return wrap_axial(0.5 * std::atan2(-a2s, -a2c)); }

double HarmonicFit::modulation() const {
  return a0 > 0 ? std::hypot(a2c, a2s) / a0 : 0.0;
}

HarmonicSolver HarmonicSolver::for_azimuths(std::span<const float> phi) {
  HarmonicSolver s;
  s.n = static_cast<int>(phi.size());
  if (s.n < 5 || s.n > kMaxImages) return s;
  // Normal equations AᵀA (5×5) with rows [1, cos φ, sin φ, cos 2φ, sin 2φ].
  Eigen::Matrix<double, 5, Eigen::Dynamic, 0, 5, kMaxImages> At(5, s.n);
  for (int i = 0; i < s.n; ++i) {
    const double p = phi[static_cast<std::size_t>(i)];
    At.col(i) << 1.0, std::cos(p), std::sin(p), std::cos(2 * p), std::sin(2 * p);
  }
  const Eigen::Matrix<double, 5, 5> AtA = At * At.transpose();
  const Eigen::LDLT<Eigen::Matrix<double, 5, 5>> ldlt(AtA);
  // Conditioning check: the smallest pivot relative to the largest.
  const auto d = ldlt.vectorD().cwiseAbs();
  if (ldlt.info() != Eigen::Success || !(d.minCoeff() > 1e-6 * d.maxCoeff())) return s;
  const Eigen::Matrix<double, 5, Eigen::Dynamic, 0, 5, kMaxImages> P = ldlt.solve(At);
  for (int r = 0; r < 5; ++r) {
    for (int i = 0; i < s.n; ++i) s.rows[r][i] = static_cast<float>(P(r, i));
  }
  s.ok = true;
  return s;
}

HarmonicFit HarmonicSolver::apply(std::span<const float> I) const {
  HarmonicFit f;
  if (!ok || static_cast<int>(I.size()) != n) return f;
  double a[5] = {0, 0, 0, 0, 0};
  for (int r = 0; r < 5; ++r) {
    for (int i = 0; i < n; ++i) a[r] += static_cast<double>(rows[r][i]) * I[static_cast<std::size_t>(i)];
  }
  f = {a[0], a[1], a[2], a[3], a[4], true};
  return f;
}

HarmonicFit fit_harmonics(std::span<const float> I, std::span<const float> phi) {
  if (I.size() != phi.size()) return {};
  return HarmonicSolver::for_azimuths(phi).apply(I);
}

HarmonicFit static_closed_form(std::span<const float> I, std::span<const float> phi) {
  HarmonicFit f;
  if (I.size() != phi.size() || I.size() < 3) return f;
  double s0 = 0, c2 = 0, s2 = 0;
  for (std::size_t i = 0; i < I.size(); ++i) {
    s0 += I[i];
    c2 += I[i] * std::cos(2.0 * phi[i]);
    s2 += I[i] * std::sin(2.0 * phi[i]);
  }
  const double n = static_cast<double>(I.size());
  // For uniform azimuths a₀ = S₀/N and a₂ = 2 S₂/N.
  f = {s0 / n, 0, 0, 2 * c2 / n, 2 * s2 / n, true};
  return f;
}

double HalfVectorFit::angle_rad() const { return wrap_axial(0.5 * std::atan2(-c[5], -c[4])); }

double HalfVectorFit::modulation() const {
  return mean_i > 0 ? std::hypot(c[4], c[5]) * mean_ht2 / mean_i : 0.0;
}

HalfVectorFit fit_half_vector_model(std::span<const float> I, std::span<const Eigen::Vector2f> h) {
  HalfVectorFit f;
  const std::size_t n = I.size();
  if (n != h.size() || n < 6) return f;
  Eigen::Matrix<double, 6, 6> AtA = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> Atb = Eigen::Matrix<double, 6, 1>::Zero();
  double sum_i = 0, sum_h2 = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double hx = h[i].x(), hy = h[i].y();
    const double h2 = hx * hx + hy * hy;
    Eigen::Matrix<double, 6, 1> row;
    row << 1.0, hx, hy, h2, hx * hx - hy * hy, 2 * hx * hy;
    AtA.selfadjointView<Eigen::Lower>().rankUpdate(row);
    Atb += row * static_cast<double>(I[i]);
    sum_i += I[i];
    sum_h2 += h2;
  }
  AtA.triangularView<Eigen::Upper>() = AtA.transpose();
  // Normalise columns so the conditioning test does not depend on the scale of h.
  Eigen::Matrix<double, 6, 1> scale;
  for (int k = 0; k < 6; ++k) scale[k] = AtA(k, k) > 0 ? 1.0 / std::sqrt(AtA(k, k)) : 0.0;
  const Eigen::Matrix<double, 6, 6> M = scale.asDiagonal() * AtA * scale.asDiagonal();
  const Eigen::LDLT<Eigen::Matrix<double, 6, 6>> ldlt(M);
  const auto d = ldlt.vectorD().cwiseAbs();
  if (ldlt.info() != Eigen::Success || scale.minCoeff() == 0 || !(d.minCoeff() > 1e-9 * d.maxCoeff())) {
    return f;
  }
  const Eigen::Matrix<double, 6, 1> x = scale.asDiagonal() * ldlt.solve(scale.asDiagonal() * Atb);
  for (int k = 0; k < 6; ++k) f.c[k] = x[k];
  f.mean_ht2 = sum_h2 / static_cast<double>(n);
  f.mean_i = sum_i / static_cast<double>(n);
  f.ok = x.allFinite();
  return f;
}

namespace {

struct ConeEval {
  double rss = 0, amplitude = 0, offset = 0, g_min = 0, g_max = 0;
};

// Residual of the best (A > 0, C) for one (ψ, θ); falls back to the constant fit when A ≤ 0.
// f = cos θ (cos ψ, sin ψ, 0) + sin θ (0, 0, 1) in the tangent frame.
ConeEval cone_residual(double psi, double theta, std::span<const float> y,
                       std::span<const Eigen::Vector3f> h, std::span<const Eigen::Vector3f> l,
                       double inv_two_sigma2, double kappa, double sy, double syy) {
  const double ct = std::cos(theta), st = std::sin(theta);
  const double fx = ct * std::cos(psi), fy = ct * std::sin(psi), fz = st;
  const std::size_t n = y.size();
  double sg = 0, sgg = 0, sgy = 0, gmin = 1e300, gmax = -1e300;
  for (std::size_t i = 0; i < n; ++i) {
    const double hf = fx * h[i].x() + fy * h[i].y() + fz * h[i].z();
    const double lf = fx * l[i].x() + fy * l[i].y() + fz * l[i].z();
    const double g = std::exp(-hf * hf * inv_two_sigma2) + kappa * std::sqrt(std::max(0.0, 1.0 - lf * lf));
    sg += g;
    sgg += g * g;
    sgy += g * y[i];
    gmin = std::min(gmin, g);
    gmax = std::max(gmax, g);
  }
  const double nd = static_cast<double>(n);
  const double det = nd * sgg - sg * sg;
  ConeEval e;
  e.g_min = gmin;
  e.g_max = gmax;
  e.amplitude = det > 1e-12 * nd * sgg ? (nd * sgy - sg * sy) / det : 0.0;
  if (!(e.amplitude > 0)) {
    e.amplitude = 0;
    e.offset = sy / nd;
    e.rss = syy - sy * sy / nd;
    return e;
  }
  e.offset = (sy - e.amplitude * sg) / nd;
  e.rss = syy - e.amplitude * sgy - e.offset * sy;
  return e;
}

// One parabolic step on a coordinate x with the residual f0 at x: samples x ± step, moves to
// the vertex (clamped to the bracket and to [lo, hi]) if it lowers the residual.
template <typename Rss>
void parabolic_step(double& x, double& f0, double step, double lo, double hi, Rss&& rss) {
  const double fm = rss(x - step), fp = rss(x + step);
  const double denom = fm - 2 * f0 + fp;
  double shift = denom > 0 ? 0.5 * step * (fm - fp) / denom : (fm < fp ? -step : step);
  shift = std::clamp(shift, -step, step);
  const double xn = std::clamp(x + shift, lo, hi);
  double best_x = x, best = f0;
  if (fm < best && x - step >= lo) best = fm, best_x = x - step;
  if (fp < best && x + step <= hi) best = fp, best_x = x + step;
  if (xn != x) {
    const double fn = rss(xn);
    if (fn < best) best = fn, best_x = xn;
  }
  x = best_x;
  f0 = best;
}

}  // namespace

namespace {

ConeFit fit_cone_model_grid(std::span<const float> y, std::span<const Eigen::Vector3f> h,
                            std::span<const Eigen::Vector3f> l, const ConeModel& model) {
  ConeFit fit;
  const std::size_t n = y.size();
  if (n < 4 || h.size() != n || l.size() != n || !(model.lobe_sigma_rad > 0)) return fit;
  double sy = 0, syy = 0;
  for (float v : y) {
    sy += v;
    syy += static_cast<double>(v) * v;
  }
  const double k2 = 1.0 / (2.0 * model.lobe_sigma_rad * model.lobe_sigma_rad);
  const double kappa = model.diffuse_ratio;
  const double tmax = std::clamp(model.max_tilt_rad, 0.0, 0.5);
  auto eval = [&](double psi, double theta) { return cone_residual(psi, theta, y, h, l, k2, kappa, sy, syy); };
  // Residual with a non-positive amplitude counts as no fit at all.
  auto rss = [&](double psi, double theta) {
    const ConeEval e = eval(psi, theta);
    return e.amplitude > 0 ? e.rss : 1e300;
  };
  // Grid: the cone's width in ψ is ≈ σ / |h_t| ≥ 25° for the sensors of MODELS.md F. With the
  // tilt, a coarse θ grid at every ψ node (the tilt moves the two peaks of the cone towards or
  // away from each other, which the in-plane ψ grid alone can mistake for another ψ).
  constexpr int kGrid = 12;
  constexpr double kStep = kPi / kGrid;
  const int n_theta = tmax > 0 ? 3 : 1;
  double best_psi = 0, best_theta = 0, best = 1e300;
  for (int k = 0; k < kGrid; ++k) {
    for (int j = 0; j < n_theta; ++j) {
      const double theta = n_theta == 1 ? 0.0 : tmax * (j - 1) * 0.5;
      const double r = rss(k * kStep, theta);
      if (r < best) {
        best = r;
        best_psi = k * kStep;
        best_theta = theta;
      }
    }
  }
  if (!(best < 1e300)) return fit;
  if (tmax > 0) {
    // Joint Newton refinement on a 3×3 stencil (ψ and θ are strongly coupled at oblique views,
    // where coordinate-wise steps crawl along the valley): gradient and Hessian by central
    // differences, a step clamped to the stencil, else the best stencil point; brackets shrink.
    double step = 0.5 * kStep, tstep = 0.5 * tmax;
    for (int it = 0; it < 6; ++it) {
      double f[3][3];
      for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) {
          f[a][b] = a == 1 && b == 1 ? best
                                     : rss(best_psi + (a - 1) * step, best_theta + (b - 1) * tstep);
        }
      }
      const double gx = (f[2][1] - f[0][1]) / (2 * step), gy = (f[1][2] - f[1][0]) / (2 * tstep);
      const double hxx = (f[2][1] - 2 * best + f[0][1]) / (step * step);
      const double hyy = (f[1][2] - 2 * best + f[1][0]) / (tstep * tstep);
      const double hxy = (f[2][2] - f[2][0] - f[0][2] + f[0][0]) / (4 * step * tstep);
      double bp = best_psi, bt = best_theta, bf = best;
      for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) {
          const double t = best_theta + (b - 1) * tstep;
          if (f[a][b] < bf && std::abs(t) <= tmax) bf = f[a][b], bp = best_psi + (a - 1) * step, bt = t;
        }
      }
      const double det = hxx * hyy - hxy * hxy;
      if (hxx > 0 && det > 0) {
        const double dx = std::clamp(-(hyy * gx - hxy * gy) / det, -step, step);
        const double dy = std::clamp(-(hxx * gy - hxy * gx) / det, -tstep, tstep);
        const double np = best_psi + dx, nt = std::clamp(best_theta + dy, -tmax, tmax);
        const double fn = rss(np, nt);
        if (fn < bf) bf = fn, bp = np, bt = nt;
      }
      const bool moved_to_edge = bp != best_psi && std::abs(bp - best_psi) >= 0.99 * step;
      best_psi = bp;
      best_theta = bt;
      best = bf;
      if (!moved_to_edge) {
        step *= 0.3;
        tstep *= 0.3;
      }
    }
  } else {
    // Parabolic refinement of ψ alone with shrinking brackets (the residual is smooth in ψ).
    double step = kStep;
    for (int it = 0; it < 4; ++it) {
      parabolic_step(best_psi, best, step, -1e300, 1e300, [&](double p) { return rss(p, 0.0); });
      step *= 0.25;
    }
  }
  const ConeEval e = eval(best_psi, best_theta);
  if (!(e.amplitude > 0)) return fit;
  fit.psi_rad = wrap_axial(best_psi);
  // (ψ + π, −θ) is the same axis: report θ for ψ̂ ∈ [0, π).
  fit.tilt_rad = std::fmod(std::floor(best_psi / kPi), 2.0) == 0 ? best_theta : -best_theta;
  fit.amplitude = e.amplitude;
  fit.offset = e.offset;
  fit.rms_residual = std::sqrt(std::max(0.0, e.rss) / static_cast<double>(n));
  const double mean = sy / static_cast<double>(n);
  fit.modulation = mean > 0 ? e.amplitude * (e.g_max - e.g_min) / mean : 0.0;
  fit.ok = std::isfinite(fit.psi_rad);
  return fit;
}

}  // namespace

ConeFit fit_cone_model(std::span<const float> y, std::span<const Eigen::Vector3f> h,
                       std::span<const Eigen::Vector3f> l, const ConeModel& model) {
  const std::size_t n = y.size();
  if (n < 4 || n > static_cast<std::size_t>(internal::kConeMaxImages) || h.size() != n ||
      l.size() != n || !(model.lobe_sigma_rad > 0)) {
    return {};
  }
  if (model.solver == ConeSolver::kGridSearch) return fit_cone_model_grid(y, h, l, model);
  // One pixel in every lane of the smallest batch (the kernels are written for whole vectors).
  constexpr int kL = 4;
  internal::ConeBatch<kL> b;
  b.n = static_cast<int>(n);
  double sy = 0;
  for (float v : y) sy += v;
  const double mean = sy / static_cast<double>(n);
  if (!(mean > 0)) return fit_cone_model_grid(y, h, l, model);
  for (std::size_t i = 0; i < n; ++i) {
    for (int k = 0; k < kL; ++k) {
      b.y[i][k] = static_cast<float>(y[i] / mean);
      b.hx[i][k] = h[i].x(), b.hy[i][k] = h[i].y(), b.hz[i][k] = h[i].z();
      b.lx[i][k] = l[i].x(), b.ly[i][k] = l[i].y(), b.lz[i][k] = l[i].z();
    }
  }
  const float sigma = static_cast<float>(model.lobe_sigma_rad);
  const float kappa = static_cast<float>(model.diffuse_ratio);
  const float tmax = static_cast<float>(std::clamp(model.max_tilt_rad, 0.0, 0.5));
  const int iterations = std::clamp(model.gauss_newton_iterations, 1, 10);
  if (model.solver == ConeSolver::kGridGaussNewton) {
    internal::fit_cone_batch_grid(b, sigma, kappa, tmax, std::clamp(model.grid_psi_nodes, 6, 48),
                                  iterations);
  } else {
    internal::fit_cone_batch(b, sigma, kappa, tmax, iterations);
  }
  if (!b.ok[0]) return fit_cone_model_grid(y, h, l, model);
  ConeFit fit;
  fit.psi_rad = wrap_axial(std::atan2(b.spsi[0], b.cpsi[0]));
  fit.tilt_rad = b.tilt[0];
  fit.amplitude = b.amp[0] * mean;
  fit.offset = b.off[0] * mean;
  fit.rms_residual = std::sqrt(b.rss[0] / static_cast<double>(n)) * mean;
  fit.modulation = b.amp[0] * (b.gmax[0] - b.gmin[0]);
  fit.ok = std::isfinite(fit.psi_rad);
  return fit;
}

const char* to_string(ConeSolver s) {
  switch (s) {
    case ConeSolver::kGaussNewton: return "gauss-newton";
    case ConeSolver::kGridGaussNewton: return "grid-gauss-newton";
    case ConeSolver::kGridSearch: return "grid";
  }
  return "?";
}

std::optional<ConeSolver> cone_solver_from_string(std::string_view name) {
  for (const ConeSolver s : {ConeSolver::kGaussNewton, ConeSolver::kGridGaussNewton, ConeSolver::kGridSearch}) {
    if (name == to_string(s)) return s;
  }
  return std::nullopt;
}

void tangent_basis(const Eigen::Vector3d& n, Eigen::Vector3d& t1, Eigen::Vector3d& t2) {
  Eigen::Vector3d ref = Eigen::Vector3d::UnitX();
  if (std::abs(n.x()) > 0.99) ref = Eigen::Vector3d::UnitY();
  t1 = (ref - ref.dot(n) * n).normalized();
  t2 = n.cross(t1);
}

double half_vector_azimuth(const Eigen::Vector3d& X, const Eigen::Vector3d& light,
                           const Eigen::Vector3d& camera_centre, const Eigen::Vector3d& t1,
                           const Eigen::Vector3d& t2) {
  const Eigen::Vector3d h = (light - X).normalized() + (camera_centre - X).normalized();
  return std::atan2(h.dot(t2), h.dot(t1));
}

double xy_azimuth_deg(const Eigen::Vector3d& d) {
  double a = std::atan2(d.y(), d.x()) * 180.0 / kPi;
  a = std::fmod(a, 180.0);
  return a < 0 ? a + 180.0 : a;
}

double axial_difference_rad(double a, double b) {
  const double d = wrap_axial(a - b);
  return std::min(d, kPi - d);
}

}  // namespace cfrp::mapping
