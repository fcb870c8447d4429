#include "thermo/segmentation.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace cfrp::thermo {
namespace {

void throw_if(const std::vector<std::string>& errors, const char* what) {
  if (errors.empty()) return;
  std::string msg = std::string(what) + ":";
  for (const auto& e : errors) msg += " " + e + ";";
  throw std::invalid_argument(msg);
}

void check_pair(const cv::Mat& img, const cv::Mat& fg, const char* what) {
  if (img.type() != CV_8UC1 || fg.type() != CV_8UC1 || img.size() != fg.size()) {
    throw std::invalid_argument(std::string(what) +
                                ": want CV_8UC1 image and foreground of the same size");
  }
}

bool odd_positive(int k) { return k >= 1 && k % 2 == 1; }

}  // namespace

std::vector<std::string> PhaseImageConfig::validate() const {
  std::vector<std::string> e;
  if (!(gain_levels_per_rad > 0) || !std::isfinite(gain_levels_per_rad)) {
    e.push_back("gain_levels_per_rad must be > 0");
  }
  if (!(level >= 0 && level <= 255)) e.push_back("level must be in [0, 255]");
  return e;
}

std::vector<std::string> GlueSegmentationConfig::validate() const {
  std::vector<std::string> e;
  if (!odd_positive(median_aperture_px)) e.push_back("median_aperture_px must be odd and ≥ 1");
  if (!odd_positive(usm_kernel_px) || usm_kernel_px < 3) {
    e.push_back("usm_kernel_px must be odd and ≥ 3");
  }
  if (!(usm_amount >= 0)) e.push_back("usm_amount must be ≥ 0");
  if (!(usm_threshold >= 0)) e.push_back("usm_threshold must be ≥ 0");
  if (!(glue_threshold > 0 && glue_threshold <= 256)) {
    e.push_back("glue_threshold must be in (0, 256]");
  }
  if (!(min_contour_area_px >= 0)) e.push_back("min_contour_area_px must be ≥ 0");
  if (blur_decimation != 1 && blur_decimation != 2 && blur_decimation != 4 &&
      blur_decimation != 8) {
    e.push_back("blur_decimation must be 1, 2, 4 or 8");
  }
  return e;
}

std::vector<std::string> ComparisonConfig::validate() const {
  std::vector<std::string> e;
  if (!odd_positive(soft_blur_px)) e.push_back("soft_blur_px must be odd and ≥ 1");
  if (!(diff_threshold >= 0)) e.push_back("diff_threshold must be ≥ 0");
  if (min_region_px < 1) e.push_back("min_region_px must be ≥ 1");
  if (!(sizing_fraction > 0 && sizing_fraction <= 1)) {
    e.push_back("sizing_fraction must be in (0, 1]");
  }
  if (!(contrast_fraction > 0 && contrast_fraction <= 1)) {
    e.push_back("contrast_fraction must be in (0, 1]");
  }
  if (!(min_diff_threshold >= 0)) e.push_back("min_diff_threshold must be ≥ 0");
  if (!odd_positive(contrast_window_px)) e.push_back("contrast_window_px must be odd and ≥ 1");
  return e;
}

