#include "thermo/gated_comparison.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <cstdio>
#include <cstdlib>
#include <opencv2/imgcodecs.hpp>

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

// q-quantile (0 … 1) of v (reordered); NaN when empty.
double quantile(std::vector<float>& v, double q) {
  if (v.empty()) return std::nan("");
  const auto k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * (v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

double mad_sigma(std::vector<float> v) {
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
  {
    std::vector<float> dd = d;
    k[0] = quantile(dd, 0.5);
  }
  auto residuals = [&] {
    std::vector<float> r(x.size());
    for (std::size_t i = 0; i < x.size(); ++i) {
      r[i] = static_cast<float>(d[i] - k[0] - k[1] * x[i] - k[2] * y[i]);
    }
    return r;
  };
  double cut = 3.0 * mad_sigma(residuals());
  for (int it = 0; it < 3; ++it) {
    cv::Matx33d ata = cv::Matx33d::zeros();
    cv::Vec3d atb(0, 0, 0);
    int n = 0;
    for (std::size_t i = 0; i < x.size(); ++i) {
      if (std::abs(d[i] - k[0] - k[1] * x[i] - k[2] * y[i]) > cut) continue;
      const cv::Vec3d a(1.0, x[i], y[i]);
      ata += a * a.t();
      atb += a * static_cast<double>(d[i]);
      ++n;
    }
    if (n < 10) return;
    cv::Vec3d sol;
    if (!cv::solve(ata, atb, sol, cv::DECOMP_SVD)) return;
    for (int j = 0; j < 3; ++j) k[j] = sol[j];
    cut = 3.0 * mad_sigma(residuals());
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

// R's glue bead at the full size from its troughs (reduced), and the unit normal across it.
// 1. Per gate, the valleys: the black top-hat of the trough with a disk of radius r (a valley
//    narrower than the disk, the bead; not a wide low area, the part's body, nor a step). A
//    pixel at the edge of the heated area (h ≈ 0) is out of the plausible range and treated
//    like the background, which is never a valley's side.
// 2. Per pixel, the earliest gate where the valley's depth (its top-hat's local maximum) is
//    established: ≥ ¼ of its largest over the gates and ≥ 8 × that gate's noise. Each stretch of
//    the bead is outlined when its blur is the smallest (a shallow bead early, a deep one late).
// 3. The bead there: where the top-hat is above half the valley's depth (the edge of a blurred
//    step; where the two rims differ, as the flange's outer part and the body do, the edge on
//    the higher rim's side comes out inside by a part of the difference).
void bead_from_gates(const std::vector<cv::Mat>& trough, const cv::Mat& heated_small,
                     cv::Size size, double r_small, cv::Mat* bead, cv::Mat* across,
                     std::vector<cv::Mat>* valley_depth) {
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
    std::vector<float> v;
    for (int r = 0; r < small.height; r += kStride) {
      const uchar* m = heated_small.ptr<uchar>(r);
      const float* p = trough[i].ptr<float>(r);
      for (int c = 0; c < small.width; c += kStride) {
        if (m[c]) v.push_back(p[c]);
      }
    }
    if (v.size() < 100) continue;
    const double lo = quantile(v, 0.005), hi = quantile(v, 0.995);
    const double floor_value = lo - 0.5 * (hi - lo), ceiling = hi + 0.5 * (hi - lo);
    const cv::Mat ok = heated_small & (trough[i] >= floor_value) & (trough[i] <= ceiling);
    t[i] = trough[i].clone();
    t[i].setTo(floor_value, ~ok);
    cv::morphologyEx(t[i], tophat[i], cv::MORPH_BLACKHAT, disk, cv::Point(-1, -1), 1,
                     cv::BORDER_REPLICATE);
    tophat[i].setTo(0, ~ok);
    cv::dilate(tophat[i], depth[i], disk);
    cv::Mat hp;
    cv::GaussianBlur(t[i], hp, cv::Size(0, 0), 2.0);
    hp = (t[i] - hp) * (1 / 0.85);  // (this high pass keeps 0.85 of white noise's σ)
    v.clear();
    for (int r = 0; r < small.height; r += kStride) {
      const uchar* m = ok.ptr<uchar>(r);
      const float* p = hp.ptr<float>(r);
      for (int c = 0; c < small.width; c += kStride) {
        if (m[c]) v.push_back(p[c]);
      }
    }
    noise[i] = v.size() > 100 ? mad_sigma(std::move(v)) : 0;
    best = cv::max(best, depth[i]);
  }
  // Per pixel: ½ − top-hat / depth at its gate (< 0 in the bead).
  cv::Mat z(small, CV_32FC1, cv::Scalar(1.f));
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
        break;
      }
    }
  }
  cv::Mat zf, heated_full;
  cv::resize(z, zf, size, 0, 0, cv::INTER_LINEAR);
  cv::resize(heated_small, heated_full, size, 0, 0, cv::INTER_NEAREST);
  *bead = keep_large_components((zf < 0) & heated_full);
  *across = across_band(*bead, 0.5 * r_small * size.width / std::max(1, small.width));
  *valley_depth = depth;
}

