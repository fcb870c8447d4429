// Glue segmentation, comparison, view geometry and defect regions (thermo/segmentation.h,
// thermo/defects.h) on synthetic images and a flat plate.
#include "thermo/segmentation.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>

#include "geometry/mesh.h"
#include "mapping/surface_projector.h"
#include "thermo/defects.h"
#include "thermo/frequency_choice.h"

namespace cfrp::thermo {
namespace {

double iou(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat i, u;
  cv::bitwise_and(a, b, i);
  cv::bitwise_or(a, b, u);
  return static_cast<double>(cv::countNonZero(i)) / std::max(1, cv::countNonZero(u));
}

// A 640×512 8-bit "phase image": a dark 30 px band (the glue) over a background whose level
// drifts by 60 levels across the image (depth variation), plus noise; flat areas sit above the
// threshold 180 as the phase mapping puts them (PhaseImageConfig::level).
struct BandImage {
  cv::Mat o8, truth, fg;
};
BandImage band_image(int gap_from = -1, int gap_to = -1, double band_depth = 60) {
  BandImage b;
  b.o8.create(512, 640, CV_8UC1);
  b.truth = cv::Mat::zeros(512, 640, CV_8UC1);
  b.fg = cv::Mat::zeros(512, 640, CV_8UC1);
  std::mt19937 rng(5);
  std::normal_distribution<double> n(0, 2.0);
  for (int v = 0; v < 512; ++v) {
    for (int u = 0; u < 640; ++u) {
      const double bg = 190 + 60.0 * u / 639;
      const bool band =
          std::abs(v - 256 - 10 * std::sin(u / 80.0)) < 15 && !(u >= gap_from && u < gap_to);
      b.o8.at<std::uint8_t>(v, u) =
          cv::saturate_cast<std::uint8_t>(bg - (band ? band_depth : 0) + n(rng));
      b.truth.at<std::uint8_t>(v, u) = band ? 255 : 0;
      b.fg.at<std::uint8_t>(v, u) = v > 40 && v < 480 ? 255 : 0;
    }
  }
  cv::bitwise_and(b.truth, b.fg, b.truth);
  return b;
}

TEST(GlueSegmentation, UnsharpMaskFindsTheBandOverADriftingBackgroundWhereOtsuFails) {
  const BandImage b = band_image();
  const cv::Mat usm = segment_glue(b.o8, b.fg);
  GlueSegmentationConfig oc;
  oc.method = GlueThresholdMethod::kOtsu;
  const cv::Mat otsu = segment_glue(b.o8, b.fg, oc);
  const double iou_usm = iou(usm, b.truth), iou_otsu = iou(otsu, b.truth);
  EXPECT_GT(iou_usm, 0.85);
  EXPECT_LT(iou_otsu, 0.6);
  // Nothing outside the foreground.
  cv::Mat outside;
  cv::bitwise_and(usm, ~b.fg, outside);
  EXPECT_EQ(cv::countNonZero(outside), 0);
}

TEST(GlueSegmentation, SmallContoursAreRemoved) {
  cv::Mat o8(200, 200, CV_8UC1, cv::Scalar(200)), fg(200, 200, CV_8UC1, cv::Scalar(255));
  cv::rectangle(o8, cv::Rect(20, 20, 40, 40), cv::Scalar(80), cv::FILLED);    // 1600 px
  cv::rectangle(o8, cv::Rect(140, 140, 12, 12), cv::Scalar(80), cv::FILLED);  // 144 px
  GlueSegmentationConfig c;
  c.median_aperture_px = 1;
  c.usm_kernel_px = 51;
  c.min_contour_area_px = 300;
  const cv::Mat m = segment_glue(o8, fg, c);
  EXPECT_GT(cv::countNonZero(m(cv::Rect(20, 20, 40, 40))), 1400);
  EXPECT_EQ(cv::countNonZero(m(cv::Rect(130, 130, 40, 40))), 0);
  c.min_contour_area_px = 0;
  EXPECT_GT(cv::countNonZero(segment_glue(o8, fg, c)(cv::Rect(130, 130, 40, 40))), 100);
}

TEST(GlueSegmentation, ConfigErrorsAreListed) {
  GlueSegmentationConfig c;
  c.median_aperture_px = 4;
  c.usm_kernel_px = 2;
  c.glue_threshold = 0;
  EXPECT_EQ(c.validate().size(), 3u);
  cv::Mat a(10, 10, CV_8UC1), f(10, 11, CV_8UC1);
  EXPECT_THROW(segment_glue(a, f), std::invalid_argument);
}

TEST(Comparison, FindsTheGapOfTheBandAndNothingElse) {
  const BandImage ref = band_image();
  const BandImage part = band_image(300, 360);  // 60 px of missing glue
  const cv::Mat mr = segment_glue(ref.o8, ref.fg), ma = segment_glue(part.o8, part.fg);
  const Comparison c = compare_with_reference(part.o8, ma, ref.o8, mr, ref.fg);
  ASSERT_EQ(c.num_regions, 1);
  cv::Mat gap;
  cv::bitwise_and(ref.truth, ~part.truth, gap);
  EXPECT_GT(iou(c.defect_mask, gap), 0.7);
  // The union mask holds the reference's band where the part has none.
  EXPECT_GT(cv::countNonZero(c.union_mask & gap), 0.9 * cv::countNonZero(gap));
  // Identical images: no defect.
  const Comparison same = compare_with_reference(ref.o8, mr, ref.o8, mr, ref.fg);
  EXPECT_EQ(same.num_regions, 0);
  EXPECT_EQ(cv::countNonZero(same.defect_mask), 0);
}

// The kind of a region from the glue masks under it: the band's gap is missing glue, a dark
// blob beside the band is excess glue, a stretch of the band with half its contrast (still
// segmented as glue) is thin glue or porosity.
TEST(Comparison, RegionsAreClassifiedByTheGlueMasksUnderThem) {
  const BandImage ref = band_image();
  const cv::Mat mr = segment_glue(ref.o8, ref.fg);
  auto only_kind = [&](const cv::Mat& a8) {
    const cv::Mat ma = segment_glue(a8, ref.fg);
    const Comparison c = compare_with_reference(a8, ma, ref.o8, mr, ref.fg);
    EXPECT_EQ(c.num_regions, 1);
    const std::vector<DefectKind> k = classify_regions(c, ma, mr);
    EXPECT_EQ(k.size(), static_cast<std::size_t>(c.num_regions) + 1);
    return c.num_regions == 1 ? k[1] : DefectKind::kUnknown;
  };
  EXPECT_EQ(only_kind(band_image(300, 360).o8), DefectKind::kMissing);
  cv::Mat excess = ref.o8.clone();
  cv::circle(excess, {450, 150}, 25, cv::Scalar(150), cv::FILLED);  // far from the band
  EXPECT_EQ(only_kind(excess), DefectKind::kExcess);
  cv::Mat weak = ref.o8.clone();
  cv::Mat stretch = weak(cv::Range(230, 282), cv::Range(300, 380));
  cv::Mat band_here = ref.truth(cv::Range(230, 282), cv::Range(300, 380));
  cv::add(stretch, cv::Scalar(30), stretch, band_here);  // the band half as dark there
  EXPECT_EQ(only_kind(weak), DefectKind::kWeak);
  EXPECT_STREQ(to_string(DefectKind::kMissing), "missing_glue");
  EXPECT_STREQ(to_string(DefectKind::kWeak), "thin_or_porous");
  const Comparison none = compare_with_reference(ref.o8, mr, ref.o8, mr, ref.fg);
  EXPECT_THROW(classify_regions(none, cv::Mat(), mr), std::invalid_argument);
}

// A defect of 80 × 40 px blurred like the lateral diffusion (σ 8 px) at a weak and a strong
// contrast: the published threshold rule sizes them very differently, the half-maximum rule
// gives the true size for both.
TEST(Comparison, HalfMaximumSizingDoesNotDependOnTheContrast) {
  const cv::Rect defect(200, 200, 80, 40);
  cv::Mat fg(480, 480, CV_8UC1, cv::Scalar(255));
  cv::Mat r8(480, 480, CV_8UC1, cv::Scalar(200)), all(480, 480, CV_8UC1, cv::Scalar(255));
  ComparisonConfig half;
  half.sign_test = false;  // sizing only: a dark region inside R's glue, which the sign test drops
  half.sizing = DefectSizing::kHalfMaximum;
  half.soft_blur_px = 1;
  ComparisonConfig thr = half;
  thr.sizing = DefectSizing::kThreshold;
  std::vector<double> areas;
  for (double contrast : {40.0, 120.0}) {
    cv::Mat step(480, 480, CV_32FC1, cv::Scalar(0.f));
    step(defect).setTo(contrast);
    cv::GaussianBlur(step, step, cv::Size(0, 0), 8.0);
    cv::Mat a8;
    step.convertTo(a8, CV_8UC1, -1.0, 200.0);
    const Comparison h = compare_with_reference(a8, all, r8, all, fg, half);
    const Comparison t = compare_with_reference(a8, all, r8, all, fg, thr);
    ASSERT_EQ(h.num_regions, 1);
    // Within 10 % of the true area: a blurred rectangle's half-maximum contour rounds its
    // corners (≈ 50 px each at σ = 8 px).
    const double area = cv::countNonZero(h.defect_mask);
    areas.push_back(area);
    EXPECT_NEAR(area, defect.area(), 0.10 * defect.area()) << contrast;
    cv::Mat inside = h.defect_mask(defect);
    EXPECT_GT(cv::countNonZero(inside), 0.9 * defect.area()) << contrast;
    if (contrast > 100) {
      EXPECT_GT(cv::countNonZero(t.defect_mask), 1.4 * defect.area());  // threshold: too big
    } else {
      EXPECT_LT(cv::countNonZero(t.defect_mask), 0.85 * defect.area());  // … too small
    }
  }
  EXPECT_NEAR(areas[0], areas[1], 0.03 * areas[1]);  // the contrast does not matter
  // Below the detection threshold: nothing, whatever the sizing.
  cv::Mat weak(480, 480, CV_8UC1, cv::Scalar(200));
  weak(defect).setTo(180);
  EXPECT_EQ(compare_with_reference(weak, all, r8, all, fg, half).num_regions, 0);
  ComparisonConfig bad;
  bad.sizing_fraction = 0;
  EXPECT_EQ(bad.validate().size(), 1u);
}

// Hysteresis sizing: a detected region extends to fraction · T; a region that never reaches T is
// not made one, however large its sub-threshold area.
TEST(Comparison, HysteresisSizingKeepsTheFlanksOfADetectedRegionOnly) {
  const cv::Rect strong(100, 200, 80, 40), faint(300, 200, 80, 40);
  cv::Mat fg(480, 480, CV_8UC1, cv::Scalar(255));
  cv::Mat r8(480, 480, CV_8UC1, cv::Scalar(200)), all(480, 480, CV_8UC1, cv::Scalar(255));
  cv::Mat step(480, 480, CV_32FC1, cv::Scalar(0.f));
  step(strong).setTo(40.0);
  step(faint).setTo(22.0);  // its blurred peak stays under T = 25
  cv::GaussianBlur(step, step, cv::Size(0, 0), 8.0);
  cv::Mat a8;
  step.convertTo(a8, CV_8UC1, -1.0, 200.0);
  ComparisonConfig thr;
  thr.sign_test = false;  // sizing only: a dark region inside R's glue, which the sign test drops
  thr.soft_blur_px = 1;
  ComparisonConfig hyst = thr;
  hyst.sizing = DefectSizing::kHysteresis;
  hyst.sizing_fraction = 0.5;
  const Comparison t = compare_with_reference(a8, all, r8, all, fg, thr);
  const Comparison h = compare_with_reference(a8, all, r8, all, fg, hyst);
  ASSERT_EQ(t.num_regions, 1);
  ASSERT_EQ(h.num_regions, 1);
  EXPECT_EQ(cv::countNonZero(h.defect_mask(faint)), 0);
  const int at = cv::countNonZero(t.defect_mask), ah = cv::countNonZero(h.defect_mask);
  EXPECT_LT(at, 0.85 * strong.area());
  EXPECT_GT(ah, at);
  // Every pixel of it is ≥ 12.5 levels and connected to the detection; the pixels ≥ 13 are all in.
  cv::Mat d = h.difference, over13;
  cv::threshold(d, over13, 12.5, 255, cv::THRESH_BINARY);
  cv::Mat left = over13(cv::Rect(0, 0, 240, 480));
  EXPECT_EQ(cv::countNonZero(left), cv::countNonZero(h.defect_mask(cv::Rect(0, 0, 240, 480))));
  EXPECT_EQ(cv::countNonZero(h.defect_mask(cv::Rect(240, 0, 240, 480))), 0);
}

// The sign test: glue is dark, so a region brighter than R (less glue) must lie in R's glue
// and a darker one (more glue) outside it. A missing-glue gap and an excess bead beside it pass;
// a dark lobe on the bead (the ring lateral diffusion puts around a defect) and a bright patch
// off the bead are dropped and counted.
TEST(Comparison, TheSignTestKeepsRegionsWhoseSignMatchesWhereTheyLie) {
  const cv::Rect band(0, 200, 480, 60), gap(100, 200, 60, 60), lobe(250, 200, 40, 60);
  const cv::Rect excess(350, 262, 60, 40), bright(100, 330, 60, 40);
  cv::Mat fg(480, 480, CV_8UC1, cv::Scalar(255));
  cv::Mat r8(480, 480, CV_8UC1, cv::Scalar(200)), mask_r(480, 480, CV_8UC1, cv::Scalar(0));
  r8(band).setTo(120);
  mask_r(band).setTo(255);
  cv::Mat a8 = r8.clone(), mask_a = mask_r.clone();
  a8(gap).setTo(200);    // +80, in R's glue: missing glue
  a8(lobe).setTo(80);    // −40, in R's glue: not a glue defect
  a8(excess).setTo(150);  // −50, outside R's glue: excess glue
  a8(bright).setTo(240);  // +40, outside R's glue: not a glue defect
  mask_a(gap).setTo(0);
  mask_a(excess).setTo(255);
  mask_a(bright).setTo(255);
  ComparisonConfig plain;
  plain.soft_blur_px = 1;
  plain.sign_test = false;  // the published rule
  ComparisonConfig signed_cfg = plain;
  signed_cfg.sign_test = true;
  const Comparison p = compare_with_reference(a8, mask_a, r8, mask_r, fg, plain);
  const Comparison c = compare_with_reference(a8, mask_a, r8, mask_r, fg, signed_cfg);
  EXPECT_EQ(p.num_regions, 4);
  EXPECT_EQ(p.sign_rejected, 0);
  ASSERT_EQ(c.num_regions, 2);
  EXPECT_EQ(c.sign_rejected, 2);
  EXPECT_EQ(cv::countNonZero(c.defect_mask(gap)), gap.area());
  EXPECT_EQ(cv::countNonZero(c.defect_mask(excess)), excess.area());
  EXPECT_EQ(cv::countNonZero(c.defect_mask(lobe)), 0);
  EXPECT_EQ(cv::countNonZero(c.defect_mask(bright)), 0);
  EXPECT_EQ(cv::countNonZero(c.defect_mask), gap.area() + excess.area());
  // Labels are renumbered 1…2 with nothing left of the dropped regions.
  double lo = 0, hi = 0;
  cv::minMaxLoc(c.labels, &lo, &hi);
  EXPECT_EQ(hi, 2);
  EXPECT_EQ(cv::countNonZero(c.labels(lobe)), 0);
}

// The heat test: a region brighter than R (less glue) must have more reflected heat than R. A
// gap with more heat passes; a bright patch on the bead with less heat (the phase's ring around
// a defect) is dropped. The polarity comes from R: where its glue mask holds the higher index,
// the same signs are read the other way round.
TEST(Comparison, TheHeatTestKeepsRegionsWhoseHeatIndexAgreesWithTheirPhase) {
  const cv::Rect band(0, 200, 480, 60), gap(100, 200, 60, 60), ring(300, 200, 40, 60);
  cv::Mat fg(480, 480, CV_8UC1, cv::Scalar(255));
  cv::Mat r8(480, 480, CV_8UC1, cv::Scalar(200)), mask_r(480, 480, CV_8UC1, cv::Scalar(0));
  r8(band).setTo(120);
  mask_r(band).setTo(255);
  cv::Mat a8 = r8.clone();
  a8(gap).setTo(200);
  a8(ring).setTo(170);
  cv::Mat heat_r(480, 480, CV_32FC1, cv::Scalar(1.5f));
  heat_r(band).setTo(1.2f);  // glue reflects less
  cv::Mat heat_a = heat_r.clone();
  heat_a(gap) += 0.1;
  heat_a(ring) -= 0.05;
  ComparisonConfig cfg;
  cfg.soft_blur_px = 1;
  const Comparison without = compare_with_reference(a8, mask_r, r8, mask_r, fg, cfg);
  EXPECT_EQ(without.num_regions, 2);
  EXPECT_FALSE(without.heat_tested);
  const Comparison c =
      compare_with_reference(a8, mask_r, r8, mask_r, fg, cfg, {}, {}, heat_a, heat_r);
  EXPECT_TRUE(c.heat_tested);
  EXPECT_EQ(c.heat_polarity, 1);
  ASSERT_EQ(c.num_regions, 1);
  EXPECT_EQ(c.heat_rejected, 1);
  EXPECT_EQ(cv::countNonZero(c.defect_mask(gap)), gap.area());
  EXPECT_EQ(cv::countNonZero(c.defect_mask(ring)), 0);
  // The bead holds the higher index: "brighter" is more glue, so the ring's loss of heat fits
  // and the gap's gain does not.
  cv::Mat flipped_r(480, 480, CV_32FC1, cv::Scalar(1.2f));
  flipped_r(band).setTo(1.5f);
  cv::Mat flipped_a = flipped_r.clone();
  flipped_a(gap) += 0.1;
  flipped_a(ring) -= 0.05;
  const Comparison f =
      compare_with_reference(a8, mask_r, r8, mask_r, fg, cfg, {}, {}, flipped_a, flipped_r);
  EXPECT_EQ(f.heat_polarity, -1);
  ASSERT_EQ(f.num_regions, 1);
  EXPECT_EQ(cv::countNonZero(f.defect_mask(ring)), ring.area());
  // Off: both regions, whatever the indices; indices of another size are refused.
  ComparisonConfig off = cfg;
  off.heat_test = false;
  EXPECT_EQ(compare_with_reference(a8, mask_r, r8, mask_r, fg, off, {}, {}, heat_a, heat_r)
                .num_regions,
            2);
  EXPECT_THROW(compare_with_reference(a8, mask_r, r8, mask_r, fg, cfg, {}, {},
                                      cv::Mat(10, 10, CV_32FC1, cv::Scalar(1.f)), heat_r),
               std::invalid_argument);
}

// A bead under deep skin: its contrast is 20 levels, so its 60 px gap differs from the reference
// by ≈ 20, under the published threshold 25. The reference-contrast threshold (half of the
// reference's own 20) finds the gap and nothing else; where the bead is strong (100 levels) and
// where there is no bead, the threshold is the fixed one.
TEST(Comparison, ReferenceContrastThresholdFindsAWeakBeadsGap) {
  const BandImage ref = band_image(-1, -1, 20);
  const BandImage part = band_image(300, 360, 20);
  ComparisonConfig fixed;
  ComparisonConfig rel;
  rel.threshold = DetectionThreshold::kReferenceContrast;
  EXPECT_EQ(compare_with_reference(part.o8, part.truth, ref.o8, ref.truth, ref.fg, fixed)
                .num_regions,
            0);
  const Comparison c = compare_with_reference(part.o8, part.truth, ref.o8, ref.truth, ref.fg, rel);
  ASSERT_EQ(c.num_regions, 1);
  cv::Mat gap;
  cv::bitwise_and(ref.truth, ~part.truth, gap);
  EXPECT_GT(iou(c.defect_mask, gap), 0.6);
  EXPECT_EQ(compare_with_reference(ref.o8, ref.truth, ref.o8, ref.truth, ref.fg, rel).num_regions,
            0);
  // The map: half the weak bead's blurred contrast (at most 0.5 × 20, at least the floor 8) on
  // it, the fixed 25 on the strong bead and far from any bead.
  const cv::Mat weak = detection_threshold(soft_blur(ref.o8, rel), ref.truth, ref.fg, rel);
  EXPECT_GE(weak.at<float>(256, 320), 8.0f);
  EXPECT_LE(weak.at<float>(256, 320), 10.0f);
  EXPECT_FLOAT_EQ(weak.at<float>(60, 320), 25.0f);  // 190 px from the bead: no glue in view
  const BandImage strong = band_image(-1, -1, 100);  // blurred contrast ≈ 70 > 2 × 25
  const cv::Mat st = detection_threshold(soft_blur(strong.o8, rel), strong.truth, strong.fg, rel);
  EXPECT_FLOAT_EQ(st.at<float>(256, 320), 25.0f);
  ComparisonConfig fixed_map;
  EXPECT_FLOAT_EQ(detection_threshold(soft_blur(ref.o8), ref.truth, ref.fg, fixed_map)
                      .at<float>(256, 320),
                  25.0f);
  ComparisonConfig bad = rel;
  bad.contrast_fraction = 0;
  bad.contrast_window_px = 60;
  bad.min_diff_threshold = -1;
  EXPECT_EQ(bad.validate().size(), 3u);
  EXPECT_THROW(compare_with_reference(part.o8, part.truth, ref.o8, ref.truth, ref.fg, rel, {},
                                      cv::Mat(10, 10, CV_32FC1)),
               std::invalid_argument);
}

TEST(PhaseImage, MedianMapsToTheLevelAndLessLagIsDark) {
  cv::Mat phase(4, 4, CV_32FC1, cv::Scalar(-1.0f)), fg(4, 4, CV_8UC1, cv::Scalar(255));
  phase.at<float>(0, 0) = -0.6f;  // less lag (the glue at 0.04 Hz on the simulated parts)
  phase.at<float>(0, 1) = -3.1f;  // wraps: −3.1 − (−1) = −2.1 rad, more lag → saturates bright
  phase.at<float>(0, 2) = 3.1f;  // wraps: 3.1 + 1 − 2π = −2.18 rad → bright as well
  fg.at<std::uint8_t>(3, 3) = 0;
  const cv::Mat o = phase_to_8bit(phase, fg);
  EXPECT_NEAR(o.at<std::uint8_t>(1, 1), 200, 1);
  EXPECT_NEAR(o.at<std::uint8_t>(0, 0), 140, 1);  // 200 − 150·0.4
  EXPECT_EQ(o.at<std::uint8_t>(0, 1), 255);
  EXPECT_EQ(o.at<std::uint8_t>(0, 2), 255);
  EXPECT_EQ(o.at<std::uint8_t>(3, 3), 200);
  PhaseImageConfig keep;
  keep.invert = false;
  EXPECT_NEAR(phase_to_8bit(phase, fg, keep).at<std::uint8_t>(0, 0), 255, 1);  // 200 + 60
}

// Two candidate bins of a reference view: a glue band (10 % of the view) over a drifting phase;
// bin 0 has the weaker contrast over its noise, bin 1 (the other sign) the stronger.
TEST(FrequencyChoice, PicksTheBinWithTheBestGlueContrastOverNoiseAndItsPolarity) {
  std::mt19937 rng(3);
  auto image = [&](double contrast, double noise) {
    std::normal_distribution<double> n(0, noise);
    cv::Mat p(240, 320, CV_32FC1);
    for (int v = 0; v < p.rows; ++v) {
      for (int u = 0; u < p.cols; ++u) {
        const bool band = std::abs(v - 120 - 8 * std::sin(u / 40.0)) < 12;
        p.at<float>(v, u) = static_cast<float>(-1.0 + 0.2 * u / 319 + (band ? contrast : 0) + n(rng));
      }
    }
    return p;
  };
  cv::Mat fg(240, 320, CV_8UC1, cv::Scalar(255));
  fg(cv::Rect(0, 0, 320, 10)).setTo(0);
  const FrequencyChoice c = choose_frequency({image(0.10, 0.02), image(-0.30, 0.03)}, fg);
  ASSERT_EQ(c.scores.size(), 2u);
  EXPECT_EQ(c.index, 1);
  EXPECT_FALSE(c.invert);  // the glue lags more: already dark without inverting
  EXPECT_GT(c.scores[0].contrast_rad, 0.03);
  EXPECT_LT(c.scores[1].contrast_rad, -0.1);
  EXPECT_NEAR(c.scores[0].noise_rad, 0.02, 0.004);
  EXPECT_NEAR(c.scores[1].noise_rad, 0.03, 0.006);
  EXPECT_NEAR(c.scores[1].glue_fraction, 0.1, 0.04);
  EXPECT_GT(c.scores[1].score, 1.5 * c.scores[0].score);
  EXPECT_THROW(choose_frequency({}, fg), std::invalid_argument);
}

// A 0.2 × 0.2 m plate (two triangles, z = 0, facing +Z) seen straight down from 0.3 m.
geometry::TriangleMesh plate() {
  return geometry::TriangleMesh(
      {{-0.1f, -0.1f, 0.f}, {0.1f, -0.1f, 0.f}, {0.1f, 0.1f, 0.f}, {-0.1f, 0.1f, 0.f}},
      {{0, 1, 2}, {0, 2, 3}});
}

TEST(ViewGeometry, FootprintsSumToTheVisibleAreaAndRegionsAreMeasured) {
  const auto mesh = plate();
  auto proj = mapping::make_surface_projector("raster", mesh);
  geometry::CameraIntrinsics k;
  k.width = 320;
  k.height = 256;
  k.fx = k.fy = 400;
  k.cx = 159.5;
  k.cy = 127.5;
  const geometry::PinholeCamera cam(k);
  // Camera at z = 0.3 looking down (-Z): X right, Y down.
  const geometry::Pose3 T =
      geometry::look_at({0.03, 0.0, 0.3}, {0.03, 0.0, 0.0}, Eigen::Vector3d::UnitX());
  const ViewGeometry g = compute_view_geometry(*proj, cam, T);
  // Footprint of one pixel: (Z/f)² = (0.3/400)² m².
  const double px = std::pow(0.3 / 400, 2);
  EXPECT_NEAR(g.footprint_m2.at<float>(128, 100), px, 1e-3 * px);
  // Image spans 0.24 × 0.192 m centred at x = 0.03; the plate clips x at 0.1: visible
  // [-0.09, 0.1] × [-0.096, 0.096] → minus the partial pixels on the edge.
  const double total = masked_area_m2(g.foreground, g.footprint_m2);
  EXPECT_NEAR(total, 0.19 * 0.192, 0.19 * 0.192 * 0.01);
  // A 40 × 20 px region around the image centre.
  cv::Mat labels = cv::Mat::zeros(256, 320, CV_32SC1);
  labels(cv::Rect(140, 118, 40, 20)).setTo(1);
  const auto regions = measure_regions(labels, 1, g);
  ASSERT_EQ(regions.size(), 1u);
  EXPECT_EQ(regions[0].area_px, 800);
  EXPECT_NEAR(regions[0].area_m2, 800 * px, 1e-3 * 800 * px);
  // Centre of the region: pixel (159.5, 127.5) → the camera's axis point (0.03, 0, 0).
  EXPECT_NEAR(regions[0].centroid_part.x(), 0.03, 1e-5);
  EXPECT_NEAR(std::abs(regions[0].centroid_part.y()), 0.0, 1e-5);
  EXPECT_NEAR(regions[0].centroid_part.z(), 0.0, 1e-6);
  EXPECT_FALSE(regions[0].faces.empty());
}

TEST(GrabCut, BrightPartOnDarkBackground) {
  cv::Mat img(120, 160, CV_8UC1, cv::Scalar(30));
  cv::rectangle(img, cv::Rect(40, 30, 80, 60), cv::Scalar(200), cv::FILLED);
  cv::Mat truth = cv::Mat::zeros(img.size(), CV_8UC1);
  truth(cv::Rect(40, 30, 80, 60)).setTo(255);
  const cv::Mat fg = grabcut_foreground(img, cv::Rect(20, 15, 120, 90));
  EXPECT_GT(iou(fg, truth), 0.95);
  EXPECT_THROW(grabcut_foreground(img, cv::Rect(0, 0, 160, 120)), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::thermo
