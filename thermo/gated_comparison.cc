#include "thermo/gated_comparison.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "thermo/bead_profile.h"

namespace cfrp::thermo {
namespace {

void throw_if_invalid(const GatedComparisonConfig& config) {
  const auto errors = config.validate();
  if (errors.empty()) return;
  std::string msg = "GatedComparisonConfig:";
  for (const auto& e : errors) msg += " " + e + ";";
  throw std::invalid_argument(msg);
}

// Normalised convolution: Gaussian(x · w) / Gaussian(w), w the weights (CV_32FC1 in [0, 1]).
cv::Mat normalised_blur(const cv::Mat& x, const cv::Mat& w, double sigma) {
  cv::Mat xb, wb;
  cv::GaussianBlur(x.mul(w), xb, cv::Size(0, 0), sigma);
  cv::GaussianBlur(w, wb, cv::Size(0, 0), sigma);
  cv::divide(xb, cv::max(wb, 1e-3), xb);
  return xb;
}

constexpr int kStride = 4;  // robust statistics on every fourth row and column (of the small image)

// The values of f (CV_32FC1) on the kStride grid where mask (CV_8UC1) is set.
std::vector<float> strided_values_in(const cv::Mat& f, const cv::Mat& mask) {
  std::vector<float> v;
  v.reserve(static_cast<std::size_t>((f.rows / kStride + 1) * (f.cols / kStride + 1)));
  for (int r = 0; r < f.rows; r += kStride) {
    const uchar* m = mask.ptr<uchar>(r);
    const float* p = f.ptr<float>(r);
    for (int c = 0; c < f.cols; c += kStride) {
      if (m[c]) v.push_back(p[c]);
    }
  }
  return v;
}

// q-quantile (0 … 1) of v (reordered); NaN when empty.
double quantile(std::vector<float>& v, double q) {
  if (v.empty()) return std::nan("");
  const auto k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * (v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

// 1.4826 · the median absolute deviation of v (reordered, overwritten).
double mad_sigma_in_place(std::vector<float>& v) {
  const double m = quantile(v, 0.5);
  for (auto& x : v) x = static_cast<float>(std::abs(x - m));
  return 1.4826 * quantile(v, 0.5);
}


// Least squares d = k0 + k1 · x + k2 · y over the samples with |residual| ≤ 3σ of the previous
// fit; the first cut is around the median of d (k1 = k2 = 0), so a large defect (far from the
// majority) never enters the fit.
void robust_fit(const std::vector<float>& x, const std::vector<float>& y,
                const std::vector<float>& d, double k[3]) {
  k[1] = k[2] = 0;
  std::vector<float> r = d;  // the residuals of the current fit (scratch for the quantiles)
  k[0] = quantile(r, 0.5);
  auto cut_of_residuals = [&] {
    for (std::size_t i = 0; i < x.size(); ++i) {
      r[i] = static_cast<float>(d[i] - k[0] - k[1] * x[i] - k[2] * y[i]);
    }
    return 3.0 * mad_sigma_in_place(r);
  };
  double cut = cut_of_residuals();
  for (int it = 0; it < 3; ++it) {
    // The normal equations of the samples within the cut: Σ a aᵀ (symmetric) and Σ a d.
    double s1 = 0, sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0, sd = 0, sxd = 0, syd = 0;
    int n = 0;
    for (std::size_t i = 0; i < x.size(); ++i) {
      const double xi = x[i], yi = y[i], di = d[i];
      if (std::abs(di - k[0] - k[1] * xi - k[2] * yi) > cut) continue;
      s1 += 1;
      sx += xi;
      sy += yi;
      sxx += xi * xi;
      sxy += xi * yi;
      syy += yi * yi;
      sd += di;
      sxd += xi * di;
      syd += yi * di;
      ++n;
    }
    if (n < 10) return;
    const cv::Matx33d ata(s1, sx, sy, sx, sxx, sxy, sy, sxy, syy);
    const cv::Vec3d atb(sd, sxd, syd);
    cv::Vec3d sol;
    if (!cv::solve(ata, atb, sol, cv::DECOMP_SVD)) return;
    for (int j = 0; j < 3; ++j) k[j] = sol[j];
    cut = cut_of_residuals();
  }
}

struct Gate {
  bool ok = false;
  cv::Mat e;      // CV_32FC1 residual, smoothed (0 outside valid)
  double noise = 0, contrast = 0, k[3] = {0, 0, 0};
};

cv::Mat log_of(const cv::Mat& h) {
  cv::Mat l;
  if (!h.empty()) cv::log(cv::max(h, 1e-6), l);
  return l;
}

// R's bead in a gate: log h_R less its wide neighbourhood (glue reflects less heat: a trough),
// so the contrast does not depend on the phase image's segmentation or polarity. The
// neighbourhood is smooth at σ: computed at a quarter of the size, up-sampled.
cv::Mat bead_trough(const cv::Mat& lr, const cv::Mat& heated, double bead_scale_px) {
  cv::Mat w, lq, wq;
  heated.convertTo(w, CV_32F, 1.0 / 255);
  const cv::Size q(std::max(1, lr.cols / 4), std::max(1, lr.rows / 4));
  cv::resize(lr.mul(w), lq, q, 0, 0, cv::INTER_AREA);  // Σ lr·w and Σ w per quarter pixel
  cv::resize(w, wq, q, 0, 0, cv::INTER_AREA);
  cv::Mat local;
  cv::divide(lq, cv::max(wq, 1e-3), lq);  // their ratio, re-weighted by wq in the blur
  cv::resize(normalised_blur(lq, wq, bead_scale_px / 4), local, lr.size(), 0, 0,
             cv::INTER_LINEAR);
  return lr - local;
}

// The components of `mask` of at least 1/10 of its largest (the bead is a long band: what is
// much smaller is a valley of the noise or of the part's shape).
cv::Mat keep_large_components(const cv::Mat& mask) {
  cv::Mat lab, stats, cent;
  const int n = cv::connectedComponentsWithStats(mask, lab, stats, cent, 8, CV_32S);
  int largest = 0;
  for (int k = 1; k < n; ++k) largest = std::max(largest, stats.at<int>(k, cv::CC_STAT_AREA));
  std::vector<uchar> keep(static_cast<std::size_t>(n), 0);
  for (int k = 1; k < n; ++k) keep[k] = stats.at<int>(k, cv::CC_STAT_AREA) * 10 >= largest ? 255 : 0;
  cv::Mat out(mask.size(), CV_8UC1);
  for (int r = 0; r < mask.rows; ++r) {
    const int* l = lab.ptr<int>(r);
    uchar* o = out.ptr<uchar>(r);
    for (int c = 0; c < mask.cols; ++c) o[c] = keep[static_cast<std::size_t>(l[c])];
  }
  return out;
}

// The unit normal across a band (CV_32FC2): the dominant gradient direction of the smoothed
// indicator (structure tensor, integrated over rho).
cv::Mat across_band(const cv::Mat& band, double rho) {
  cv::Mat b, gx, gy;
  band.convertTo(b, CV_32F, 1.0 / 255);
  cv::GaussianBlur(b, b, cv::Size(0, 0), std::max(1.0, rho / 4));
  cv::Sobel(b, gx, CV_32F, 1, 0);
  cv::Sobel(b, gy, CV_32F, 0, 1);
  cv::Mat jxx = gx.mul(gx), jyy = gy.mul(gy), jxy = gx.mul(gy);
  for (cv::Mat* j : {&jxx, &jyy, &jxy}) cv::GaussianBlur(*j, *j, cv::Size(0, 0), rho);
  cv::Mat n(band.size(), CV_32FC2);
  for (int r = 0; r < band.rows; ++r) {
    const float* a = jxx.ptr<float>(r);
    const float* d = jyy.ptr<float>(r);
    const float* x = jxy.ptr<float>(r);
    cv::Vec2f* o = n.ptr<cv::Vec2f>(r);
    for (int c = 0; c < band.cols; ++c) {
      const double th = 0.5 * std::atan2(2.0 * x[c], a[c] - d[c]);
      o[c] = cv::Vec2f(static_cast<float>(std::cos(th)), static_cast<float>(std::sin(th)));
    }
  }
  return n;
}

// The pixel `step` pixels along the unit vector n from (r, c), rounded; false where it leaves
// an image of `size` (the chords across the bead).
bool chord_pixel(int r, int c, const cv::Vec2f& n, int step, cv::Size size, cv::Point* p) {
  p->x = static_cast<int>(std::lround(c + step * n[0]));
  p->y = static_cast<int>(std::lround(r + step * n[1]));
  return p->x >= 0 && p->y >= 0 && p->x < size.width && p->y < size.height;
}

// Step 4 of bead_from_gates: per pixel near the first outline (z < 0), along its chord across
// it (kr pixels each way at its gate t[gate_of]): the floor (the lowest value) and this side's
// own rim (the highest value on the side that does not pass the floor), and z = (t − ½ (floor +
// rim)) / (rim − floor), < 0 below the half level of its own side. Elsewhere 1.
cv::Mat half_level_per_side(const std::vector<cv::Mat>& t, const cv::Mat& gate_of,
                            const cv::Mat& z, const cv::Mat& heated_small, int kr) {
  const cv::Mat first = keep_large_components((z < 0) & heated_small);
  const cv::Mat nrm = across_band(first, 0.5 * kr);
  cv::Mat near;
  cv::dilate(first, near,
             cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * (kr / 2) + 1, 2 * (kr / 2) + 1)));
  cv::Mat out(z.size(), CV_32FC1, cv::Scalar(1.f));
  for (int r = 0; r < z.rows; ++r) {
    for (int c = 0; c < z.cols; ++c) {
      const int gi = gate_of.at<int>(r, c);
      if (gi < 0 || !near.at<uchar>(r, c)) continue;
      const cv::Mat& ti = t[static_cast<std::size_t>(gi)];
      const cv::Vec2f n = nrm.at<cv::Vec2f>(r, c);
      const float v0 = ti.at<float>(r, c);
      float lo[2] = {v0, v0}, hi[2] = {v0, v0};  // along −n, +n
      for (int side = 0; side < 2; ++side) {
        const int s = side == 0 ? -1 : 1;
        for (int k = 1; k <= kr; ++k) {
          cv::Point q;
          if (!chord_pixel(r, c, n, s * k, z.size(), &q)) break;
          const float v = ti.at<float>(q);
          lo[side] = std::min(lo[side], v);
          hi[side] = std::max(hi[side], v);
        }
      }
      const float floor_v = std::min(lo[0], lo[1]);
      const float rim = hi[lo[0] <= lo[1] ? 1 : 0];
      if (rim - floor_v > 0) out.at<float>(r, c) = (v0 - 0.5f * (floor_v + rim)) / (rim - floor_v);
    }
  }
  return out;
}

// Step 5 of bead_from_gates: per pixel near the outline of z (< 0), along its chord across
// the outline at its gate t[gate_of], the band's edges by a fit of the blurred band
// (fit_blurred_band, from the outline's own crossings of the chord). Where it succeeds, z becomes
// the signed distance to the nearer edge (small px, < 0 inside: bilinear up-sampling puts the
// edge between pixels); elsewhere z is kept.
cv::Mat fitted_band(const std::vector<cv::Mat>& t, const cv::Mat& gate_of, const cv::Mat& z,
                    const cv::Mat& heated_small, int kr) {
  const cv::Mat first = keep_large_components((z < 0) & heated_small);
  const cv::Mat nrm = across_band(first, 0.5 * kr);
  cv::Mat near;
  cv::dilate(first, near, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(7, 7)));
  cv::Mat out = z.clone();
  std::vector<float> samples;
  const int w = z.cols, h = z.rows;
  auto inside = [&](int k, const cv::Vec2f& n, int r, int c) {
    cv::Point q;
    return chord_pixel(r, c, n, k, z.size(), &q) && first.at<uchar>(q) != 0;
  };
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      const int gi = gate_of.at<int>(r, c);
      if (gi < 0 || !near.at<uchar>(r, c)) continue;
      const cv::Mat& ti = t[static_cast<std::size_t>(gi)];
      const cv::Vec2f n = nrm.at<cv::Vec2f>(r, c);
      // The outline's run on the chord nearest to the pixel.
      int k0 = 0;
      while (k0 <= 3 && !inside(k0, n, r, c) && !inside(-k0, n, r, c)) ++k0;
      if (k0 > 3) continue;
      if (!inside(k0, n, r, c)) k0 = -k0;
      int lo = k0, hi = k0;
      while (lo > -kr && inside(lo - 1, n, r, c)) --lo;
      while (hi < kr && inside(hi + 1, n, r, c)) ++hi;
      const double a0 = lo - 0.5, b0 = hi + 0.5;
      const double margin = std::max(6.0, 0.75 * (b0 - a0));
      const int k_first = static_cast<int>(std::ceil(a0 - margin));
      const int k_last = static_cast<int>(std::floor(b0 + margin));
      samples.clear();
      int start = k_first;
      for (int k = k_first; k <= k_last; ++k) {
        const float x = c + k * n[0], y = r + k * n[1];
        const int xi = static_cast<int>(std::floor(x)), yi = static_cast<int>(std::floor(y));
        const bool ok = xi >= 0 && yi >= 0 && xi + 1 < w && yi + 1 < h &&
                        heated_small.at<uchar>(yi, xi) && heated_small.at<uchar>(yi, xi + 1) &&
                        heated_small.at<uchar>(yi + 1, xi) &&
                        heated_small.at<uchar>(yi + 1, xi + 1);
        if (!ok) {  // the chord leaves the heated image: its part on the pixel's side
          if (k < lo) {
            samples.clear();
            start = k + 1;
            continue;
          }
          break;
        }
        const float fx = x - xi, fy = y - yi;
        samples.push_back((1 - fy) * ((1 - fx) * ti.at<float>(yi, xi) + fx * ti.at<float>(yi, xi + 1)) +
                          fy * ((1 - fx) * ti.at<float>(yi + 1, xi) + fx * ti.at<float>(yi + 1, xi + 1)));
      }
      const BandFit f = fit_blurred_band(samples, start, a0, b0, std::max(1.0, 0.25 * (b0 - a0)));
      if (!f.ok) continue;
      out.at<float>(r, c) = static_cast<float>(std::max(f.a, -f.b));
    }
  }
  return out;
}