// Per bead pixel of the box, the largest se along its chord across the bead (0 off the bead):
// a defect of the glue in the bead fills the bead's width, so only its extent along the bead
// is measured.
cv::Mat chord_max(const cv::Mat& se, const cv::Mat& bead, const cv::Mat& across) {
  cv::Mat v = cv::Mat::zeros(se.size(), CV_32FC1);
  const int w = se.cols, h = se.rows;
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      if (!bead.at<uchar>(r, c)) continue;
      const cv::Vec2f n = across.at<cv::Vec2f>(r, c);
      float m = se.at<float>(r, c);
      for (int s : {-1, 1}) {
        for (int k = 1; k < 96; ++k) {
          const int x = static_cast<int>(std::lround(c + s * k * n[0]));
          const int y = static_cast<int>(std::lround(r + s * k * n[1]));
          if (x < 0 || y < 0 || x >= w || y >= h || !bead.at<uchar>(y, x)) break;
          m = std::max(m, se.at<float>(y, x));
        }
      }
      v.at<float>(r, c) = m;
    }
  }
  return v;
}

// lr, lr_dt, hp: R's log h at the gate, its derivative over log t and its bead trough; la: A's
// log h.
Gate analyse_gate(const cv::Mat& la, const cv::Mat& lr, const cv::Mat& lr_dt, const cv::Mat& hp,
                  const cv::Mat& valid, double smoothing_px) {
  Gate g;
  if (la.empty() || lr.empty() || lr_dt.empty()) return g;
  const cv::Mat d = la - lr;
  std::vector<float> xs, ys, ds, hps;
  for (int r = 0; r < d.rows; r += kStride) {
    const uchar* v = valid.ptr<uchar>(r);
    const float* ph = hp.ptr<float>(r);
    const float* pr = lr.ptr<float>(r);
    const float* pt = lr_dt.ptr<float>(r);
    const float* pd = d.ptr<float>(r);
    for (int c = 0; c < d.cols; c += kStride) {
      if (!v[c]) continue;
      xs.push_back(pr[c]);
      ys.push_back(pt[c]);
      ds.push_back(pd[c]);
      hps.push_back(ph[c]);
    }
  }
  if (xs.size() < 100) return g;
  robust_fit(xs, ys, ds, g.k);
  cv::Mat e = d - g.k[0] - g.k[1] * lr - g.k[2] * lr_dt;
  e.setTo(0, ~valid);
  if (smoothing_px > 0) {
    cv::Mat w;
    valid.convertTo(w, CV_32F, 1.0 / 255);
    e = normalised_blur(e, w, smoothing_px);
    e.setTo(0, ~valid);
  }
  std::vector<float> es;
  for (int r = 0; r < e.rows; r += kStride) {
    const uchar* v = valid.ptr<uchar>(r);
    const float* pe = e.ptr<float>(r);
    for (int c = 0; c < e.cols; c += kStride) {
      if (v[c]) es.push_back(pe[c]);
    }
  }
  g.noise = mad_sigma(std::move(es));
  g.contrast = quantile(hps, 0.5) - quantile(hps, 0.02);
  g.e = e;
  g.ok = g.noise > 0;
  return g;
}