cv::Mat phase_to_8bit(const cv::Mat& phase, const cv::Mat& foreground,
                      const PhaseImageConfig& config) {
  throw_if(config.validate(), "PhaseImageConfig");
  if (phase.type() != CV_32FC1 || foreground.type() != CV_8UC1 ||
      phase.size() != foreground.size()) {
    throw std::invalid_argument("phase_to_8bit: want CV_32FC1 phase and CV_8UC1 foreground");
  }
  // Median of the foreground phase by a 4096-bin histogram over [−π, π].
  constexpr int kBins = 4096;
  std::vector<int> hist(kBins, 0);
  int count = 0;
  for (int r = 0; r < phase.rows; ++r) {
    const float* p = phase.ptr<float>(r);
    const std::uint8_t* f = foreground.ptr<std::uint8_t>(r);
    for (int u = 0; u < phase.cols; ++u) {
      if (!f[u] || !std::isfinite(p[u])) continue;
      const int b =
          std::clamp(static_cast<int>((p[u] + std::numbers::pi) / (2 * std::numbers::pi) * kBins),
                     0, kBins - 1);
      ++hist[b];
      ++count;
    }
  }
  double median = 0;
  for (int b = 0, acc = 0; b < kBins; ++b) {
    acc += hist[b];
    if (2 * acc >= count) {
      median = (b + 0.5) / kBins * 2 * std::numbers::pi - std::numbers::pi;
      break;
    }
  }
  const float s = static_cast<float>((config.invert ? -1.0 : 1.0) * config.gain_levels_per_rad);
  const float med = static_cast<float>(median), pi = static_cast<float>(std::numbers::pi);
  const float level = static_cast<float>(config.level);
  const auto bg = static_cast<std::uint8_t>(std::lround(config.level));
  cv::Mat o(phase.size(), CV_8UC1);
  for (int r = 0; r < phase.rows; ++r) {
    const float* p = phase.ptr<float>(r);
    const std::uint8_t* f = foreground.ptr<std::uint8_t>(r);
    std::uint8_t* out = o.ptr<std::uint8_t>(r);
    for (int u = 0; u < phase.cols; ++u) {
      float d = p[u] - med;  // wrapped to (−π, π]: phases are in (−π, π] so one step suffices
      if (d > pi) d -= 2 * pi;
      if (d <= -pi) d += 2 * pi;
      out[u] = f[u] ? cv::saturate_cast<std::uint8_t>(level + s * d) : bg;
    }
  }
  return o;
}