// Step 6 of bead_from_gates: per gate, the blur σ of the outline's edge in full-size pixels
// (`scale` per small pixel). A step of height D (the valley's depth) blurred by σ has the
// largest slope D / (√(2π) σ); the median over the outline's boundary pixels where the depth is
// established (≥ 8 × the gate's noise); 0 with fewer than 20 of them.
std::vector<double> edge_blur_px(const std::vector<cv::Mat>& t, const std::vector<cv::Mat>& depth,
                                 const std::vector<double>& noise, const cv::Mat& outline,
                                 double scale) {
  std::vector<double> out(t.size(), 0.0);
  cv::Mat inner;
  cv::erode(outline, inner, cv::Mat());
  const cv::Mat edge = outline & ~inner;
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (t[i].empty() || !(noise[i] > 0)) continue;
    cv::Mat gx, gy;
    cv::Sobel(t[i], gx, CV_32F, 1, 0, 3, 1.0 / 8);
    cv::Sobel(t[i], gy, CV_32F, 0, 1, 3, 1.0 / 8);
    std::vector<float> sigma;
    for (int r = 0; r < edge.rows; ++r) {
      const uchar* e = edge.ptr<uchar>(r);
      for (int c = 0; c < edge.cols; ++c) {
        if (!e[c]) continue;
        const float d = depth[i].at<float>(r, c);
        const float g = std::hypot(gx.at<float>(r, c), gy.at<float>(r, c));
        if (d < 8 * noise[i] || !(g > 0)) continue;
        sigma.push_back(static_cast<float>(d / (std::sqrt(2 * CV_PI) * g)));
      }
    }
    if (sigma.size() >= 20) out[i] = quantile(sigma, 0.5) * scale;
  }
  return out;
}

// R's glue bead at the full size from its troughs (reduced), and the unit normal across it.
// The troughs are taken as h relative to its neighbourhood (exp of the log trough): the lateral
// diffusion blurs h, so a blurred edge lies at the half level of h, not of log h.
// 1. Per gate, the valleys: the black top-hat of the trough with a disk of radius r (a valley
//    narrower than the disk, the bead; not a wide low area, the part's body, nor a step). A
//    pixel at the edge of the heated area (h ≈ 0) is out of the plausible range and treated
//    like the background, which is never a valley's side. (Beyond the image the trough is
//    taken as at its border, so that a bead that runs out of the image keeps its rims; a
//    slope down to the border within about 2 × r of it is then taken for half a valley.)
// 2. Per pixel, the earliest gate where the valley's depth (its top-hat's local maximum) is
//    established: ≥ ¼ of its largest over the gates and ≥ 8 × that gate's noise. Each stretch of
//    the bead is outlined when its blur is the smallest (a shallow bead early, a deep one late).
// 3. The bead there: where the top-hat is above half the valley's depth (the edge of a blurred
//    step; where the two rims differ, as the flange's outer part and the body do, the edge on
//    the higher rim's side comes out inside by a part of the difference).
// 4. Per side: along the chord across that outline, below the half level between the floor
//    and this side's own rim (half_level_per_side). The first outline is the union of 3 and 4:
//    each comes out inside in its own cases (3 on the higher rim's side; 4 where the chord
//    takes the other rim for its own).
// 5. The edges by a fit of the blurred band on each pixel's chord (fitted_band), from the first
//    outline's crossings: a half level sits at the edges only where the blur lets the profile
//    reach its floor, and a deep bead seen late (σ a third of its width) came out wide, a
//    shallow one seen early at a low signal-to-noise ratio narrow. Against the simulated cell's
//    true glue (eval thermo --dump, seed 1, 17 views): IoU 0.942 for the union of 3 and 4 in
//    log h, 0.947 in h, 0.961 with the fit; the width per view within −2.8 … +0.5 % (−6.8 …
//    +4.2 % before).
// 6. Per gate, the blur σ of the bead's edge (edge_blur_px).
void bead_from_gates(const std::vector<cv::Mat>& trough, const cv::Mat& heated_small,
                     cv::Size size, double r_small, cv::Mat* bead, cv::Mat* across,
                     std::vector<double>* blur_px) {
  const cv::Size small = heated_small.size();
  const int kr = std::max(1, static_cast<int>(std::lround(r_small)));
  const cv::Mat disk =
      cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * kr + 1, 2 * kr + 1));
  const std::size_t n = trough.size();
  std::vector<cv::Mat> t(n), tophat(n), depth(n);
  std::vector<double> noise(n, 0);
  cv::Mat best = cv::Mat::zeros(small, CV_32FC1);
  for (std::size_t i = 0; i < n; ++i) {
    if (trough[i].empty()) continue;
    std::vector<float> v = strided_values_in(trough[i], heated_small);
    if (v.size() < 100) continue;
    const double lo = quantile(v, 0.005), hi = quantile(v, 0.995);
    const double floor_value = lo - 0.5 * (hi - lo), ceiling = hi + 0.5 * (hi - lo);
    const cv::Mat ok = heated_small & (trough[i] >= floor_value) & (trough[i] <= ceiling);
    t[i] = trough[i].clone();
    t[i].setTo(floor_value, ~ok);
    cv::exp(t[i], t[i]);  // h relative to its neighbourhood: the diffusion blurs h, not log h
    cv::morphologyEx(t[i], tophat[i], cv::MORPH_BLACKHAT, disk, cv::Point(-1, -1), 1,
                     cv::BORDER_REPLICATE);
    tophat[i].setTo(0, ~ok);
    cv::dilate(tophat[i], depth[i], disk);
    cv::Mat hp;
    cv::GaussianBlur(t[i], hp, cv::Size(0, 0), 2.0);
    hp = (t[i] - hp) * (1 / 0.85);  // (this high pass keeps 0.85 of white noise's σ)
    v = strided_values_in(hp, ok);
    noise[i] = v.size() > 100 ? mad_sigma_in_place(v) : 0;
    best = cv::max(best, depth[i]);
  }
  // Per pixel: ½ − top-hat / depth at its gate (< 0 in the bead).
  cv::Mat z(small, CV_32FC1, cv::Scalar(1.f));
  cv::Mat gate_of(small, CV_32SC1, cv::Scalar(-1));
  for (int r = 0; r < small.height; ++r) {
    const uchar* m = heated_small.ptr<uchar>(r);
    const float* b = best.ptr<float>(r);
    float* pz = z.ptr<float>(r);
    for (int c = 0; c < small.width; ++c) {
      if (!m[c]) continue;
      for (std::size_t i = 0; i < n; ++i) {
        if (t[i].empty() || !(noise[i] > 0)) continue;
        const float d = depth[i].at<float>(r, c);
        if (d < 0.25f * b[c] || d < 8 * noise[i]) continue;
        pz[c] = 0.5f - tophat[i].at<float>(r, c) / d;
        gate_of.at<int>(r, c) = static_cast<int>(i);
        break;
      }
    }
  }
  z = cv::min(z, half_level_per_side(t, gate_of, z, heated_small, kr));
  z = fitted_band(t, gate_of, z, heated_small, kr);
  *blur_px = edge_blur_px(t, depth, noise, keep_large_components((z < 0) & heated_small),
                          static_cast<double>(size.width) / std::max(1, small.width));
  cv::Mat zf, heated_full;
  cv::resize(z, zf, size, 0, 0, cv::INTER_LINEAR);
  cv::resize(heated_small, heated_full, size, 0, 0, cv::INTER_NEAREST);
  *bead = keep_large_components((zf < 0) & heated_full);
  *across = across_band(*bead, 0.5 * r_small * size.width / std::max(1, small.width));
}

