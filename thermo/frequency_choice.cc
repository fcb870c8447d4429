#include "thermo/frequency_choice.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace cfrp::thermo {

std::vector<std::string> FrequencyChoiceConfig::validate() const {
  std::vector<std::string> e;
  if (!(smoothing_sigma_px >= 0.5)) e.push_back("smoothing_sigma_px must be ≥ 0.5");
  if (!(highpass_sigma_px > 0.5)) e.push_back("highpass_sigma_px must be > 0.5");
  return e;
}

namespace {

double median_of(std::vector<float>& v) {
  if (v.empty()) return 0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

BinScore score_bin(const cv::Mat& phase, const cv::Mat& fg, const FrequencyChoiceConfig& c) {
  BinScore s;
  // Phase relative to its foreground median, wrapped, so that the blurs see
  // no 2π jumps.
  std::vector<float> vals;
  vals.reserve(static_cast<std::size_t>(cv::countNonZero(fg)));
  for (int r = 0; r < phase.rows; ++r) {
    const float* p = phase.ptr<float>(r);
    const std::uint8_t* f = fg.ptr<std::uint8_t>(r);
    for (int u = 0; u < phase.cols; ++u) {
      if (f[u] && std::isfinite(p[u])) vals.push_back(p[u]);
    }
  }
  if (vals.size() < 16) return s;
  const float med = static_cast<float>(median_of(vals));
  constexpr float kPi = 3.14159265f;
  cv::Mat d(phase.size(), CV_32FC1, cv::Scalar(0.f));
  for (int r = 0; r < phase.rows; ++r) {
    const float* p = phase.ptr<float>(r);
    const std::uint8_t* f = fg.ptr<std::uint8_t>(r);
    float* o = d.ptr<float>(r);
    for (int u = 0; u < phase.cols; ++u) {
      if (!f[u] || !std::isfinite(p[u])) continue;
      float x = p[u] - med;
      if (x > kPi) x -= 2 * kPi;
      if (x <= -kPi) x += 2 * kPi;
      o[u] = x;
    }
  }
  // Noise: robust σ of the difference of horizontal neighbours (both in the foreground) / √2;
  // the glue's edges are too few pixels to move the median.
  std::vector<float> res;
  res.reserve(vals.size());
  for (int r = 0; r < d.rows; ++r) {
    const float* a = d.ptr<float>(r);
    const std::uint8_t* f = fg.ptr<std::uint8_t>(r);
    for (int u = 0; u + 1 < d.cols; ++u) {
      if (f[u] && f[u + 1]) res.push_back(std::abs(a[u + 1] - a[u]));
    }
  }
  if (res.size() < 16) return s;
  s.noise_rad = std::max(1e-6, 1.4826 * median_of(res) / std::sqrt(2.0));
  // Light smoothing (normalised inside the foreground) before the class split.
  cv::Mat w;
  fg.convertTo(w, CV_32F, 1.0 / 255.0);
  auto blur_in_fg = [&](const cv::Mat& x, double sigma) {
    cv::Mat xw = x.mul(w), b, bw;
    cv::GaussianBlur(xw, b, cv::Size(0, 0), sigma, sigma, cv::BORDER_REPLICATE);
    cv::GaussianBlur(w, bw, cv::Size(0, 0), sigma, sigma, cv::BORDER_REPLICATE);
    cv::max(bw, 1e-3f, bw);
    cv::divide(b, bw, b);
    return b;
  };
  const cv::Mat m = blur_in_fg(d, c.smoothing_sigma_px);
  // High-pass at the bead scale.
  const cv::Mat b = blur_in_fg(m, c.highpass_sigma_px);
  std::vector<float> h;
  h.reserve(vals.size());
  for (int r = 0; r < m.rows; ++r) {
    const float* a = m.ptr<float>(r);
    const float* bb = b.ptr<float>(r);
    const std::uint8_t* f = fg.ptr<std::uint8_t>(r);
    for (int u = 0; u < m.cols; ++u) {
      if (f[u]) h.push_back(a[u] - bb[u]);
    }
  }
  // Otsu on H (256 bins over its 0.5 … 99.5 % range).
  std::vector<float> sorted = h;
  std::sort(sorted.begin(), sorted.end());
  const float lo = sorted[sorted.size() / 200], hi = sorted[sorted.size() - 1 - sorted.size() / 200];
  if (!(hi > lo)) return s;
  constexpr int kBins = 256;
  std::vector<double> hist(kBins, 0), sum(kBins, 0);
  for (float x : h) {
    const int i = std::clamp(static_cast<int>((x - lo) / (hi - lo) * kBins), 0, kBins - 1);
    hist[i] += 1;
    sum[i] += x;
  }
  const double n = static_cast<double>(h.size());
  double total = 0;
  for (double x : sum) total += x;
  double w0 = 0, s0 = 0, best = -1;
  int cut = kBins / 2;
  for (int i = 0; i + 1 < kBins; ++i) {
    w0 += hist[i];
    s0 += sum[i];
    const double w1 = n - w0;
    if (w0 < 1 || w1 < 1) continue;
    const double m0 = s0 / w0, m1 = (total - s0) / w1;
    const double between = w0 * w1 * (m0 - m1) * (m0 - m1);
    if (between > best) {
      best = between;
      cut = i;
    }
  }
  double wl = 0, sl = 0;
  for (int i = 0; i <= cut; ++i) {
    wl += hist[i];
    sl += sum[i];
  }
  const double wh = n - wl, sh = total - sl;
  if (wl < 1 || wh < 1) return s;
  const double mean_lo = sl / wl, mean_hi = sh / wh;
  // The glue is the minority class.
  const bool glue_low = wl <= wh;
  s.glue_fraction = (glue_low ? wl : wh) / n;
  s.contrast_rad = glue_low ? mean_lo - mean_hi : mean_hi - mean_lo;
  s.score = std::abs(s.contrast_rad) / s.noise_rad;
  return s;
}

}  // namespace

FrequencyChoice choose_frequency(const std::vector<cv::Mat>& phases, const cv::Mat& foreground,
                                 const FrequencyChoiceConfig& config) {
  const auto errors = config.validate();
  if (!errors.empty()) throw std::invalid_argument("FrequencyChoiceConfig: " + errors.front());
  if (phases.empty()) throw std::invalid_argument("choose_frequency: no phase images");
  for (const cv::Mat& p : phases) {
    if (p.type() != CV_32FC1 || foreground.type() != CV_8UC1 || p.size() != foreground.size()) {
      throw std::invalid_argument(
          "choose_frequency: want CV_32FC1 phases and a CV_8UC1 foreground of one size");
    }
  }
  FrequencyChoice c;
  double best = -1;
  for (std::size_t i = 0; i < phases.size(); ++i) {
    c.scores.push_back(score_bin(phases[i], foreground, config));
    if (c.scores.back().score > best) {
      best = c.scores.back().score;
      c.index = static_cast<int>(i);
    }
  }
  c.invert = c.scores[c.index].contrast_rad > 0;
  return c;
}

}  // namespace cfrp::thermo