cv::Mat segment_glue(const cv::Mat& o8, const cv::Mat& foreground,
                     const GlueSegmentationConfig& config) {
  throw_if(config.validate(), "GlueSegmentationConfig");
  check_pair(o8, foreground, "segment_glue");
  cv::Mat m;
  if (config.median_aperture_px > 1) {
    cv::medianBlur(o8, m, config.median_aperture_px);
  } else {
    m = o8.clone();
  }
  cv::Mat mask;
  if (config.method == GlueThresholdMethod::kOtsu) {
    // Otsu over the foreground's histogram only: gather the foreground pixels into one row.
    std::vector<std::uint8_t> values;
    values.reserve(static_cast<std::size_t>(m.total()));
    for (int r = 0; r < m.rows; ++r) {
      const std::uint8_t* p = m.ptr<std::uint8_t>(r);
      const std::uint8_t* f = foreground.ptr<std::uint8_t>(r);
      for (int u = 0; u < m.cols; ++u) {
        if (f[u]) values.push_back(p[u]);
      }
    }
    double t = 128;
    if (!values.empty()) {
      cv::Mat row(1, static_cast<int>(values.size()), CV_8UC1, values.data());
      cv::Mat dummy;
      t = cv::threshold(row, dummy, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    }
    cv::threshold(m, mask, t, 255, cv::THRESH_BINARY_INV);  // dark class (≤ t) = glue
  } else {
    cv::Mat of;
    m.convertTo(of, CV_32F);
    // B: Gaussian of kernel k (σ by OpenCV's rule), optionally inside the foreground only, at
    // full size or on an area-decimated image (σ/d, minus the box's own σ ≈ 0.29·d px).
    const int k = config.usm_kernel_px, dec = config.blur_decimation;
    const double sigma = 0.3 * ((k - 1) * 0.5 - 1) + 0.8;
    cv::Mat w;
    if (config.blur_within_foreground) {
      foreground.convertTo(w, CV_32F, 1.0 / 255.0);
    } else {
      w = cv::Mat(m.size(), CV_32FC1, cv::Scalar(1.0f));
    }
    cv::Mat ow = of.mul(w), b, bw;
    if (dec == 1) {
      cv::GaussianBlur(ow, b, cv::Size(k, k), sigma, sigma, cv::BORDER_REPLICATE);
      cv::GaussianBlur(w, bw, cv::Size(k, k), sigma, sigma, cv::BORDER_REPLICATE);
    } else {
      const cv::Size small((m.cols + dec - 1) / dec, (m.rows + dec - 1) / dec);
      cv::Mat os, ws;
      cv::resize(ow, os, small, 0, 0, cv::INTER_AREA);
      cv::resize(w, ws, small, 0, 0, cv::INTER_AREA);
      const double box = 0.29 * dec;
      const double s_small = std::sqrt(std::max(0.25, sigma * sigma - box * box)) / dec;
      cv::GaussianBlur(os, os, cv::Size(0, 0), s_small, s_small, cv::BORDER_REPLICATE);
      cv::GaussianBlur(ws, ws, cv::Size(0, 0), s_small, s_small, cv::BORDER_REPLICATE);
      cv::resize(os, b, m.size(), 0, 0, cv::INTER_LINEAR);
      cv::resize(ws, bw, m.size(), 0, 0, cv::INTER_LINEAR);
    }
    cv::max(bw, 1e-3f, bw);
    cv::divide(b, bw, b);
    mask.create(m.size(), CV_8UC1);
    const float a = static_cast<float>(config.usm_amount);
    const float th = static_cast<float>(config.usm_threshold);
    const float keep = static_cast<float>(config.glue_threshold);
    for (int r = 0; r < m.rows; ++r) {
      const float* po = of.ptr<float>(r);
      const float* pb = b.ptr<float>(r);
      std::uint8_t* out = mask.ptr<std::uint8_t>(r);
      for (int u = 0; u < m.cols; ++u) {
        const float d = po[u] - pb[u];
        // S = O where U < th, else O + C; S is an 8-bit image (saturated).
        const float s = std::abs(d) < th ? po[u] : std::clamp(po[u] + a * d, 0.f, 255.f);
        out[u] = s < keep ? 255 : 0;
      }
    }
  }
  cv::bitwise_and(mask, foreground, mask);
  if (config.min_contour_area_px > 0) {
    std::vector<std::vector<cv::Point>> contours;
    cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
    cv::Mat small = cv::Mat::zeros(mask.size(), CV_8UC1);
    bool any = false;
    for (std::size_t i = 0; i < contours.size(); ++i) {
      if (cv::contourArea(contours[i]) < config.min_contour_area_px) {
        cv::drawContours(small, contours, static_cast<int>(i), cv::Scalar(255), cv::FILLED);
        any = true;
      }
    }
    if (any) mask.setTo(0, small);
  }
  return mask;
}

cv::Mat soft_blur(const cv::Mat& o8, const ComparisonConfig& config) {
  throw_if(config.validate(), "ComparisonConfig");
  cv::Mat b;
  cv::GaussianBlur(o8, b, cv::Size(config.soft_blur_px, config.soft_blur_px), 0, 0,
                   cv::BORDER_REPLICATE);
  return b;
}

cv::Mat detection_threshold(const cv::Mat& rb, const cv::Mat& mask_r, const cv::Mat& foreground,
                            const ComparisonConfig& config) {
  throw_if(config.validate(), "ComparisonConfig");
  check_pair(rb, foreground, "detection_threshold (R)");
  check_pair(mask_r, foreground, "detection_threshold (mask R)");
  const auto fixed = static_cast<float>(config.diff_threshold);
  if (config.threshold == DetectionThreshold::kFixed) {
    return cv::Mat(rb.size(), CV_32FC1, cv::Scalar(fixed));
  }
  // Normalised convolutions over the glue G and the skin S = foreground ∖ G.
  cv::Mat g, sk, r;
  cv::bitwise_and(mask_r, foreground, g);
  cv::bitwise_and(foreground, ~mask_r, sk);
  g.convertTo(g, CV_32F, 1.0 / 255);
  sk.convertTo(sk, CV_32F, 1.0 / 255);
  rb.convertTo(r, CV_32F);
  const cv::Size k(config.contrast_window_px, config.contrast_window_px);
  cv::Mat wg, ws, rg, rs;
  cv::GaussianBlur(g, wg, k, 0, 0, cv::BORDER_CONSTANT);
  cv::GaussianBlur(sk, ws, k, 0, 0, cv::BORDER_CONSTANT);
  cv::GaussianBlur(r.mul(g), rg, k, 0, 0, cv::BORDER_CONSTANT);
  cv::GaussianBlur(r.mul(sk), rs, k, 0, 0, cv::BORDER_CONSTANT);
  constexpr float kMinWeight = 0.05f;  // the window must hold ≥ 5 % of glue and of skin
  const auto frac = static_cast<float>(config.contrast_fraction);
  const auto floor = static_cast<float>(config.min_diff_threshold);
  cv::Mat t(rb.size(), CV_32FC1);
  for (int y = 0; y < t.rows; ++y) {
    const float* pwg = wg.ptr<float>(y);
    const float* pws = ws.ptr<float>(y);
    const float* prg = rg.ptr<float>(y);
    const float* prs = rs.ptr<float>(y);
    float* out = t.ptr<float>(y);
    for (int x = 0; x < t.cols; ++x) {
      if (pwg[x] < kMinWeight || pws[x] < kMinWeight) {
        out[x] = fixed;
        continue;
      }
      const float contrast = std::abs(prs[x] / pws[x] - prg[x] / pwg[x]);
      out[x] = std::min(fixed, std::max(floor, frac * contrast));
    }
  }
  return t;
}

Comparison compare_with_reference(const cv::Mat& a8, const cv::Mat& mask_a, const cv::Mat& r8,
                                  const cv::Mat& mask_r, const cv::Mat& foreground,
                                  const ComparisonConfig& config,
                                  const cv::Mat& reference_blurred, const cv::Mat& threshold_map,
                                  const cv::Mat& heat_a, const cv::Mat& heat_r) {
  throw_if(config.validate(), "ComparisonConfig");
  check_pair(a8, foreground, "compare_with_reference (A)");
  check_pair(r8, foreground, "compare_with_reference (R)");
  check_pair(mask_a, foreground, "compare_with_reference (mask A)");
  check_pair(mask_r, foreground, "compare_with_reference (mask R)");
  const bool heat = config.heat_test && !heat_a.empty() && !heat_r.empty();
  if (heat && (heat_a.size() != foreground.size() || heat_r.size() != foreground.size() ||
               heat_a.type() != CV_32FC1 || heat_r.type() != CV_32FC1)) {
    throw std::invalid_argument(
        "compare_with_reference: heat indices must be CV_32FC1 of the image size");
  }
  // The glue's own polarity in the heat index: R's glue reflects less heat than its skin (mean
  // h over R's glue mask below the mean over the rest of the foreground). Where the dark mask
  // holds the higher index, the 8-bit image has the bead bright (the phase contrast turns over
  // with the skin depth and the frequency): "brighter than R" then means more glue.
  double heat_polarity = 0;
  if (heat) {
    cv::Mat skin;
    cv::bitwise_and(foreground, ~mask_r, skin);
    cv::Mat glue;
    cv::bitwise_and(foreground, mask_r, glue);
    if (cv::countNonZero(glue) > 0 && cv::countNonZero(skin) > 0) {
      heat_polarity = cv::mean(heat_r, skin)[0] - cv::mean(heat_r, glue)[0];
    }
  }
  Comparison c;
  c.heat_tested = heat && heat_polarity != 0;
  c.heat_polarity = heat_polarity > 0 ? 1 : heat_polarity < 0 ? -1 : 0;
  cv::bitwise_or(mask_a, mask_r, c.union_mask);
  cv::bitwise_and(c.union_mask, foreground, c.union_mask);
  const cv::Mat ab = soft_blur(a8, config);
  const cv::Mat rb = reference_blurred.empty() ? soft_blur(r8, config) : reference_blurred;
  cv::absdiff(ab, rb, c.difference);
  const cv::Mat& diff = c.difference;
  const bool fixed = config.threshold == DetectionThreshold::kFixed;
  cv::Mat tmap, d32;  // the per-pixel threshold, and |A − R| as float to compare with it
  if (!fixed) {
    diff.convertTo(d32, CV_32F);
    tmap = threshold_map.empty() ? detection_threshold(rb, mask_r, foreground, config)
                                 : threshold_map;
    if (tmap.size() != diff.size() || tmap.type() != CV_32FC1) {
      throw std::invalid_argument("compare_with_reference: threshold map of another size/type");
    }
  }
  if (config.sizing == DefectSizing::kHalfMaximum || config.sizing == DefectSizing::kHysteresis) {
    // Candidates: |A − R| ≥ fraction·T(x) inside M (every region's half-maximum contour lies
    // inside, since its peak exceeds the threshold). Per candidate component: its peak and
    // whether it exceeds T there; kept when it does, then only where |A − R| ≥ fraction·peak.
    cv::Mat low;
    if (fixed) {
      cv::threshold(diff, low, std::ceil(config.sizing_fraction * config.diff_threshold) - 0.5,
                    255, cv::THRESH_BINARY);
    } else {
      cv::compare(d32, tmap * config.sizing_fraction, low, cv::CMP_GE);
    }
    cv::bitwise_and(low, c.union_mask, low);
    cv::Mat cand;
    const int nc = cv::connectedComponents(low, cand, 8, CV_32S);
    std::vector<int> peak(nc, 0);
    std::vector<char> over(nc, 0);
    for (int r = 0; r < diff.rows; ++r) {
      const int* l = cand.ptr<int>(r);
      const std::uint8_t* d = diff.ptr<std::uint8_t>(r);
      const float* t = fixed ? nullptr : tmap.ptr<float>(r);
      for (int u = 0; u < diff.cols; ++u) {
        peak[l[u]] = std::max<int>(peak[l[u]], d[u]);
        if (d[u] > (fixed ? config.diff_threshold : t[u])) over[l[u]] = 1;
      }
    }
    std::vector<float> level(nc, 256.f);  // 256: dropped
    for (int i = 1; i < nc; ++i) {
      // Hysteresis: the whole candidate (its pixels are ≥ fraction·T(x) already).
      if (over[i]) level[i] = config.sizing == DefectSizing::kHysteresis ? 0.f : static_cast<float>(config.sizing_fraction * peak[i]);
    }
    c.defect_mask.create(diff.size(), CV_8UC1);
    for (int r = 0; r < diff.rows; ++r) {
      const int* l = cand.ptr<int>(r);
      const std::uint8_t* d = diff.ptr<std::uint8_t>(r);
      std::uint8_t* out = c.defect_mask.ptr<std::uint8_t>(r);
      for (int u = 0; u < diff.cols; ++u) out[u] = l[u] && d[u] >= level[l[u]] ? 255 : 0;
    }
  } else {
    if (fixed) {
      cv::threshold(diff, c.defect_mask, config.diff_threshold, 255, cv::THRESH_BINARY);
    } else {
      cv::compare(d32, tmap, c.defect_mask, cv::CMP_GT);
    }
    cv::bitwise_and(c.defect_mask, c.union_mask, c.defect_mask);
  }
  cv::Mat stats, centroids;
  const int n =
      cv::connectedComponentsWithStats(c.defect_mask, c.labels, stats, centroids, 8, CV_32S);
  // Sign test: per region, Σ (blur(A) − blur(R)), and Σ |A − R| over all its pixels and over
  // those in R's glue mask (weighted by |A − R| so that the region's core decides where it lies,
  // not the flanks a sizing rule adds around it).
  std::vector<std::int64_t> signed_sum, abs_sum, abs_in_r;
  std::vector<double> heat_sum;  // Σ (h_A − h_R) per region (heat test)
  if (config.sign_test || heat) {
    signed_sum.assign(static_cast<std::size_t>(n), 0);
    abs_sum.assign(static_cast<std::size_t>(n), 0);
    abs_in_r.assign(static_cast<std::size_t>(n), 0);
    heat_sum.assign(static_cast<std::size_t>(n), 0.0);
    for (int r = 0; r < c.labels.rows; ++r) {
      const int* l = c.labels.ptr<int>(r);
      const std::uint8_t* pa = ab.ptr<std::uint8_t>(r);
      const std::uint8_t* pr = rb.ptr<std::uint8_t>(r);
      const std::uint8_t* mr = mask_r.ptr<std::uint8_t>(r);
      const float* ha = heat ? heat_a.ptr<float>(r) : nullptr;
      const float* hr = heat ? heat_r.ptr<float>(r) : nullptr;
      for (int u = 0; u < c.labels.cols; ++u) {
        if (!l[u]) continue;
        const auto i = static_cast<std::size_t>(l[u]);
        const int d = static_cast<int>(pa[u]) - static_cast<int>(pr[u]);
        signed_sum[i] += d;
        abs_sum[i] += std::abs(d);
        if (mr[u]) abs_in_r[i] += std::abs(d);
        if (heat) heat_sum[i] += static_cast<double>(ha[u]) - static_cast<double>(hr[u]);
      }
    }
  }
  // Drop small regions (and, with the sign test, the inconsistent ones) and renumber 1..k.
  std::vector<int> remap(n, 0);
  int k = 0;
  for (int i = 1; i < n; ++i) {
    const int area = stats.at<int>(i, cv::CC_STAT_AREA);
    if (area < config.min_region_px) continue;
    const auto j = static_cast<std::size_t>(i);
    // Brighter than R: less of the dark material the glue masks hold.
    const bool brighter = config.sign_test || heat ? signed_sum[j] > 0 : false;
    if (config.sign_test) {
      const bool in_mask_r = 2 * abs_in_r[j] >= abs_sum[j];
      if (brighter != in_mask_r) {
        ++c.sign_rejected;
        continue;
      }
    }
    // The dark material is the glue (polarity +1) or the skin (−1: brighter is more glue); less
    // glue must come with more reflected heat.
    const bool less_glue = brighter == (c.heat_polarity > 0);
    if (c.heat_tested && less_glue != (heat_sum[j] > 0)) {
      ++c.heat_rejected;
      continue;
    }
    remap[i] = ++k;
  }
  if (k != n - 1) {
    for (int r = 0; r < c.labels.rows; ++r) {
      int* l = c.labels.ptr<int>(r);
      std::uint8_t* d = c.defect_mask.ptr<std::uint8_t>(r);
      for (int u = 0; u < c.labels.cols; ++u) {
        l[u] = remap[l[u]];
        if (!l[u]) d[u] = 0;
      }
    }
  }
  c.num_regions = k;
  return c;
}

const char* to_string(DefectKind kind) {
  switch (kind) {
    case DefectKind::kMissing: return "missing_glue";
    case DefectKind::kExcess: return "excess_glue";
    case DefectKind::kWeak: return "thin_or_porous";
    case DefectKind::kUnknown: break;
  }
  return "unknown";
}

std::vector<DefectKind> classify_regions(const Comparison& c, const cv::Mat& mask_a,
                                         const cv::Mat& mask_r) {
  if (!c.region_kinds.empty()) return c.region_kinds;
  if (mask_a.size() != c.labels.size() || mask_r.size() != c.labels.size() ||
      mask_a.type() != CV_8UC1 || mask_r.type() != CV_8UC1) {
    throw std::invalid_argument("classify_regions: masks must be CV_8UC1 of the labels' size");
  }
  // Per region: pixels with glue in R only, in A only, in both.
  std::vector<std::array<int, 3>> counts(static_cast<std::size_t>(c.num_regions) + 1, {0, 0, 0});
  for (int v = 0; v < c.labels.rows; ++v) {
    const int* l = c.labels.ptr<int>(v);
    const std::uint8_t* a = mask_a.ptr<std::uint8_t>(v);
    const std::uint8_t* r = mask_r.ptr<std::uint8_t>(v);
    for (int u = 0; u < c.labels.cols; ++u) {
      if (l[u] <= 0 || l[u] > c.num_regions) continue;
      auto& n = counts[static_cast<std::size_t>(l[u])];
      if (r[u] && !a[u]) ++n[0];
      if (a[u] && !r[u]) ++n[1];
      if (a[u] && r[u]) ++n[2];
    }
  }
  std::vector<DefectKind> kinds(counts.size(), DefectKind::kUnknown);
  for (std::size_t k = 1; k < counts.size(); ++k) {
    const auto& n = counts[k];
    const int best = std::max({n[0], n[1], n[2]});
    if (best == 0) continue;
    // With the bead bright (heat_polarity −1) the masks hold the skin: skin in R only is glue
    // in A only.
    const bool bright_bead = c.heat_polarity < 0;
    const DefectKind r_only = bright_bead ? DefectKind::kExcess : DefectKind::kMissing;
    const DefectKind a_only = bright_bead ? DefectKind::kMissing : DefectKind::kExcess;
    kinds[k] = best == n[0] ? r_only : best == n[1] ? a_only : DefectKind::kWeak;
  }
  return kinds;
}

}  // namespace cfrp::thermo