// The lateral diffusion blurs the heat, not its logarithm: a blurred step's edge lies at the half
// level of h, not of log h. E (of the sign s) as the relative change of h it stands for,
// s · (exp(s · E) − 1): more heat for s = +1, less for s = −1, ≥ 0 where E (of its sign) is.
// A fraction of it is that fraction of the change in h.
cv::Mat relative_change(const cv::Mat& se, double sign) {
  cv::Mat out;
  cv::exp(se * sign, out);
  out = (out - 1.0) * sign;
  return out;
}

// The values of f (CV_32FC1) where mask (CV_8UC1) is set.
std::vector<float> values_in(const cv::Mat& f, const cv::Mat& mask) {
  std::vector<float> v;
  for (int r = 0; r < f.rows; ++r) {
    const uchar* m = mask.ptr<uchar>(r);
    const float* p = f.ptr<float>(r);
    for (int c = 0; c < f.cols; ++c) {
      if (m[c]) v.push_back(p[c]);
    }
  }
  return v;
}

// Per bead pixel of the box, the largest se along its chord across the bead (0 off the bead):
// a defect of the glue in the bead fills the bead's width, so only its extent along the bead
// is measured.
constexpr int kMaxChordPx = 96;  // each way: more than any bead's width

cv::Mat chord_max(const cv::Mat& se, const cv::Mat& bead, const cv::Mat& across) {
  cv::Mat v = cv::Mat::zeros(se.size(), CV_32FC1);
  const int w = se.cols, h = se.rows;
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      if (!bead.at<uchar>(r, c)) continue;
      const cv::Vec2f n = across.at<cv::Vec2f>(r, c);
      float m = se.at<float>(r, c);
      for (int s : {-1, 1}) {
        for (int k = 1; k < kMaxChordPx; ++k) {
          cv::Point q;
          if (!chord_pixel(r, c, n, s * k, se.size(), &q) || !bead.at<uchar>(q)) break;
          m = std::max(m, se.at<float>(q));
        }
      }
      v.at<float>(r, c) = m;
    }
  }
  return v;
}

// The union of the labelled components (CV_32S, 0 = none) that meet `where` (CV_8UC1).
cv::Mat components_meeting(const cv::Mat& labels, const cv::Mat& where) {
  double n = 0;
  cv::minMaxLoc(labels, nullptr, &n);
  std::vector<uchar> hit(static_cast<std::size_t>(n) + 1, 0);
  for (int r = 0; r < labels.rows; ++r) {
    const int* l = labels.ptr<int>(r);
    const uchar* w = where.ptr<uchar>(r);
    for (int c = 0; c < labels.cols; ++c) {
      if (w[c] && l[c] > 0) hit[static_cast<std::size_t>(l[c])] = 255;
    }
  }
  cv::Mat out(labels.size(), CV_8UC1);
  for (int r = 0; r < labels.rows; ++r) {
    const int* l = labels.ptr<int>(r);
    uchar* o = out.ptr<uchar>(r);
    for (int c = 0; c < labels.cols; ++c) o[c] = l[c] > 0 ? hit[static_cast<std::size_t>(l[c])] : 0;
  }
  return out;
}

// The mean of v (the chord maxima) in 1 px bins of a coordinate u along the bead: bin k holds the
// pixels where where(r, c, &u) is true and u rounds to first + k, k < bins; the bins that hold
// any, as (x, y) = (first + k, the mean).
template <typename Where>
void binned_along(const cv::Mat& v, double first, int bins, Where where, std::vector<double>* x,
                  std::vector<double>* y) {
  std::vector<double> sum(static_cast<std::size_t>(std::max(bins, 0)), 0.0);
  std::vector<int> count(sum.size(), 0);
  for (int r = 0; r < v.rows; ++r) {
    for (int c = 0; c < v.cols; ++c) {
      double u = 0;
      if (!where(r, c, &u)) continue;
      const long k = std::lround(u - first);
      if (k < 0 || k >= bins) continue;
      sum[static_cast<std::size_t>(k)] += v.at<float>(r, c);
      ++count[static_cast<std::size_t>(k)];
    }
  }
  x->clear();
  y->clear();
  for (std::size_t k = 0; k < sum.size(); ++k) {
    if (count[k] == 0) continue;
    x->push_back(first + static_cast<double>(k));
    y->push_back(sum[k] / count[k]);
  }
}

// A stretch that runs out of the image: its plateau lies beyond the image's edge, and the half
// of the local maximum (at the edge, below the plateau) puts its end in view too far out (eval
// thermo: seed 2 view 12 part 3, 8 px of a missing stretch in view at a blur of ≈ 10 px, +43 %).
// Along the bead, the chord maxima v there are P · Φ(±(u − u0) / σ) for a blurred end at u0:
// P and u0 by least squares (P in closed form per u0, u0 on a 0.1 px grid), with σ the blur of
// R's bead edge at the sizing gate (`sigma`, full-size px). The stretch's end becomes u0. Kept
// as it was where it does not touch the edge, touches it at both ends, or the fit puts u0
// beyond the samples.
cv::Mat end_at_frame(const cv::Mat& v, const cv::Mat& stretch, const cv::Mat& bead,
                     const cv::Mat& across, const cv::Mat& frame, cv::Point at, double sigma) {
  if (!(sigma > 0) || !bead.at<uchar>(at) || cv::countNonZero(stretch & frame) == 0) {
    return stretch;
  }
  const cv::Vec2f n = across.at<cv::Vec2f>(at);
  const double tx = -n[1], ty = n[0];  // along the bead at the peak
  auto along = [&](int r, int c) { return (c - at.x) * tx + (r - at.y) * ty; };
  // Which way the edge lies along the bead, and the stretch's extent that way.
  double lo = 1e9, hi = -1e9, edge_lo = 1e9, edge_hi = -1e9;
  for (int r = 0; r < stretch.rows; ++r) {
    for (int c = 0; c < stretch.cols; ++c) {
      if (!stretch.at<uchar>(r, c)) continue;
      const double u = along(r, c);
      lo = std::min(lo, u);
      hi = std::max(hi, u);
      if (frame.at<uchar>(r, c)) {
        edge_lo = std::min(edge_lo, u);
        edge_hi = std::max(edge_hi, u);
      }
    }
  }
  const double span = hi - lo;
  const bool to_hi = edge_hi > hi - 0.25 * span, to_lo = edge_lo < lo + 0.25 * span;
  if (to_hi == to_lo) return stretch;  // both ends out of view, or the edge beside it
  const double s = to_hi ? 1.0 : -1.0;
  const double end = to_hi ? lo : hi;  // the end in view, along s
  // The bead it lies on (its component at the peak), its chord maxima in 1 px bins along s · u
  // from 3 σ before the end up to the edge.
  cv::Mat lab;
  cv::connectedComponents(bead, lab, 8, CV_32S);
  const int id = lab.at<int>(at);
  const double first = s * end - 3 * sigma;
  const int bins = static_cast<int>(std::ceil(s * (to_hi ? hi : lo) - first)) + 2;
  if (bins < 4) return stretch;
  std::vector<double> x, y;
  binned_along(v, first, bins,
               [&](int r, int c, double* u) {
                 if (lab.at<int>(r, c) != id) return false;
                 *u = s * along(r, c);
                 return true;
               },
               &x, &y);
  if (x.size() < 4) return stretch;
  double best = std::numeric_limits<double>::infinity(), u0 = 0;
  double yy = 0;
  for (double yi : y) yy += yi * yi;
  for (double e = first; e <= x.back(); e += 0.1) {
    double sy = 0, ss = 0;
    for (std::size_t i = 0; i < x.size(); ++i) {
      const double f = normal_cdf((x[i] - e) / sigma);
      sy += f * y[i];
      ss += f * f;
    }
    if (!(ss > 0)) continue;
    const double p = sy / ss;
    const double cost = yy - p * sy;  // Σ (y − p f)² at the least-squares p
    if (p > 0 && cost < best) {
      best = cost;
      u0 = e;
    }
  }
  if (!(best < std::numeric_limits<double>::infinity()) || u0 <= first || u0 >= x.back()) {
    return stretch;
  }
  // The stretch from u0 to the edge, on its bead, near where it was found.
  cv::Mat near;
  cv::dilate(stretch, near,
             cv::getStructuringElement(cv::MORPH_ELLIPSE,
                                       cv::Size(2 * static_cast<int>(std::ceil(3 * sigma)) + 1,
                                                2 * static_cast<int>(std::ceil(3 * sigma)) + 1)));
  cv::Mat out = cv::Mat::zeros(stretch.size(), CV_8UC1);
  for (int r = 0; r < out.rows; ++r) {
    for (int c = 0; c < out.cols; ++c) {
      if (lab.at<int>(r, c) == id && near.at<uchar>(r, c) && s * along(r, c) >= u0) {
        out.at<uchar>(r, c) = 255;
      }
    }
  }
  return out;
}

