#include "thermo/bead_profile.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>

namespace cfrp::thermo {
namespace {

constexpr int kParams = 7;  // r0, r1, D, a, b, σ, D1
using Params = cv::Vec<double, kParams>;

double normal_pdf(double u) { return std::exp(-0.5 * u * u) * (0.5 * M_2_SQRTPI * M_SQRT1_2); }

// The sum of squared residuals, and (when jtj is set) the normal equations JᵀJ and Jᵀr. The
// depth is D + D1 · (n − m) inside the band, m its first guessed centre: blurred, that is
// D · B(n) + D1 · T(n) with B = Φ(ua) − Φ(ub), T = (n − m) · B + σ (φ(ua) − φ(ub)).
double evaluate(const std::vector<float>& h, double n_first, double m, const Params& p,
                cv::Matx<double, kParams, kParams>* jtj, Params* jtr) {
  const double r0 = p[0], r1 = p[1], d = p[2], a = p[3], b = p[4], s = p[5], d1 = p[6];
  if (jtj) {
    *jtj = cv::Matx<double, kParams, kParams>::zeros();
    *jtr = Params::zeros();
  }
  double cost = 0;
  for (std::size_t i = 0; i < h.size(); ++i) {
    const double n = n_first + static_cast<double>(i);
    const double ua = (n - a) / s, ub = (n - b) / s;
    const double band = normal_cdf(ua) - normal_cdf(ub);
    const double pa = normal_pdf(ua), pb = normal_pdf(ub);
    const double xn = n - m;
    const double tilt = xn * band + s * (pa - pb);
    const double r = h[i] - (r0 + r1 * n - d * band - d1 * tilt);
    cost += r * r;
    if (!jtj) continue;
    // ∂B/∂a = −φa/σ, ∂B/∂b = φb/σ, ∂B/∂σ = −(φa ua − φb ub)/σ;
    // ∂T/∂a = φa (m − a)/σ, ∂T/∂b = φb (b − m)/σ, ∂T/∂σ = (n − m) ∂B/∂σ + φa (1 + ua²) − φb (1 + ub²).
    const double db_ds = -(pa * ua - pb * ub) / s;
    const double dt_da = pa * (m - a) / s, dt_db = pb * (b - m) / s;
    const double dt_ds = xn * db_ds + pa * (1 + ua * ua) - pb * (1 + ub * ub);
    const Params j(1.0, n, -band, d * pa / s - d1 * dt_da, -d * pb / s - d1 * dt_db,
                   -d * db_ds - d1 * dt_ds, -tilt);
    for (int x = 0; x < kParams; ++x) {
      (*jtr)[x] += j[x] * r;
      for (int y = x; y < kParams; ++y) (*jtj)(x, y) += j[x] * j[y];
    }
  }
  if (jtj) {
    for (int x = 0; x < kParams; ++x) {
      for (int y = 0; y < x; ++y) (*jtj)(x, y) = (*jtj)(y, x);
    }
  }
  return cost;
}

}  // namespace

BandGuess guess_band(const std::vector<float>& h, double n_first) {
  BandGuess g;
  const int m = static_cast<int>(h.size());
  if (m < 4) return g;
  const double n_last = n_first + m - 1;
  const int q = std::max(2, m / 4);
  double lo = 0, hi = 0;
  for (int i = 0; i < q; ++i) {
    lo += h[static_cast<std::size_t>(i)];
    hi += h[static_cast<std::size_t>(m - 1 - i)];
  }
  lo /= q;
  hi /= q;
  const double n_lo = n_first + 0.5 * (q - 1), n_hi = n_last - 0.5 * (q - 1);
  g.r1 = (hi - lo) / (n_hi - n_lo);
  g.r0 = lo - g.r1 * n_lo;
  for (int i = 0; i < m; ++i) {
    const double n = n_first + i;
    g.depth = std::max(g.depth, g.r0 + g.r1 * n - h[static_cast<std::size_t>(i)]);
  }
  return g;
}

BandFit fit_blurred_band(const std::vector<float>& h, double n_first, double a0, double b0,
                         double sigma0) {
  BandFit out;
  const int m = static_cast<int>(h.size());
  const double n_last = n_first + m - 1;
  if (m < 8 || !(b0 > a0) || !(sigma0 > 0)) return out;
  const BandGuess g = guess_band(h, n_first);
  Params p;
  p[0] = g.r0;
  p[1] = g.r1;
  p[2] = g.depth;
  p[3] = a0;
  p[4] = b0;
  p[5] = sigma0;
  p[6] = 0;
  if (!(p[2] > 0)) return out;
  cv::Matx<double, kParams, kParams> jtj;
  Params jtr;
  const double m_c = 0.5 * (a0 + b0);
  double cost = evaluate(h, n_first, m_c, p, &jtj, &jtr);
  double lambda = 1e-3;
  bool converged = false;
  for (int it = 0; it < 50 && !converged; ++it) {
    cv::Matx<double, kParams, kParams> a = jtj;
    for (int x = 0; x < kParams; ++x) a(x, x) += lambda * std::max(jtj(x, x), 1e-12);
    Params step;
    if (!cv::solve(a, jtr, step, cv::DECOMP_CHOLESKY)) {
      lambda *= 10;
      continue;
    }
    Params next = p + step;
    next[5] = std::max(next[5], 0.05);
    cv::Matx<double, kParams, kParams> next_jtj;
    Params next_jtr;
    const double c = evaluate(h, n_first, m_c, next, &next_jtj, &next_jtr);
    if (c < cost) {
      converged = std::abs(step[3]) < 1e-3 && std::abs(step[4]) < 1e-3 &&
                  std::abs(step[5]) < 1e-3;
      p = next;
      cost = c;
      jtj = next_jtj;
      jtr = next_jtr;
      lambda = std::max(lambda / 3, 1e-9);
    } else {
      lambda *= 4;
      if (lambda > 1e8) break;
    }
  }
  if (!converged) return out;
  out.r0 = p[0];
  out.r1 = p[1];
  out.depth = p[2];
  out.a = p[3];
  out.b = p[4];
  out.sigma = p[5];
  out.depth_slope = p[6];
  out.rms = std::sqrt(cost / m);
  // The depth at the band's edges: D + D1 (a − m) and D + D1 (b − m), both > 0.
  const double edge_depth = out.depth - std::abs(p[6]) * std::max(m_c - out.a, out.b - m_c);
  out.ok = edge_depth > 0 && out.depth > 0 && out.depth >= 4 * out.rms && out.a < out.b &&
           out.a > n_first + 1 && out.b < n_last - 1 && out.sigma >= 0.25 &&
           out.sigma <= 0.5 * (m - 1);
  return out;
}

}  // namespace cfrp::thermo