// Among the regions connected to `at` where se ≥ f · level (f from 0.2 to 0.95), the one
// whose indicator, blurred by a Gaussian of σ, best explains se over `w` with a free amplitude
// (least squares): the edge of a blurred step of any width, not only of a wide one.
cv::Mat fit_blurred_region(const cv::Mat& se, const cv::Mat& level, const cv::Mat& mask,
                           cv::Point at, double sigma) {
  cv::Mat w;
  mask.convertTo(w, CV_32F, 1.0 / 255);
  cv::Mat best;
  double best_r = std::numeric_limits<double>::infinity();
  for (double f = 0.2; f <= 0.951; f += 0.05) {
    cv::Mat l2;
    cv::connectedComponents((se >= f * level) & mask, l2, 8, CV_32S);
    const int id = l2.at<int>(at);
    if (id <= 0) break;
    cv::Mat s, m;
    cv::Mat(l2 == id).convertTo(s, CV_32F, 1.0 / 255);
    cv::GaussianBlur(s, m, cv::Size(0, 0), sigma, sigma, cv::BORDER_CONSTANT);
    const double mm = m.dot(m.mul(w)), em = se.dot(m.mul(w));
    if (!(mm > 0)) continue;
    const double a = em / mm;
    cv::Mat r = se - a * m;
    const double res = r.dot(r.mul(w));
    if (res < best_r) {
      best_r = res;
      best = l2 == id;
    }
  }
  return best;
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
                  &ref.across, &ref.valley_depth);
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
  for (std::size_t i = 0; i < g.size(); ++i) {
    g[i] = analyse_gate(la[i], lr[i], ref.log_h_dt[i], ref.trough[i], valid,
                        config.smoothing_px / ws);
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
  const cv::Mat ellipse = cv::getStructuringElement(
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
    // Sizing at the full size, in the region's box (its detection extent and a margin).
    const int margin_s = (2 * config.local_px) / ws + 2;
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
    const cv::Mat r0 = component_at((se >= config.size_fraction * p0) & fg);
    std::vector<float> vals;
    for (int r = 0; r < se.rows; ++r) {
      const uchar* m = r0.ptr<uchar>(r);
      const float* pe = se.ptr<float>(r);
      for (int c = 0; c < se.cols; ++c) {
        if (m[c]) vals.push_back(pe[c]);
      }
    }
    const double plateau = vals.empty() ? p0 : quantile(vals, 0.75);
    cv::Mat sized;
    if (config.diffusivity_px2_s > 0) {
      cv::Mat local, level;
      cv::dilate(se, local, ellipse);
      level = cv::max(local, 2 * config.local_floor * plateau);
      const double sigma = std::sqrt(2 * config.diffusivity_px2_s *
                                     ref.times[static_cast<std::size_t>(gs)]);
      sized = fit_blurred_region(se, level, fg, at, sigma);
      if (sized.empty()) continue;
    } else if (config.local_px > 0) {
      // Half of the local maximum (within local_px): a defect whose signal changes along it
      // (its width, depth or pores) keeps its weaker end; never below floor × the plateau.
      cv::Mat local;
      cv::dilate(se, local, ellipse);
      sized = component_at((se >= config.size_fraction * local) &
                           (se >= config.local_floor * plateau) & fg);
    } else {
      sized = component_at((se >= config.size_fraction * plateau) & fg);
    }
    if (config.bead_sizing && !ref.bead.empty()) {
      const cv::Mat bead = ref.bead(box);
      if (sign > 0) {
        const int in_bead = cv::countNonZero(sized & bead);
        if (in_bead >= cv::countNonZero(sized) / 2) {
          const cv::Mat v = chord_max(se, bead & fg, ref.across(box));
          double v0 = 0;
          cv::Point vat;
          cv::minMaxLoc(v, nullptr, &v0, nullptr, &vat, sized & bead);
          std::vector<float> vv;
          for (int r = 0; r < v.rows; ++r) {
            for (int c = 0; c < v.cols; ++c) {
              if (sized.at<uchar>(r, c) && bead.at<uchar>(r, c)) vv.push_back(v.at<float>(r, c));
            }
          }
          const double vplateau = vv.empty() ? v0 : quantile(vv, 0.75);
          cv::Mat vlocal;
          cv::dilate(v, vlocal, ellipse);
          cv::Mat l2;
          cv::connectedComponents((v >= config.size_fraction * vlocal) &
                                      (v >= config.local_floor * vplateau) & bead & fg,
                                  l2, 8, CV_32S);
          const int id = l2.at<int>(vat);
          if (id > 0) sized = l2 == id;
        }
      } else {
        // Excess glue lies beside R's bead, and the blur spreads it the same way to both
        // sides: what spilled onto the bead (where no excess can be) spilled as far outwards.
        // The region is its part off the bead less that spill, taken from its outer side
        // (the pixels farthest from the bead).
        const int spill = cv::countNonZero(sized & bead);
        const cv::Mat outside = sized & ~bead;
        cv::Mat l2;
        cv::connectedComponents(outside, l2, 8, CV_32S);
        double mx = 0;
        cv::Point pat;
        cv::minMaxLoc(se, nullptr, &mx, nullptr, &pat, outside);
        if (mx > 0 && l2.at<int>(pat) > 0) {
          sized = l2 == l2.at<int>(pat);
          const int keep = cv::countNonZero(sized) - spill;
          if (spill > 0 && keep > 0) {
            cv::Mat dist;
            cv::distanceTransform(~bead, dist, cv::DIST_L2, 3);
            std::vector<float> d;
            for (int r = 0; r < sized.rows; ++r) {
              for (int c = 0; c < sized.cols; ++c) {
                if (sized.at<uchar>(r, c)) d.push_back(dist.at<float>(r, c));
              }
            }
            std::nth_element(d.begin(), d.begin() + (keep - 1), d.end());
            sized &= dist <= d[static_cast<std::size_t>(keep - 1)];
          }
        }
      }
    }
    if (config.close_px > 0) {
      const cv::Mat d = cv::getStructuringElement(
          cv::MORPH_ELLIPSE, cv::Size(2 * config.close_px + 1, 2 * config.close_px + 1));
      cv::morphologyEx(sized, sized, cv::MORPH_CLOSE, d, cv::Point(-1, -1), 1,
                       cv::BORDER_CONSTANT, 0);
      sized &= fg;
    }
    if (std::getenv("CFRP_DBG")) {
      std::string line = "AREAS at " + std::to_string((at + box.tl()).x) + "," + std::to_string((at + box.tl()).y) + " gs " + std::to_string(gs) + " gd " + std::to_string(gd) + ":";
      for (int gi = gs; gi < static_cast<int>(g.size()); ++gi) {
        if (!g[static_cast<std::size_t>(gi)].ok) continue;
        cv::Mat se2;
        cv::resize(g[static_cast<std::size_t>(gi)].e(box_s) * sign, se2, box.size(), 0, 0, cv::INTER_LINEAR);
        double q0 = 0; cv::Point at2;
        cv::minMaxLoc(se2, nullptr, &q0, nullptr, &at2, comp_box & fg);
        cv::Mat loc2; cv::dilate(se2, loc2, ellipse);
        cv::Mat l2; cv::connectedComponents((se2 >= 0.5 * loc2) & (se2 >= 0.25 * q0) & fg, l2, 8, CV_32S);
        const int id2 = l2.at<int>(at2);
        const int n2 = id2 > 0 ? cv::countNonZero(l2 == id2) : 0;
        char buf[64]; std::snprintf(buf, sizeof buf, " %.2f:%d", ref.times[static_cast<std::size_t>(gi)], n2);
        line += buf;
      }
      std::fprintf(stderr, "%s\n", line.c_str());
    }
    const int sized_px = cv::countNonZero(sized);
    if (sized_px < config.min_region_px) continue;  // what is left at the sharp gate is noise
    cv::Mat dst = out.defect_mask(box);
    dst |= sized;
    // Kind from the physics, not the masks: more reflected heat than R is less glue (missing
    // where it reaches the bead's contrast, else thin or porous), less is more glue.
    const DefectKind kind = sign < 0 ? DefectKind::kExcess
                            : pd >= config.missing_contrast * det.contrast ? DefectKind::kMissing
                                                                          : DefectKind::kWeak;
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