// A missing stretch in view (not at the image's edge): its ends by a fit of a blurred box to its chord maxima along the
// bead, P · (Φ((u − u0) / σa) − Φ((u − u1) / σa)), with the blur along the bead σa fitted too
// (the lateral diffusion need not be the same along the bead as across it, where `sigma` was
// measured). A stretch shorter than a few blurs does not reach its plateau, and the half of its
// local maximum then puts its ends too far out. On a straight piece of bead only (the normal
// across it within 15° over the stretch); otherwise, or where the fit fails, the stretch as it is.
cv::Mat refit_stretch_ends(const cv::Mat& v, const cv::Mat& stretch, const cv::Mat& bead,
                           const cv::Mat& across, cv::Point at, double sigma) {
  if (!(sigma > 0) || !bead.at<uchar>(at)) return stretch;
  const cv::Vec2f n = across.at<cv::Vec2f>(at);
  const double tx = -n[1], ty = n[0];
  double lo = 1e9, hi = -1e9, plo = 1e9, phi = -1e9, straight = 0;
  int count = 0;
  for (int r = 0; r < stretch.rows; ++r) {
    for (int c = 0; c < stretch.cols; ++c) {
      if (!stretch.at<uchar>(r, c)) continue;
      const double u = (c - at.x) * tx + (r - at.y) * ty, w = (c - at.x) * n[0] + (r - at.y) * n[1];
      lo = std::min(lo, u);
      hi = std::max(hi, u);
      plo = std::min(plo, w);
      phi = std::max(phi, w);
      straight += std::abs(across.at<cv::Vec2f>(r, c).dot(n));
      ++count;
    }
  }
  if (count == 0 || straight / count < std::cos(15.0 * CV_PI / 180)) return stretch;
  cv::Mat lab;
  cv::connectedComponents(bead, lab, 8, CV_32S);
  const int id = lab.at<int>(at);
  const double reach = 4 * sigma;
  const double first = lo - reach;
  const int bins = static_cast<int>(std::ceil(hi + reach - first)) + 1;
  auto on_piece = [&](int r, int c, double* u) {
    if (lab.at<int>(r, c) != id) return false;
    const double w = (c - at.x) * n[0] + (r - at.y) * n[1];
    if (w < plo - 3 || w > phi + 3) return false;
    *u = (c - at.x) * tx + (r - at.y) * ty;
    return true;
  };
  std::vector<double> x, y;
  binned_along(v, first, bins, on_piece, &x, &y);
  // Both tails must be in the box: the fit needs the signal's fall on each side.
  if (x.size() < 8 || x.front() > lo - 1.5 * sigma || x.back() < hi + 1.5 * sigma) return stretch;
  // Least squares over (u0, u1, σa) on a grid, coarse (1 px, 0.2 σ) then fine (0.25 px, 0.05 σ)
  // about the best; (P, Q) in closed form at each.
  double yy = 0;
  for (double yi : y) yy += yi * yi;
  const double mid = 0.5 * (lo + hi);
  struct Best {
    double cost = std::numeric_limits<double>::infinity(), u0 = 0, u1 = 0, sa = 0;
  } best;
  std::vector<double> f0, f1;
  auto search = [&](double u0_lo, double u0_hi, double u1_lo, double u1_hi, double du,
                    double sa_lo, double sa_hi, double dsa) {
    const int n0 = static_cast<int>(std::floor((u0_hi - u0_lo) / du + 1e-9)) + 1;
    const int n1 = static_cast<int>(std::floor((u1_hi - u1_lo) / du + 1e-9)) + 1;
    const std::size_t nx = x.size();
    for (double sa = sa_lo; sa <= sa_hi + 1e-9; sa += dsa) {
      if (!(sa > 0)) continue;
      // Per end on its grid (end0 + i · du), the blurred step Φ((x − end) / σa) at the samples.
      auto steps = [&](double end0, int ends, std::vector<double>* f) {
        f->assign(static_cast<std::size_t>(ends) * nx, 0.0);
        for (int i = 0; i < ends; ++i) {
          for (std::size_t k = 0; k < nx; ++k) {
            (*f)[static_cast<std::size_t>(i) * nx + k] = normal_cdf((x[k] - (end0 + i * du)) / sa);
          }
        }
      };
      steps(u0_lo, n0, &f0);
      steps(u1_lo, n1, &f1);
      for (int i = 0; i < n0; ++i) {
        const double* a0 = &f0[static_cast<std::size_t>(i) * nx];
        for (int j = 0; j < n1; ++j) {
          const double* a1 = &f1[static_cast<std::size_t>(j) * nx];
          // (P + Q (u − mid)) · box: a plateau that slopes along the stretch (its depth
          // changes along it).
          double sy = 0, ss = 0, syx = 0, ssx = 0, ssxx = 0;
          for (std::size_t k = 0; k < nx; ++k) {
            const double f = a0[k] - a1[k], xm = x[k] - mid, ff = f * f;
            sy += f * y[k];
            ss += ff;
            syx += f * y[k] * xm;
            ssx += ff * xm;
            ssxx += ff * xm * xm;
          }
          const double det = ss * ssxx - ssx * ssx;
          if (!(ss > 0) || !(det > 1e-12 * ss * ssxx)) continue;
          const double P = (sy * ssxx - syx * ssx) / det, Q = (ss * syx - ssx * sy) / det;
          const double cost = yy - (P * sy + Q * syx);
          if (P > 0 && cost < best.cost) best = {cost, u0_lo + i * du, u1_lo + j * du, sa};
        }
      }
    }
  };
  const double span = 2.5 * sigma;
  search(lo - 0.5 - span, lo - 0.5 + span, hi + 0.5 - span, hi + 0.5 + span, 1.0, 0.8 * sigma,
         2.4 * sigma, 0.2 * sigma);
  if (!std::isfinite(best.cost)) return stretch;
  const Best coarse = best;
  search(coarse.u0 - 1, coarse.u0 + 1, coarse.u1 - 1, coarse.u1 + 1, 0.25, coarse.sa - 0.2 * sigma,
         coarse.sa + 0.2 * sigma, 0.05 * sigma);
  const double b0 = best.u0, b1 = best.u1;
  if (b1 - b0 < 2) return stretch;
  cv::Mat out = cv::Mat::zeros(stretch.size(), CV_8UC1);
  for (int r = 0; r < out.rows; ++r) {
    for (int c = 0; c < out.cols; ++c) {
      double u = 0;
      if (on_piece(r, c, &u) && u >= b0 && u <= b1) out.at<uchar>(r, c) = 255;
    }
  }
  return out;
}

// Less glue in the bead (missing, thin, porous): a defect of the bead fills its width, and
// the blur or the pores' layout make a rule across it unreliable; only the extent along the
// bead is measured, on the chord maxima (chord_max), with the half of the local maximum rule:
// its components at the peak and wherever they meet the `detected` region, and the gaps between
// those of the stretch's level closed. A missing stretch (`missing`) then has its ends refitted
// (refit_stretch_ends, with config.fit_missing_ends) where it is in view, or its end in view by
// end_at_frame where it runs out of the image (`frame`: the image's edge in the box, empty of
// pixels for the other kinds). `sized` (the half-maximum region) is kept where less than half
// of it lies on the bead.
cv::Mat size_along_bead(const cv::Mat& se, const cv::Mat& sized, const cv::Mat& bead,
                        const cv::Mat& across, const cv::Mat& ellipse, const cv::Mat& detected,
                        const cv::Mat& frame, double sigma, bool missing,
                        const GatedComparisonConfig& config) {
  const cv::Mat on = sized & bead;
  if (cv::countNonZero(on) * 2 < cv::countNonZero(sized)) return sized;
  const cv::Mat v = chord_max(se, bead, across);
  double v0 = 0;
  cv::Point at;
  cv::minMaxLoc(v, nullptr, &v0, nullptr, &at, on);
  std::vector<float> vals = values_in(v, on);
  const double plateau = vals.empty() ? v0 : quantile(vals, 0.75);
  cv::Mat local, lab;
  cv::dilate(v, local, ellipse);
  cv::connectedComponents(
      (v >= config.size_fraction * local) & (v >= config.local_floor * plateau) & bead, lab, 8,
      CV_32S);
  const int id = lab.at<int>(at);
  if (id <= 0) return sized;
  // Its components at the peak and wherever they meet the detected region (a stretch that the
  // detection saw whole can dip below the rule between pores at the sharper sizing gate).
  const cv::Mat pieces = components_meeting(lab, detected | (lab == id));
  // One stretch is one defect: the bead in a gap up to about the local maximum's radius (a
  // closing with half of it) between its pieces of its own level (their largest chord maximum
  // at least size_fraction × the plateau), where the detection saw it, belongs to it (eval
  // thermo: seed 3 view 9 part 2, a porous stretch in two pieces, −25 → −14 %). A weaker piece
  // is another signal beside the stretch: it is kept as it is, not joined (seed 3 view 15 part 3:
  // joined, +8 → +59 %). The pieces are components of `lab`: their maxima in one pass.
  double n_labels = 0;
  cv::minMaxLoc(lab, nullptr, &n_labels);
  std::vector<float> peak(static_cast<std::size_t>(n_labels) + 1, 0.f);
  for (int r = 0; r < lab.rows; ++r) {
    const int* l = lab.ptr<int>(r);
    const float* pv = v.ptr<float>(r);
    for (int c = 0; c < lab.cols; ++c) {
      float& m = peak[static_cast<std::size_t>(l[c])];
      m = std::max(m, pv[c]);
    }
  }
  cv::Mat level = cv::Mat::zeros(pieces.size(), CV_8UC1);
  for (int r = 0; r < lab.rows; ++r) {
    const int* l = lab.ptr<int>(r);
    const uchar* in = pieces.ptr<uchar>(r);
    uchar* o = level.ptr<uchar>(r);
    for (int c = 0; c < lab.cols; ++c) {
      if (in[c] && (l[c] == id || peak[static_cast<std::size_t>(l[c])] >=
                                      config.size_fraction * plateau)) {
        o[c] = 255;
      }
    }
  }
  const int rc = std::max(2, ellipse.cols / 4);
  cv::Mat closed;
  cv::morphologyEx(level, closed, cv::MORPH_CLOSE,
                   cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * rc + 1, 2 * rc + 1)));
  const cv::Mat stretch = (closed & bead & detected) | pieces;
  if (cv::countNonZero(stretch & frame) > 0) {
    return end_at_frame(v, stretch, bead, across, frame, at, sigma);
  }
  return missing && config.fit_missing_ends ? refit_stretch_ends(v, stretch, bead, across, at, sigma)
                                            : stretch;
}

