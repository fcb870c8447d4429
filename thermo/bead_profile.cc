#include "thermo/bead_profile.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>

namespace cfrp::thermo {
namespace {

constexpr int kParams = 6;  // r0, r1, D, a, b, σ
using Params = cv::Vec<double, kParams>;

double normal_cdf(double u) { return 0.5 * std::erfc(-u * M_SQRT1_2); }
double normal_pdf(double u) { return std::exp(-0.5 * u * u) * (0.5 * M_2_SQRTPI * M_SQRT1_2); }

// The sum of squared residuals, and (when jtj is set) the normal equations JᵀJ and Jᵀr.
double evaluate(const std::vector<float>& h, double n_first, const Params& p,
                cv::Matx<double, kParams, kParams>* jtj, Params* jtr) {
  const double r0 = p[0], r1 = p[1], d = p[2], a = p[3], b = p[4], s = p[5];
  if (jtj) {
    *jtj = cv::Matx<double, kParams, kParams>::zeros();
    *jtr = Params::zeros();
  }
  double cost = 0;
  for (std::size_t i = 0; i < h.size(); ++i) {
    const double n = n_first + static_cast<double>(i);
    const double ua = (n - a) / s, ub = (n - b) / s;
    const double band = normal_cdf(ua) - normal_cdf(ub);
    const double r = h[i] - (r0 + r1 * n - d * band);
    cost += r * r;
    if (!jtj) continue;
    const double pa = normal_pdf(ua), pb = normal_pdf(ub);
    const Params j(1.0, n, -band, d * pa / s, -d * pb / s, d * (pa * ua - pb * ub) / s);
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

BandFit fit_blurred_band(const std::vector<float>& h, double n_first, double a0, double b0,
                         double sigma0) {
  BandFit out;
  const int m = static_cast<int>(h.size());
  const double n_last = n_first + m - 1;
  if (m < 8 || !(b0 > a0) || !(sigma0 > 0)) return out;
  // The guess: the background through the mean of each end's quarter, the depth below it.
  const int q = std::max(2, m / 4);
  double lo = 0, hi = 0;
  for (int i = 0; i < q; ++i) {
    lo += h[static_cast<std::size_t>(i)];
    hi += h[static_cast<std::size_t>(m - 1 - i)];
  }
  lo /= q;
  hi /= q;
  const double n_lo = n_first + 0.5 * (q - 1), n_hi = n_last - 0.5 * (q - 1);
  Params p;
  p[1] = (hi - lo) / (n_hi - n_lo);
  p[0] = lo - p[1] * n_lo;
  double floor_depth = 0;
  for (int i = 0; i < m; ++i) {
    const double n = n_first + i;
    floor_depth = std::max(floor_depth, p[0] + p[1] * n - h[static_cast<std::size_t>(i)]);
  }
  p[2] = floor_depth;
  p[3] = a0;
  p[4] = b0;
  p[5] = sigma0;
  if (!(p[2] > 0)) return out;
  cv::Matx<double, kParams, kParams> jtj;
  Params jtr;
  double cost = evaluate(h, n_first, p, &jtj, &jtr);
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
    const double c = evaluate(h, n_first, next, &next_jtj, &next_jtr);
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
  out.rms = std::sqrt(cost / m);
  out.ok = out.depth > 0 && out.depth >= 4 * out.rms && out.a < out.b &&
           out.a > n_first + 1 && out.b < n_last - 1 && out.sigma >= 0.25 &&
           out.sigma <= 0.5 * (m - 1);
  return out;
}

}  // namespace cfrp::thermo