// Excess glue lies beside R's bead, and the blur spreads it the same way to both sides: what
// spilled onto the bead (where no excess can be) spilled as far outwards. The region is its
// part off the bead (connected to its peak there) less that spill, taken from its outer side
// (the pixels farthest from the bead).
cv::Mat size_beside_bead(const cv::Mat& se, const cv::Mat& sized, const cv::Mat& bead) {
  const cv::Mat outside = sized & ~bead;
  double mx = 0;
  cv::Point at;
  cv::minMaxLoc(se, nullptr, &mx, nullptr, &at, outside);
  cv::Mat lab;
  cv::connectedComponents(outside, lab, 8, CV_32S);
  if (!(mx > 0) || lab.at<int>(at) <= 0) return sized;
  cv::Mat out = lab == lab.at<int>(at);
  const int spill = cv::countNonZero(sized & bead);
  const int keep = cv::countNonZero(out) - spill;
  if (spill > 0 && keep > 0) {
    cv::Mat dist;
    cv::distanceTransform(~bead, dist, cv::DIST_L2, 3);
    std::vector<float> d = values_in(dist, out);
    std::nth_element(d.begin(), d.begin() + (keep - 1), d.end());
    out &= dist <= d[static_cast<std::size_t>(keep - 1)];
  }
  return out;
}

// A's own bead against R's, by fits of the blurred band (fit_blurred_band) on the same chords
// across the bead in A and in R, at one gate (their log h, reduced by ws; `tl`: the box's
// corner at full size). A chord starts at one of R's edge pixels (p, in the box) and runs along
// n out of R's bead; R's bead spans `inside` pixels along −n, A's band is guessed `beyond`
// pixels past R's edge. On a chord, R's band [a_R, b_R] and A's [a_A, b_A] (n's offsets).
struct Chord {
  cv::Point p;
  cv::Vec2f n;
  int inside = 0, beyond = 0, group = 0;
};
struct ChordFit {
  double a_r = 0, b_r = 0, a_a = 0, b_a = 0;
  double depth_ratio = 0;  // A's band's depth over R's
  double r_offset = 0;  // R's fitted edges against its outline: |a_R − a0| + |b_R − b0|
  int group = 0;
};

// Whether a chord's profile dips below the line through its ends' quarters by at least 4 × its
// noise (1.4826 · the MAD of its steps / √2): the test of a fitted band (its depth ≥ 4 × the
// residuals), made before the fit, which under air fails slowly.
bool dips_above_noise(const std::vector<float>& h) {
  const std::size_t m = h.size();
  if (m < 8) return false;
  std::vector<float> steps(m - 1);
  for (std::size_t i = 0; i + 1 < m; ++i) steps[i] = std::abs(h[i + 1] - h[i]);
  const double noise = 1.4826 * quantile(steps, 0.5) * M_SQRT1_2;
  return guess_band(h, 0.0).depth >= 4 * noise;
}

std::vector<ChordFit> fit_chords(const cv::Mat& la, const cv::Mat& lr, const cv::Mat& valid,
                                 int ws, cv::Point tl, const std::vector<Chord>& chords,
                                 double sigma) {
  std::vector<ChordFit> out;
  const double margin = std::max(6.0, 3.0 * sigma);
  std::vector<float> ha, hr;
  // h at full-size pixel coordinates (x, y) from the reduced log h, bilinear; false off `valid`.
  auto sample = [&](double x, double y, float* va, float* vr) {
    const double xs = (x + 0.5) / ws - 0.5, ys = (y + 0.5) / ws - 0.5;
    const int xi = static_cast<int>(std::floor(xs)), yi = static_cast<int>(std::floor(ys));
    if (xi < 0 || yi < 0 || xi + 1 >= la.cols || yi + 1 >= la.rows) return false;
    if (!valid.at<uchar>(yi, xi) || !valid.at<uchar>(yi, xi + 1) || !valid.at<uchar>(yi + 1, xi) ||
        !valid.at<uchar>(yi + 1, xi + 1)) {
      return false;
    }
    const float fx = static_cast<float>(xs - xi), fy = static_cast<float>(ys - yi);
    auto bil = [&](const cv::Mat& m) {
      return (1 - fy) * ((1 - fx) * m.at<float>(yi, xi) + fx * m.at<float>(yi, xi + 1)) +
             fy * ((1 - fx) * m.at<float>(yi + 1, xi) + fx * m.at<float>(yi + 1, xi + 1));
    };
    *va = std::exp(bil(la));
    *vr = std::exp(bil(lr));
    return true;
  };
  // Samples every ws pixels (the reduced images' pixel): offsets and fits in units of ws.
  const double u = ws;
  for (const Chord& ch : chords) {
    const double a0 = -ch.inside + 0.5, b_r0 = 0.5, b_a0 = ch.beyond + 0.5;
    const int k_first = static_cast<int>(std::floor((a0 - margin) / u));
    const int k_last = static_cast<int>(std::ceil((std::max(b_r0, b_a0) + margin) / u));
    ha.clear();
    hr.clear();
    int start = k_first;
    for (int k = k_first; k <= k_last; ++k) {
      const double x = tl.x + ch.p.x + k * u * ch.n[0], y = tl.y + ch.p.y + k * u * ch.n[1];
      float va = 0, vr = 0;
      if (!sample(x, y, &va, &vr)) {
        if (k * u < a0) {  // off the part before the band: its part on the bead's side
          ha.clear();
          hr.clear();
          start = k + 1;
          continue;
        }
        break;
      }
      ha.push_back(va);
      hr.push_back(vr);
    }
    const double s0 = std::max(1.0, sigma) / u;
    const BandFit fr = fit_blurred_band(hr, start, a0 / u, b_r0 / u, s0);
    if (!fr.ok || !dips_above_noise(ha)) continue;
    const BandFit fa = fit_blurred_band(ha, start, a0 / u, b_a0 / u, s0);
    if (!fa.ok) continue;
    out.push_back({fr.a * u, fr.b * u, fa.a * u, fa.b * u, fa.depth / fr.depth,
                   std::abs(fr.a * u - a0) + std::abs(fr.b * u - b_r0), ch.group});
  }
  return out;
}

// At most `most` of the chords, evenly spread (neighbouring chords are nearly the same).
std::vector<Chord> spread(const std::vector<Chord>& all, std::size_t most = 24) {
  const std::size_t stride = std::max<std::size_t>(1, (all.size() + most - 1) / most);
  std::vector<Chord> out;
  for (std::size_t i = 0; i < all.size(); i += stride) out.push_back(all[i]);
  return out;
}

// The chord fits at the gate where R's fitted bands agree best with R's outline (the median of
// r_offset), of `last` and the gate before it, where at least half of the chords were fitted (in
// eval thermo, seeds 1–3, the best of all gates up to `last` was always one of these two).
std::vector<ChordFit> fit_chords_best_gate(const std::vector<cv::Mat>& la,
                                           const std::vector<cv::Mat>& lr, const cv::Mat& valid,
                                           int ws, cv::Point tl, const std::vector<Chord>& chords,
                                           const std::vector<double>& blur_px, int last) {
  std::vector<ChordFit> best;
  double best_offset = 0;
  for (int gi = std::max(0, last - 1); gi <= last; ++gi) {
    const auto i = static_cast<std::size_t>(gi);
    if (la[i].empty() || lr[i].empty() || i >= blur_px.size() || !(blur_px[i] > 0)) continue;
    std::vector<ChordFit> f = fit_chords(la[i], lr[i], valid, ws, tl, chords, blur_px[i]);
    if (f.size() < 5 || 2 * f.size() < chords.size()) continue;
    std::vector<float> off;
    for (const ChordFit& c : f) off.push_back(static_cast<float>(c.r_offset));
    const double o = quantile(off, 0.5);
    if (best.empty() || o < best_offset) {
      best = std::move(f);
      best_offset = o;
    }
  }
  return best;
}

// R's edge pixels (in `bead`, a 4-neighbour off it) that `where` holds, as chords out of the bead:
// n (across) turned to leave the bead, `inside` the bead's pixels along −n.
std::vector<Chord> chords_out_of(const cv::Mat& where, const cv::Mat& bead, const cv::Mat& across) {
  std::vector<Chord> out;
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      if (!where.at<uchar>(r, c) || !bead.at<uchar>(r, c)) continue;
      cv::Vec2f n = across.at<cv::Vec2f>(r, c);
      cv::Point q;
      auto off_bead = [&](int k) {
        return chord_pixel(r, c, n, k, bead.size(), &q) && !bead.at<uchar>(q);
      };
      if (!off_bead(1)) {
        n = -n;
        if (!off_bead(1)) continue;
      }
      Chord ch{{c, r}, n, 0, 0, 0};
      while (ch.inside < kMaxChordPx && chord_pixel(r, c, n, -(ch.inside + 1), bead.size(), &q) &&
             bead.at<uchar>(q)) {
        ++ch.inside;
      }
      if (ch.inside >= 4) out.push_back(ch);
    }
  }
  return out;
}

// The distance from R's edge, signed (< 0 on the bead) and smoothed (σ 2 px): R's outline is
// ragged by a pixel or two, and the nearest point of a ragged edge is on its spikes. With, per
// pixel, the label of its nearest edge pixel (lab_out's label of a bead pixel; on the bead,
// through the nearest pixel off it) and, per label, that pixel.
struct EdgeDistance {
  cv::Mat sd;                   // CV_32FC1
  cv::Mat edge;                 // CV_32SC1: the label of the nearest edge pixel
  std::vector<cv::Point> at;    // per label
};

EdgeDistance edge_distance(const cv::Mat& bead) {
  EdgeDistance e;
  cv::Mat dist_out, lab_out, dist_in, lab_in;
  cv::distanceTransform(~bead, dist_out, lab_out, cv::DIST_L2, 5, cv::DIST_LABEL_PIXEL);
  cv::distanceTransform(bead, dist_in, lab_in, cv::DIST_L2, 5, cv::DIST_LABEL_PIXEL);
  const std::size_t n = static_cast<std::size_t>(bead.total()) + 2;
  std::vector<int> edge_of(n, 0);  // lab_in → lab_out
  e.at.assign(n, cv::Point(-1, -1));
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      if (bead.at<uchar>(r, c)) {
        e.at[static_cast<std::size_t>(lab_out.at<int>(r, c))] = {c, r};
      } else {
        edge_of[static_cast<std::size_t>(lab_in.at<int>(r, c))] = lab_out.at<int>(r, c);
      }
    }
  }
  e.sd.create(bead.size(), CV_32FC1);
  e.edge.create(bead.size(), CV_32SC1);
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      const bool on = bead.at<uchar>(r, c) != 0;
      e.sd.at<float>(r, c) = on ? -(dist_in.at<float>(r, c) - 0.5f) : dist_out.at<float>(r, c) - 0.5f;
      e.edge.at<int>(r, c) = on ? edge_of[static_cast<std::size_t>(lab_in.at<int>(r, c))]
                                : lab_out.at<int>(r, c);
    }
  }
  cv::GaussianBlur(e.sd, e.sd, cv::Size(0, 0), 2.0);
  return e;
}

// Excess glue. The bead's width changes about its path, the same for every part: A's bead
// begins the strip as far beyond R's edge as A's edge on the bead's other side lies beyond R's
// there. On a chord from R's bead towards the strip, A's band is its bead and the strip, so the
// strip is (b_R + a_R − a_A, b_A]; the medians over the chords of the strip's middle (where it is
// at least 3/5 of its usual width in `strip`, the region by size_beside_bead) give both edges
// relative to R's edge: inner = a_R − a_A, outer = b_A − b_R (full-size px). The strip is then
// the pixels at a distance from R's edge in (inner, outer] whose nearest edge pixel is the
// nearest of some pixel of `strip` (its extent along the bead). Empty where the fits fail.
cv::Mat excess_by_bands(const std::vector<cv::Mat>& la, const std::vector<cv::Mat>& lr,
                        const cv::Mat& valid, int ws, cv::Point tl, const cv::Mat& bead,
                        const cv::Mat& across, const cv::Mat& strip,
                        const std::vector<double>& blur_px, int last) {
  cv::Mat near_strip;
  cv::dilate(strip, near_strip, cv::Mat());
  std::vector<Chord> all = chords_out_of(near_strip, bead, across), chords;
  std::vector<float> widths;
  for (Chord& ch : all) {
    cv::Point q;
    while (ch.beyond < kMaxChordPx &&
           chord_pixel(ch.p.y, ch.p.x, ch.n, ch.beyond + 1, strip.size(), &q) && strip.at<uchar>(q)) {
      ++ch.beyond;
    }
    if (ch.beyond > 0) widths.push_back(static_cast<float>(ch.beyond));
  }
  if (widths.size() < 8) return {};
  const double usual = quantile(widths, 0.9);
  for (const Chord& ch : all) {
    if (ch.beyond >= 0.6 * usual) chords.push_back(ch);
  }
  chords = spread(chords);
  const std::vector<ChordFit> f = fit_chords_best_gate(la, lr, valid, ws, tl, chords, blur_px, last);
  std::vector<float> inner, outer;
  for (const ChordFit& c : f) {
    if (!(c.b_a > c.b_r)) continue;
    inner.push_back(static_cast<float>(c.a_r - c.a_a));
    outer.push_back(static_cast<float>(c.b_a - c.b_r));
  }
  if (inner.size() < 5) return {};
  const double in = quantile(inner, 0.5), out_edge = quantile(outer, 0.5);
  if (!(out_edge > in)) return {};
  const EdgeDistance e = edge_distance(bead);
  std::vector<char> beside(e.at.size(), 0);
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      if (strip.at<uchar>(r, c) && !bead.at<uchar>(r, c)) {
        beside[static_cast<std::size_t>(e.edge.at<int>(r, c))] = 1;
      }
    }
  }
  cv::Mat out = cv::Mat::zeros(strip.size(), CV_8UC1);
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      const double d = e.sd.at<float>(r, c);
      if (d > in && d <= out_edge && beside[static_cast<std::size_t>(e.edge.at<int>(r, c))]) {
        out.at<uchar>(r, c) = 255;
      }
    }
  }
  return out;
}

// A shows a band where the depth of its band is at least this fraction of R's: thin glue (Γ 0.6
// against 0.25 for glue and 0.98 for air in the simulated cell) gives about (0.98 − 0.6) /
// (0.98 − 0.25) ≈ 0.5 (eval thermo, seeds 1–3: medians 0.39–0.67), air under a missing stretch
// none (0–0.22, from the blur at its ends).
constexpr double kMinBandDepth = 0.3;

// Less glue in the bead: the stretch fills A's bead, not R's. Where A still shows a band (thin or
// porous glue: the median over the stretch's chords of A's band's depth over R's, 0 where not
// fitted, is at least kMinBandDepth; under a missing stretch there is air and R's width stays),
// on each side of the bead (a connected run of R's edge pixels beside the stretch) A's edge lies
// the median of b_A − b_R beyond R's (full-size px, < 0 inside, over the chords whose band is
// that deep); the stretch is widened to it, or narrowed. A side with fewer than half of its
// chords fitted is kept as it was. The kind (missing or weak, from E's peak) does not enter:
// thin glue over a shallow bead reaches the missing kind's contrast.
cv::Mat weak_by_bands(const std::vector<cv::Mat>& la, const std::vector<cv::Mat>& lr,
                      const cv::Mat& valid, int ws, cv::Point tl, const cv::Mat& bead,
                      const cv::Mat& across, const cv::Mat& stretch,
                      const std::vector<double>& blur_px, int last) {
  cv::Mat off;
  cv::dilate(~bead, off, cv::getStructuringElement(cv::MORPH_CROSS, cv::Size(3, 3)));
  const cv::Mat edge = stretch & bead & off;
  cv::Mat sides;
  const int n_sides = cv::connectedComponents(edge, sides, 8, CV_32S) - 1;
  if (n_sides < 1) return stretch;
  std::vector<Chord> chords = spread(chords_out_of(edge, bead, across));
  for (Chord& ch : chords) ch.group = sides.at<int>(ch.p);
  // Whether A shows a band in the stretch: the median over its chords (0 where not fitted) of
  // A's band's depth over R's; first on 9 of them at the sizing gate (under air the fits fail,
  // slowly), then on all at the chosen gate.
  auto shows_band = [&](const std::vector<ChordFit>& fits, std::size_t n) {
    std::vector<float> ratio(n, 0.f);
    for (std::size_t i = 0; i < fits.size() && i < n; ++i) {
      ratio[i] = static_cast<float>(fits[i].depth_ratio);
    }
    return n > 0 && quantile(ratio, 0.5) >= kMinBandDepth;
  };
  {
    const auto gi = static_cast<std::size_t>(last);
    const std::vector<Chord> few = spread(chords, 9);
    if (gi >= blur_px.size() || la[gi].empty() || lr[gi].empty() ||
        !shows_band(fit_chords(la[gi], lr[gi], valid, ws, tl, few, blur_px[gi]), few.size())) {
      return stretch;
    }
  }
  const std::vector<ChordFit> f = fit_chords_best_gate(la, lr, valid, ws, tl, chords, blur_px, last);
  if (!shows_band(f, chords.size())) return stretch;
  std::vector<std::vector<float>> shift(static_cast<std::size_t>(n_sides) + 1);
  std::vector<int> tried(static_cast<std::size_t>(n_sides) + 1, 0);
  for (const Chord& ch : chords) ++tried[static_cast<std::size_t>(ch.group)];
  for (const ChordFit& c : f) {
    if (c.depth_ratio >= kMinBandDepth) {
      shift[static_cast<std::size_t>(c.group)].push_back(static_cast<float>(c.b_a - c.b_r));
    }
  }
  std::vector<double> by_side(static_cast<std::size_t>(n_sides) + 1, 0.0);
  std::vector<char> ok(static_cast<std::size_t>(n_sides) + 1, 0);
  bool any = false;
  for (int k = 1; k <= n_sides; ++k) {
    auto& v = shift[static_cast<std::size_t>(k)];
    if (v.size() < 5 || 2 * v.size() < static_cast<std::size_t>(tried[static_cast<std::size_t>(k)])) continue;
    by_side[static_cast<std::size_t>(k)] = quantile(v, 0.5);
    ok[static_cast<std::size_t>(k)] = 1;
    any = true;
  }
  if (!any) return stretch;
  const EdgeDistance e = edge_distance(bead);
  cv::Mat out = stretch.clone();
  for (int r = 0; r < bead.rows; ++r) {
    for (int c = 0; c < bead.cols; ++c) {
      const cv::Point p0 = e.at[static_cast<std::size_t>(e.edge.at<int>(r, c))];
      if (p0.x < 0) continue;
      const int k = sides.at<int>(p0);
      if (k <= 0 || !ok[static_cast<std::size_t>(k)]) continue;
      const double d = e.sd.at<float>(r, c), s = by_side[static_cast<std::size_t>(k)];
      if (bead.at<uchar>(r, c)) {
        if (s < 0 && d > s && stretch.at<uchar>(r, c)) out.at<uchar>(r, c) = 0;
      } else if (d <= s) {
        out.at<uchar>(r, c) = 255;
      }
    }
  }
  return out;
}

// The smoothing of E inside the valid pixels (a normalised convolution; the weights are the
// same for every gate): E_s = G_σ ⊛ (E · w) · inv_wb, inv_wb = 1 / max(G_σ ⊛ w, 10⁻³) on the
// valid pixels, 0 elsewhere.
struct Smoothing {
  double sigma = 0;  // 0: none (inv_wb: the valid pixels as 1 / 0)
  cv::Mat inv_wb;    // CV_32FC1
};

Smoothing make_smoothing(const cv::Mat& valid, double sigma) {
  Smoothing s;
  s.sigma = sigma;
  valid.convertTo(s.inv_wb, CV_32F, 1.0 / 255);
  if (sigma > 0) {
    cv::Mat wb;
    cv::GaussianBlur(s.inv_wb, wb, cv::Size(0, 0), sigma);
    cv::divide(1.0, cv::max(wb, 1e-3), wb);
    s.inv_wb = wb.mul(s.inv_wb);
  }
  return s;
}

// lr, lr_dt, hp: R's log h at the gate, its derivative over log t and its bead trough; la: A's
// log h. One pass for the fit's samples, one for E (0 outside valid), the blur, one for the
// normalisation.
Gate analyse_gate(const cv::Mat& la, const cv::Mat& lr, const cv::Mat& lr_dt, const cv::Mat& hp,
                  const cv::Mat& valid, const Smoothing& smoothing) {
  Gate g;
  if (la.empty() || lr.empty() || lr_dt.empty()) return g;
  std::vector<float> xs, ys, ds, hps;
  const std::size_t expected =
      static_cast<std::size_t>((la.rows / kStride + 1) * (la.cols / kStride + 1));
  for (auto* v : {&xs, &ys, &ds, &hps}) v->reserve(expected);
  for (int r = 0; r < la.rows; r += kStride) {
    const uchar* v = valid.ptr<uchar>(r);
    const float* ph = hp.ptr<float>(r);
    const float* pr = lr.ptr<float>(r);
    const float* pt = lr_dt.ptr<float>(r);
    const float* pa = la.ptr<float>(r);
    for (int c = 0; c < la.cols; c += kStride) {
      if (!v[c]) continue;
      xs.push_back(pr[c]);
      ys.push_back(pt[c]);
      ds.push_back(pa[c] - pr[c]);
      hps.push_back(ph[c]);
    }
  }
  if (xs.size() < 100) return g;
  robust_fit(xs, ys, ds, g.k);
  cv::Mat e(la.size(), CV_32FC1);
  const float k0 = static_cast<float>(g.k[0]), k1 = static_cast<float>(g.k[1]),
              k2 = static_cast<float>(g.k[2]);
  for (int r = 0; r < la.rows; ++r) {
    const uchar* v = valid.ptr<uchar>(r);
    const float* pr = lr.ptr<float>(r);
    const float* pt = lr_dt.ptr<float>(r);
    const float* pa = la.ptr<float>(r);
    float* pe = e.ptr<float>(r);
    for (int c = 0; c < la.cols; ++c) {
      pe[c] = v[c] ? (pa[c] - pr[c]) - k0 - k1 * pr[c] - k2 * pt[c] : 0.f;
    }
  }
  if (smoothing.sigma > 0) {
    cv::GaussianBlur(e, e, cv::Size(0, 0), smoothing.sigma);
    cv::multiply(e, smoothing.inv_wb, e);
  }
  std::vector<float> es = strided_values_in(e, valid);
  g.noise = mad_sigma_in_place(es);
  g.contrast = quantile(hps, 0.5) - quantile(hps, 0.02);
  g.e = e;
  g.ok = g.noise > 0;
  return g;
}

}  // namespace

std::vector<std::string> GateSpec::validate() const {
  std::vector<std::string> e;
  if (!(first_s > 0)) e.push_back("first_s must be > 0");
  if (!(ratio > 1)) e.push_back("ratio must be > 1");
  if (count < 1 || count > 64) e.push_back("count must be in [1, 64]");
  return e;
}

std::vector<TimeGate> GateSpec::gates(double dt_s) const {
  return log_spaced_gates(first_s, ratio, count, dt_s);
}

std::vector<double> GateSpec::mean_times_s(double dt_s) const {
  return thermo::mean_times_s(gates(dt_s), dt_s);
}

const char* to_string(ComparisonMethod m) {
  return m == ComparisonMethod::kGated ? "gated" : "phase";
}

std::vector<std::string> GatedComparisonConfig::validate() const {
  std::vector<std::string> e;
  if (!(smoothing_px >= 0)) e.push_back("smoothing_px must be ≥ 0");
  if (!(detect_snr > 0)) e.push_back("detect_snr must be > 0");
  if (!(detect_contrast >= 0)) e.push_back("detect_contrast must be ≥ 0");
  if (!(size_onset > 0 && size_onset <= 1)) e.push_back("size_onset must be in (0, 1]");
  if (!(size_fraction > 0 && size_fraction <= 1)) e.push_back("size_fraction must be in (0, 1]");
  if (min_region_px < 1) e.push_back("min_region_px must be ≥ 1");
  if (local_px < 0) e.push_back("local_px must be ≥ 0");
  if (!(bead_scale_px > 0)) e.push_back("bead_scale_px must be > 0");
  if (!(missing_contrast > 0)) e.push_back("missing_contrast must be > 0");
  if (!(local_floor >= 0 && local_floor <= 1)) e.push_back("local_floor must be in [0, 1]");
  if (work_scale != 1 && work_scale != 2 && work_scale != 4) {
    e.push_back("work_scale must be 1, 2 or 4");
  }
  return e;
}

GatedReference prepare_gated_reference(const std::vector<cv::Mat>& gates_r,
                                      const std::vector<double>& gate_times,
                                      const GatedComparisonConfig& config) {
  throw_if_invalid(config);
  if (gates_r.empty() || gate_times.size() != gates_r.size()) {
    throw std::invalid_argument(
        "prepare_gated_reference: R and the gate times need the same number (≥ 1) of gates");
  }
  for (double t : gate_times) {
    if (!(t > 0)) throw std::invalid_argument("prepare_gated_reference: gate times must be > 0");
  }
  GatedReference ref;
  for (const cv::Mat& m : gates_r) {
    if (m.empty()) continue;
    if (m.type() != CV_32FC1 || (!ref.size.empty() && m.size() != ref.size)) {
      throw std::invalid_argument("prepare_gated_reference: gate images must be CV_32FC1 of one size");
    }
    ref.size = m.size();
  }
  ref.work_scale = config.work_scale;
  ref.times = gate_times;
  const std::size_t n = gates_r.size();
  ref.log_h.resize(n);
  ref.log_h_dt.resize(n);
  ref.trough.resize(n);
  if (ref.size.empty()) return ref;
  const int ws = config.work_scale;
  const cv::Size small(std::max(1, ref.size.width / ws), std::max(1, ref.size.height / ws));
  cv::Mat heated_small;
  for (std::size_t i = 0; i < n; ++i) {
    if (gates_r[i].empty()) continue;
    cv::Mat hr = gates_r[i];
    if (ws > 1) cv::resize(gates_r[i], hr, small, 0, 0, cv::INTER_AREA);
    if (ref.heated.empty()) {
      // (A small pixel is heated where all its full-size pixels are: an average with the
      // background is not a measurement.)
      ref.heated = gates_r[i] > 0;
      if (ws == 1) {
        heated_small = ref.heated;
      } else {
        cv::resize(ref.heated, heated_small, small, 0, 0, cv::INTER_AREA);
        heated_small = heated_small >= 255;
      }
    }
    ref.log_h[i] = log_of(hr);
  }
  // d log h_R / d log t between the neighbouring gates (a skin thicker by a factor s looks
  // like R at the times t / s²: the part's skin scale is this derivative's coefficient).
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t lo = i > 0 && !ref.log_h[i - 1].empty() ? i - 1 : i;
    const std::size_t hi = i + 1 < n && !ref.log_h[i + 1].empty() ? i + 1 : i;
    if (lo == hi || ref.log_h[i].empty()) continue;
    const double span = std::log(gate_times[hi] / gate_times[lo]);
    ref.log_h_dt[i] = (ref.log_h[hi] - ref.log_h[lo]) * (1.0 / span);
    ref.trough[i] = bead_trough(ref.log_h[i], heated_small, config.bead_scale_px / ws);
  }
  bead_from_gates(ref.trough, heated_small, ref.size, config.bead_scale_px / ws, &ref.bead,
                  &ref.across, &ref.blur_px);
  return ref;
}

Comparison compare_gated(const std::vector<cv::Mat>& gates_a, const std::vector<cv::Mat>& gates_r,
                         const std::vector<double>& gate_times, const cv::Mat& foreground,
                         const cv::Mat& glue_a, const cv::Mat& glue_r,
                         const GatedComparisonConfig& config, GatedDiagnostics* diagnostics) {
  return compare_gated(gates_a, prepare_gated_reference(gates_r, gate_times, config), foreground,
                       glue_a, glue_r, config, diagnostics);
}

Comparison compare_gated(const std::vector<cv::Mat>& gates_a, const GatedReference& ref,
                         const cv::Mat& foreground, const cv::Mat& glue_a, const cv::Mat& glue_r,
                         const GatedComparisonConfig& config, GatedDiagnostics* diagnostics) {
  throw_if_invalid(config);
  if (gates_a.size() != ref.log_h.size() || gates_a.empty()) {
    throw std::invalid_argument("compare_gated: A and R need the same number (≥ 1) of gates");
  }
  if (ref.work_scale != config.work_scale) {
    throw std::invalid_argument("compare_gated: the reference was prepared at another work_scale");
  }
  const cv::Size size = foreground.size();
  auto check = [&](const cv::Mat& m, int type, const char* what) {
    if (!m.empty() && (m.type() != type || m.size() != size)) {
      throw std::invalid_argument(std::string("compare_gated: ") + what +
                                  " does not match the foreground");
    }
  };
  if (foreground.type() != CV_8UC1) throw std::invalid_argument("compare_gated: foreground");
  check(glue_a, CV_8UC1, "glue_a");
  check(glue_r, CV_8UC1, "glue_r");
  if (glue_a.empty() || glue_r.empty()) throw std::invalid_argument("compare_gated: glue masks");
  if (!ref.size.empty() && ref.size != size) {
    throw std::invalid_argument("compare_gated: the reference's gate images are of another size");
  }
  for (std::size_t i = 0; i < gates_a.size(); ++i) check(gates_a[i], CV_32FC1, "a gate image of A");

  Comparison out;
  out.union_mask = (glue_a | glue_r) & foreground;
  out.defect_mask = cv::Mat::zeros(size, CV_8UC1);
  out.difference = cv::Mat(size, CV_8UC1, cv::Scalar(128));
  out.labels = cv::Mat::zeros(size, CV_32SC1);
  if (ref.size.empty()) return out;

  // The analysis runs at 1 / work_scale of the size (the lateral diffusion has blurred every
  // signal over several pixels); the sizing at the full size.
  const int ws = config.work_scale;
  const cv::Size small(std::max(1, size.width / ws), std::max(1, size.height / ws));
  // Valid: on the part and heated in A and R (h is 0 where the early frames were not heated:
  // the same pixels in every gate); a small pixel only where all its full-size pixels are (an
  // average with the background is not a measurement).
  cv::Mat valid;
  std::vector<cv::Mat> la(gates_a.size());
  for (std::size_t i = 0; i < gates_a.size(); ++i) {
    if (gates_a[i].empty() || ref.log_h[i].empty()) continue;
    cv::Mat ha = gates_a[i];
    if (ws > 1) cv::resize(gates_a[i], ha, small, 0, 0, cv::INTER_AREA);
    if (valid.empty()) {
      const cv::Mat v = foreground & (gates_a[i] > 0) & ref.heated;
      if (ws == 1) {
        valid = v;
      } else {
        cv::resize(v, valid, small, 0, 0, cv::INTER_AREA);
        valid = valid >= 255;
      }
    }
    la[i] = log_of(ha);
  }
  if (valid.empty()) return out;
  const std::vector<cv::Mat>& lr = ref.log_h;
  std::vector<Gate> g(gates_a.size());
  int gd = -1;
  double best = 0;
  const Smoothing smoothing = make_smoothing(valid, config.smoothing_px / ws);
  for (std::size_t i = 0; i < g.size(); ++i) {
    g[i] = analyse_gate(la[i], lr[i], ref.log_h_dt[i], ref.trough[i], valid, smoothing);
    if (g[i].ok && g[i].contrast > 0 && g[i].contrast / g[i].noise > best) {
      best = g[i].contrast / g[i].noise;
      gd = static_cast<int>(i);
    }
  }
  if (diagnostics) {
    *diagnostics = {};
    diagnostics->detection_gate = gd;
    for (const Gate& x : g) {
      diagnostics->noise.push_back(x.noise);
      diagnostics->contrast.push_back(x.contrast);
      diagnostics->k0.push_back(x.k[0]);
      diagnostics->k1.push_back(x.k[1]);
      diagnostics->k2.push_back(x.k[2]);
    }
  }
  if (gd < 0) return out;
  const Gate& det = g[static_cast<std::size_t>(gd)];
  {
    cv::Mat d8;
    det.e.convertTo(d8, CV_8U, 100.0 / det.contrast, 128);
    cv::resize(d8, out.difference, size, 0, 0, cv::INTER_LINEAR);
  }

  // Detection (small size).
  const double tau =
      std::max(config.detect_snr * det.noise, config.detect_contrast * det.contrast);
  const cv::Mat cand = (cv::abs(det.e) >= tau) & valid;
  cv::Mat lab, stats, cent;
  const int n = cv::connectedComponentsWithStats(cand, lab, stats, cent, 8, CV_32S);
  const int min_small = std::max(1, config.min_region_px / (ws * ws));
  std::vector<std::pair<cv::Point, DefectKind>> peaks;  // per sized region
  const cv::Mat ellipse_min = cv::getStructuringElement(
      cv::MORPH_ELLIPSE, cv::Size(2 * config.local_px + 1, 2 * config.local_px + 1));
  for (int k = 1; k < n; ++k) {
    if (stats.at<int>(k, cv::CC_STAT_AREA) < min_small) continue;
    const cv::Rect bb(stats.at<int>(k, cv::CC_STAT_LEFT), stats.at<int>(k, cv::CC_STAT_TOP),
                      stats.at<int>(k, cv::CC_STAT_WIDTH), stats.at<int>(k, cv::CC_STAT_HEIGHT));
    cv::Mat comp = cv::Mat::zeros(small, CV_8UC1);
    comp(bb).setTo(255, lab(bb) == k);
    const double sign = cv::mean(det.e(bb), comp(bb))[0] >= 0 ? 1.0 : -1.0;
    auto peak_in = [&](const cv::Mat& e, const cv::Mat& where, cv::Point* at) {
      double mn = 0, mx = 0;
      cv::Point pmn, pmx;
      cv::minMaxLoc(e(bb), &mn, &mx, &pmn, &pmx, where(bb));
      if (at) *at = (sign > 0 ? pmx : pmn) + bb.tl();
      return sign > 0 ? mx : -mn;
    };
    const double pd = peak_in(det.e, comp, nullptr);
    int gs = gd;
    for (int i = 0; i < gd; ++i) {
      if (!g[static_cast<std::size_t>(i)].ok) continue;
      const double p = peak_in(g[static_cast<std::size_t>(i)].e, comp, nullptr);
      if (p >= config.size_onset * pd &&
          p >= config.detect_snr * g[static_cast<std::size_t>(i)].noise) {
        gs = i;
        break;
      }
    }
    // Kind from the physics, not the masks: more reflected heat than R is less glue (missing
    // where it reaches the bead's contrast, else thin or porous), less is more glue.
    const DefectKind kind = sign < 0 ? DefectKind::kExcess
                            : pd >= config.missing_contrast * det.contrast ? DefectKind::kMissing
                                                                          : DefectKind::kWeak;
    // The local maximum's radius: local_px, or twice the blur of R's bead edge at the sizing
    // gate where that is more (at a blurred step's edge the local maximum then reaches 98 % of
    // its plateau, Φ(2), and the half-maximum rule puts the edge at the step).
    const double blur = static_cast<std::size_t>(gs) < ref.blur_px.size()
                            ? ref.blur_px[static_cast<std::size_t>(gs)]
                            : 0.0;
    int local_px = config.local_px;
    if (config.bead_relative && local_px > 0) {
      local_px = std::max(local_px, static_cast<int>(std::lround(2 * blur)));
    }
    const cv::Mat ellipse =
        local_px == config.local_px
            ? ellipse_min
            : cv::getStructuringElement(cv::MORPH_ELLIPSE,
                                        cv::Size(2 * local_px + 1, 2 * local_px + 1));
    // Sizing at the full size, in the region's box (its detection extent and a margin).
    const int margin_s = (2 * local_px) / ws + 2;
    const cv::Rect box_s =
        cv::Rect(stats.at<int>(k, cv::CC_STAT_LEFT) - margin_s,
                 stats.at<int>(k, cv::CC_STAT_TOP) - margin_s,
                 stats.at<int>(k, cv::CC_STAT_WIDTH) + 2 * margin_s,
                 stats.at<int>(k, cv::CC_STAT_HEIGHT) + 2 * margin_s) &
        cv::Rect(0, 0, small.width, small.height);
    const cv::Rect box = cv::Rect(box_s.x * ws, box_s.y * ws, box_s.width * ws,
                                  box_s.height * ws) &
                         cv::Rect(0, 0, size.width, size.height);
    cv::Mat se, comp_box;
    const cv::Mat es = g[static_cast<std::size_t>(gs)].e(box_s) * sign;
    if (ws == 1) {
      se = es;
      comp_box = comp(box_s);
    } else {
      cv::resize(es, se, box.size(), 0, 0, cv::INTER_LINEAR);
      cv::resize(comp(box_s), comp_box, box.size(), 0, 0, cv::INTER_NEAREST);
    }
    se = relative_change(se, sign);
    const cv::Mat fg = foreground(box);
    double p0 = 0;
    cv::Point at;
    cv::minMaxLoc(se, nullptr, &p0, nullptr, &at, comp_box & fg);
    if (!(p0 > 0)) continue;
    auto component_at = [&](const cv::Mat& over) {
      cv::Mat l2;
      cv::connectedComponents(over, l2, 8, CV_32S);
      const int id = l2.at<int>(at);
      return id > 0 ? cv::Mat(l2 == id) : cv::Mat(cv::Mat::zeros(se.size(), CV_8UC1));
    };
    // The region at half its maximum, then its plateau: the upper quartile inside it (robust
    // to a noise peak).
    std::vector<float> vals = values_in(se, component_at((se >= config.size_fraction * p0) & fg));
    const double plateau = vals.empty() ? p0 : quantile(vals, 0.75);
    cv::Mat sized;
    if (config.local_px > 0) {
      // Half of the local maximum (within local_px): a defect whose signal changes along it
      // (its width, depth or pores) keeps its weaker end; never below floor × the plateau.
      cv::Mat local;
      cv::dilate(se, local, ellipse);
      sized = component_at((se >= config.size_fraction * local) &
                           (se >= config.local_floor * plateau) & fg);
    } else {
      sized = component_at((se >= config.size_fraction * plateau) & fg);
    }
    if (config.bead_relative && !ref.bead.empty()) {
      const cv::Mat bead = ref.bead(box) & fg;
      // The image's edge in the box, for a missing stretch that runs out of view (end_at_frame:
      // its chord maxima follow a blurred step. Those of thin and porous stretches vary along
      // them with the glue left: with the rule, 3 of their 4 border-cut stretches of seeds 1–3
      // came out further off).
      cv::Mat frame = cv::Mat::zeros(box.size(), CV_8UC1);
      if (kind == DefectKind::kMissing) {
        if (box.x == 0) frame.col(0).setTo(255);
        if (box.y == 0) frame.row(0).setTo(255);
        if (box.br().x == size.width) frame.col(box.width - 1).setTo(255);
        if (box.br().y == size.height) frame.row(box.height - 1).setTo(255);
      }
      sized = sign > 0 ? size_along_bead(se, sized, bead, ref.across(box), ellipse, comp_box,
                                         frame, blur, kind == DefectKind::kMissing, config)
                       : size_beside_bead(se, sized, bead);
      if (sign < 0 && config.fit_a_bands) {
        const cv::Mat refit = excess_by_bands(la, lr, valid, ws, box.tl(), bead, ref.across(box),
                                              sized, ref.blur_px, gs);
        if (!refit.empty() && cv::countNonZero(refit & fg) >= config.min_region_px) sized = refit & fg;
      } else if (sign > 0 && config.fit_a_bands) {
        sized = weak_by_bands(la, lr, valid, ws, box.tl(), bead, ref.across(box), sized,
                              ref.blur_px, gs) & fg;
      }
    }
    if (!sized.at<uchar>(at)) {  // the kind's label point: the region's own peak
      cv::minMaxLoc(se, nullptr, nullptr, nullptr, &at, sized);
    }
    const int sized_px = cv::countNonZero(sized);
    if (sized_px < config.min_region_px) continue;  // what is left at the sharp gate is noise
    cv::Mat dst = out.defect_mask(box);
    dst |= sized;
    peaks.push_back({at + box.tl(), kind});
    if (diagnostics) {
      diagnostics->regions.push_back({pd / det.contrast, pd / det.noise, gs, sized_px,
                                      at + box.tl()});
    }
  }
  out.num_regions = cv::connectedComponents(out.defect_mask, out.labels, 8, CV_32S) - 1;
  out.region_kinds.assign(static_cast<std::size_t>(out.num_regions) + 1, DefectKind::kUnknown);
  for (const auto& [at, kind] : peaks) {
    const int l = out.labels.at<int>(at);
    if (l > 0 && out.region_kinds[static_cast<std::size_t>(l)] == DefectKind::kUnknown) {
      out.region_kinds[static_cast<std::size_t>(l)] = kind;
    }
  }
  return out;
}

}  // namespace cfrp::thermo
