// thermo::compare_gated (thermo/gated_comparison.h) on synthetic gate images: a bead under the
// skin whose reflected heat builds up and spreads sideways with the time after the flash.
#include "thermo/gated_comparison.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <vector>

namespace cfrp::thermo {
namespace {

constexpr int kW = 240, kH = 160;
constexpr double kDt = 0.01;  // 100 Hz

// Interface map: 1 = air-backed skin (reflects), 0 = glue. A horizontal bead of rows 70 … 89.
cv::Mat bead(int first_row = 70, int rows = 20) {
  cv::Mat m(kH, kW, CV_32FC1, cv::Scalar(1.f));
  m.rowRange(first_row, first_row + rows).setTo(0.f);
  return m;
}

// h_g of a part: 1 + a(t) · blur_σ(t)(interface), a(t) = exp(−τ / t) (the interface shows at
// t ≈ τ; a thicker skin, τ · s²), σ² = 2 α t in px² (lateral diffusion), 0.2 % noise.
// `along`: the blur along x (the bead) over the blur across it (an anisotropic composite).
std::vector<cv::Mat> gate_images(const cv::Mat& interface, const GateSpec& spec, double tau_s,
                                 std::uint64_t seed, double along = 1.0) {
  cv::RNG rng(seed);
  std::vector<cv::Mat> out;
  for (double t : spec.mean_times_s(kDt)) {
    cv::Mat blurred;
    const double sigma = std::sqrt(2.0 * 12.0 * t);  // α = 12 px²/s
    cv::GaussianBlur(interface, blurred, cv::Size(0, 0), along * sigma, sigma,
                     cv::BORDER_REPLICATE);
    cv::Mat noise(kH, kW, CV_32FC1);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, 0.002);
    out.push_back(1.0 + std::exp(-tau_s / t) * blurred + noise);
  }
  return out;
}

struct Fixture {
  GateSpec spec{0.1, 1.5, 9};
  cv::Mat fg = cv::Mat(kH, kW, CV_8UC1, cv::Scalar(255));
  cv::Mat glue = bead() < 0.5f;
  std::vector<double> times = spec.mean_times_s(kDt);
};

// The defect areas (px) of A against R with the defaults (`relative`: sized against R's bead,
// and to A's own bead where A shows it) and with `other` (`plain_px`); each comparison must find
// one region.
struct Areas {
  Comparison relative;
  double relative_px = 0, plain_px = 0;
};
Areas areas_against(const std::vector<cv::Mat>& a, const std::vector<cv::Mat>& r,
                    const Fixture& f, const GatedComparisonConfig& other) {
  Areas out;
  out.relative = compare_gated(a, r, f.times, f.fg, f.glue, f.glue);
  const Comparison c0 = compare_gated(a, r, f.times, f.fg, f.glue, f.glue, other);
  EXPECT_EQ(out.relative.num_regions, 1);
  EXPECT_EQ(c0.num_regions, 1);
  out.relative_px = cv::countNonZero(out.relative.defect_mask);
  out.plain_px = cv::countNonZero(c0.defect_mask);
  return out;
}
// The same against bead_relative = false.
Areas areas_with_and_without_bead(const std::vector<cv::Mat>& a, const std::vector<cv::Mat>& r,
                                  const Fixture& f) {
  GatedComparisonConfig plain;
  plain.bead_relative = false;
  return areas_against(a, r, f, plain);
}
// The same against fit_a_bands = false (sized against R's bead alone).
Areas areas_with_and_without_a_bands(const std::vector<cv::Mat>& a, const std::vector<cv::Mat>& r,
                                     const Fixture& f) {
  GatedComparisonConfig r_only;
  r_only.fit_a_bands = false;
  return areas_against(a, r, f, r_only);
}

TEST(GatedComparison, SizesAMissingStretchOfTheBeadAtItsTrueArea) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 1);
  cv::Mat with_gap = bead();
  with_gap(cv::Rect(90, 70, 50, 20)).setTo(1.f);  // 50 × 20 px of glue missing
  const std::vector<cv::Mat> a = gate_images(with_gap, f.spec, 0.6, 2);
  GatedDiagnostics diag;
  const Comparison c = compare_gated(a, r, f.times, f.fg, f.glue, f.glue, {}, &diag);
  ASSERT_EQ(c.num_regions, 1);
  const double area = cv::countNonZero(c.defect_mask);
  EXPECT_NEAR(area, 1000.0, 150.0);
  // The region lies on the gap, and was sized at an earlier (sharper) gate than it was found.
  EXPECT_EQ(c.defect_mask.at<std::uint8_t>(80, 115), 255);
  EXPECT_EQ(c.defect_mask.at<std::uint8_t>(80, 60), 0);
  // More reflected heat than R, by about the bead's own contrast: missing glue.
  ASSERT_EQ(c.region_kinds.size(), 2u);
  EXPECT_EQ(c.region_kinds[1], DefectKind::kMissing);
  EXPECT_EQ(classify_regions(c, f.glue, f.glue)[1], DefectKind::kMissing);
  ASSERT_EQ(diag.regions.size(), 1u);
  EXPECT_LT(diag.regions[0].sizing_gate, diag.detection_gate);
}

TEST(GatedComparison, AStretchThatRunsOutOfTheImageEndsWhereItDoesInView) {
  // 6 columns of a missing stretch in view at the right edge, under a skin that shows late
  // (sized at a blur σ ≈ 5 px); beyond the edge the images continue it (the blur replicates the
  // border). Its plateau is not in view: the half of the local maximum at the edge put its end
  // 2 columns out (160 px for 120).
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 3.0, 1);
  cv::Mat cut = bead();
  cut(cv::Rect(kW - 6, 70, 6, 20)).setTo(1.f);
  const std::vector<cv::Mat> a = gate_images(cut, f.spec, 3.0, 2);
  const Comparison c = compare_gated(a, r, f.times, f.fg, f.glue, f.glue);
  ASSERT_EQ(c.num_regions, 1);
  ASSERT_EQ(c.region_kinds.size(), 2u);
  EXPECT_EQ(c.region_kinds[1], DefectKind::kMissing);
  EXPECT_NEAR(cv::countNonZero(c.defect_mask), 120.0, 25.0);
  EXPECT_EQ(c.defect_mask.at<std::uint8_t>(80, kW - 1), 255);
}

TEST(GatedComparison, AShortMissingStretchEndsWhereItDoesWhenTheBlurAlongTheBeadIsLarger) {
  // 30 columns of a missing stretch under a skin that shows late, the lateral diffusion along
  // the bead 1.6 times that across it (2.56 × the diffusivity). R's bead edge gives the blur
  // across; half of the local maximum within twice that put both ends too far out (+13 %).
  // The blurred box fitted along the bead, with its own blur, puts them at the stretch's ends;
  // where the blur is the same both ways, both rules are right.
  Fixture f;
  GatedComparisonConfig local;
  local.fit_missing_ends = false;
  cv::Mat gap = bead();
  gap(cv::Rect(100, 70, 30, 20)).setTo(1.f);  // 600 px
  for (double along : {1.6, 1.0}) {
    SCOPED_TRACE(along);
    const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 3.0, 1, along);
    const std::vector<cv::Mat> a = gate_images(gap, f.spec, 3.0, 2, along);
    const Comparison c = compare_gated(a, r, f.times, f.fg, f.glue, f.glue);
    const Comparison c0 = compare_gated(a, r, f.times, f.fg, f.glue, f.glue, local);
    ASSERT_EQ(c.num_regions, 1);
    ASSERT_EQ(c0.num_regions, 1);
    ASSERT_EQ(c.region_kinds.size(), 2u);
    EXPECT_EQ(c.region_kinds[1], DefectKind::kMissing);
    EXPECT_NEAR(cv::countNonZero(c.defect_mask), 600.0, 30.0);
    if (along > 1) {
      EXPECT_GT(cv::countNonZero(c0.defect_mask), 650);
    } else {
      EXPECT_NEAR(cv::countNonZero(c0.defect_mask), 600.0, 45.0);
    }
  }
}

TEST(GatedComparison, AThickerSkinOrAnotherNoiseDrawIsNotADefect) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 3);
  // The same part type with 4 % more skin: every interface shows later (τ · 1.04²).
  const std::vector<cv::Mat> thicker = gate_images(bead(), f.spec, 0.6 * 1.04 * 1.04, 4);
  GatedDiagnostics diag;
  const Comparison c = compare_gated(thicker, r, f.times, f.fg, f.glue, f.glue, {}, &diag);
  EXPECT_EQ(c.num_regions, 0);
  // The fit took the skin scale (here k1 and k2 are collinear: the model's log h and its time
  // derivative are both ∝ the blurred interface).
  ASSERT_GE(diag.detection_gate, 0);
  const auto gd = static_cast<std::size_t>(diag.detection_gate);
  EXPECT_GT(std::abs(diag.k1[gd]) + std::abs(diag.k2[gd]), 0.01);
  const Comparison same =
      compare_gated(gate_images(bead(), f.spec, 0.6, 5), r, f.times, f.fg, f.glue, f.glue);
  EXPECT_EQ(same.num_regions, 0);
}

TEST(GatedComparison, ExcessGlueBesideTheBeadHasTheOtherSignAndIsFound) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 6);
  cv::Mat wider = bead();
  wider(cv::Rect(60, 90, 80, 12)).setTo(0.f);  // glue 12 px beyond the bead's edge
  const Comparison c =
      compare_gated(gate_images(wider, f.spec, 0.6, 7), r, f.times, f.fg, f.glue, f.glue);
  ASSERT_EQ(c.num_regions, 1);
  EXPECT_NEAR(cv::countNonZero(c.defect_mask), 960.0, 200.0);
  EXPECT_EQ(c.defect_mask.at<std::uint8_t>(96, 100), 255);
  ASSERT_EQ(c.region_kinds.size(), 2u);
  EXPECT_EQ(c.region_kinds[1], DefectKind::kExcess);
}

TEST(GatedComparison, OutlinesRsBeadFromItsGates) {
  Fixture f;
  // (The image is 160 rows: a neighbourhood of σ 20 px, not the 40 px of a 640 × 512 view, so
  // that R's trough is flat again before the image's border.)
  GatedComparisonConfig config;
  config.bead_scale_px = 20;
  const GatedReference ref =
      prepare_gated_reference(gate_images(bead(), f.spec, 0.6, 9), f.times, config);
  ASSERT_EQ(ref.bead.size(), f.fg.size());
  // The bead's width (20 rows) within a pixel at each edge, along its whole length.
  for (int c = 20; c < kW - 20; c += 20) {
    const int rows = cv::countNonZero(ref.bead.col(c));
    EXPECT_NEAR(rows, 20, 3) << "column " << c;
    EXPECT_EQ(ref.bead.at<std::uint8_t>(80, c), 255);
    EXPECT_EQ(ref.bead.at<std::uint8_t>(60, c), 0);
    EXPECT_EQ(ref.bead.at<std::uint8_t>(100, c), 0);
  }
  // Across it: vertical.
  EXPECT_GT(std::abs(ref.across.at<cv::Vec2f>(80, 120)[1]), 0.95f);
  // The blur of its edge per gate: σ = √(2 α t) (α = 12 px²/s) within 20 % where it is
  // between the half-size pixel's own blur and half the bead's half-width; growing with t.
  ASSERT_EQ(ref.blur_px.size(), f.times.size());
  for (std::size_t i = 2; i <= 5; ++i) {
    const double sigma = std::sqrt(24.0 * f.times[i]);
    EXPECT_NEAR(ref.blur_px[i], sigma, 0.2 * sigma) << "gate " << i;
  }
  for (std::size_t i = 2; i < f.times.size(); ++i) EXPECT_GT(ref.blur_px[i], ref.blur_px[i - 1]);
}

TEST(GatedComparison, APorousStretchIsSizedAcrossTheWholeBead) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 10);
  // 50 px of the bead with air pores of radius 1–2 px (smaller than the blur of the gates that
  // show them, as in the simulated IR cell), drawn as the cell draws them: uniform over the
  // stretch until their areas sum to 0.45 of it (a void fraction of ≈ 0.35).
  cv::Mat porous = bead();
  cv::RNG rng(11);
  for (double covered = 0; covered < 0.45 * 50 * 20;) {
    const int radius = rng.uniform(1, 3);
    cv::circle(porous, cv::Point(rng.uniform(90, 140), rng.uniform(70, 90)), radius,
               cv::Scalar(1.f), cv::FILLED);
    covered += CV_PI * radius * radius;
  }
  porous.colRange(0, 90).setTo(0.f, bead().colRange(0, 90) < 0.5f);  // (nothing outside)
  porous.colRange(140, kW).setTo(0.f, bead().colRange(140, kW) < 0.5f);
  const Areas s = areas_with_and_without_bead(gate_images(porous, f.spec, 0.6, 12), r, f);
  ASSERT_EQ(s.relative.num_regions, 1);
  // The stretch is 50 × 20 px: against R's bead its whole width; by its signal alone, the
  // pores' blurred cores.
  EXPECT_NEAR(s.relative_px, 1000.0, 150.0);
  EXPECT_LT(s.plain_px, s.relative_px);
  EXPECT_EQ(s.relative.region_kinds[1], DefectKind::kWeak);
}

TEST(GatedComparison, APorousStretchWithAGapBetweenItsPoresIsOneRegion) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 10);
  // 60 px of the bead, porous at both ends (columns 90 … 116 and 124 … 149, void fraction ≈ 0.5)
  // with 8 px of whole glue between: the detection, blurred, sees one stretch; the sharper
  // sizing gate sees two.
  cv::Mat porous = bead();
  cv::RNG rng(21);
  for (const auto& [c0, c1] : {std::pair{90, 116}, std::pair{124, 149}}) {
    for (double covered = 0; covered < 0.6 * (c1 - c0) * 20;) {
      const int radius = rng.uniform(1, 3);
      cv::circle(porous, cv::Point(rng.uniform(c0 + radius, c1 - radius), rng.uniform(70, 90)),
                 radius, cv::Scalar(1.f), cv::FILLED);
      covered += CV_PI * radius * radius;
    }
  }
  const Comparison c = compare_gated(gate_images(porous, f.spec, 0.6, 22), r, f.times, f.fg,
                                     f.glue, f.glue);
  ASSERT_EQ(c.num_regions, 1);
  // Along the bead's middle row, every column of the stretch's inner part is in the region,
  // the gap too.
  for (int col = 95; col < 145; ++col) {
    EXPECT_NE(c.defect_mask.at<std::uint8_t>(80, col), 0) << "column " << col;
  }
  EXPECT_NEAR(cv::countNonZero(c.defect_mask), 1200.0, 200.0);
}

TEST(GatedComparison, ExcessGlueIsSizedLessItsSpillOntoTheBead) {
  Fixture f;
  f.spec = GateSpec{0.4, 1.5, 8};  // the earliest gate already blurs by σ ≈ 3.5 px
  f.times = f.spec.mean_times_s(kDt);
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 1.5, 13);
  cv::Mat wider = bead();
  wider(cv::Rect(60, 90, 80, 6)).setTo(0.f);  // a narrow strip: 6 px beyond the bead's edge
  const Areas s = areas_with_and_without_bead(gate_images(wider, f.spec, 1.5, 14), r, f);
  ASSERT_EQ(s.relative.num_regions, 1);
  EXPECT_NEAR(s.relative_px, 480.0, 100.0);
  EXPECT_GT(s.plain_px, s.relative_px + 100);  // half of the blurred peak spreads both ways
  EXPECT_EQ(s.relative.defect_mask.at<std::uint8_t>(80, 100), 0);  // nothing on the bead
  EXPECT_EQ(s.relative.region_kinds[1], DefectKind::kExcess);
}

// The part's own bead differs from R's (its width about the same path): A's band, fitted on
// the same chords across the bead as R's, tells where A's bead is. One region of `kind`, its
// area within `tol` of the true `px`, and nearer to it by more than `tol` than R's bead alone.
void expect_the_parts_own_area(const Areas& s, DefectKind kind, double px, double tol) {
  ASSERT_EQ(s.relative.num_regions, 1);
  EXPECT_EQ(s.relative.region_kinds[1], kind);
  EXPECT_NEAR(s.relative_px, px, tol);
  EXPECT_LT(std::abs(s.relative_px - px) + tol, std::abs(s.plain_px - px));
}

TEST(GatedComparison, AnExcessStripBeginsAtTheEdgeOfTheSamePartsBead) {
  Fixture f;
  f.spec = GateSpec{0.4, 1.5, 8};
  f.times = f.spec.mean_times_s(kDt);
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 1.5, 13);
  // A's bead is rows 71 … 88 (R's 70 … 89); its excess strip, 10 px beyond A's edge, rows
  // 89 … 98 over 80 columns: 800 px, of which 720 lie beyond R's edge (sized against R's bead
  // alone: 705 px).
  cv::Mat a = bead(71, 18);
  a(cv::Rect(60, 89, 80, 10)).setTo(0.f);
  expect_the_parts_own_area(areas_with_and_without_a_bands(gate_images(a, f.spec, 1.5, 14), r, f),
                            DefectKind::kExcess, 800.0, 40.0);
}

TEST(GatedComparison, AThinStretchFillsTheSamePartsBead) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 10);
  // Where A's bead is thin glue, which reflects half of what air does, over 60 columns, it is
  // rows 69 … 90 (R's 70 … 89): 60 × 22 = 1320 px, of which 1200 lie on R's bead (sized against
  // R's bead alone: 1200 px).
  cv::Mat a = bead();
  a(cv::Rect(90, 69, 60, 22)).setTo(0.5f);
  expect_the_parts_own_area(areas_with_and_without_a_bands(gate_images(a, f.spec, 0.6, 12), r, f),
                            DefectKind::kWeak, 1320.0, 60.0);
}

TEST(GatedComparison, RejectsMismatchedInputsAndBadConfigs) {
  Fixture f;
  const std::vector<cv::Mat> r = gate_images(bead(), f.spec, 0.6, 8);
  std::vector<cv::Mat> fewer(r.begin(), r.end() - 1);
  EXPECT_THROW(compare_gated(fewer, r, f.times, f.fg, f.glue, f.glue), std::invalid_argument);
  std::vector<double> bad_times = f.times;
  bad_times[0] = 0;
  EXPECT_THROW(compare_gated(r, r, bad_times, f.fg, f.glue, f.glue), std::invalid_argument);
  std::vector<cv::Mat> small = r;
  small[2] = cv::Mat(10, 10, CV_32FC1, cv::Scalar(1.f));
  EXPECT_THROW(compare_gated(small, r, f.times, f.fg, f.glue, f.glue), std::invalid_argument);
  GatedComparisonConfig bad;
  bad.work_scale = 3;
  bad.size_fraction = 0;
  EXPECT_EQ(bad.validate().size(), 2u);
  EXPECT_THROW(compare_gated(r, r, f.times, f.fg, f.glue, f.glue, bad), std::invalid_argument);
  EXPECT_STREQ(to_string(ComparisonMethod::kGated), "gated");
  EXPECT_STREQ(to_string(ComparisonMethod::kPhase), "phase");
}

TEST(GateSpec, GatesAreConsecutiveLogSpacedAndValidated) {
  const GateSpec spec{0.2, 1.5, 6};
  const std::vector<TimeGate> g = spec.gates(1.0 / 60);
  ASSERT_EQ(g.size(), 6u);
  EXPECT_EQ(g[0].first, 12);  // 0.2 s at 60 Hz
  for (std::size_t i = 1; i < g.size(); ++i) {
    EXPECT_EQ(g[i].first, g[i - 1].last + 1);
    const double len0 = g[i - 1].last - g[i - 1].first + 1, len1 = g[i].last - g[i].first + 1;
    EXPECT_NEAR(len1 / len0, 1.5, 0.2);
  }
  const std::vector<double> t = spec.mean_times_s(1.0 / 60);
  EXPECT_NEAR(t[0], 0.5 * (12 + 17) / 60.0, 1e-12);
  EXPECT_EQ((GateSpec{0, 1.5, 3}.validate().size()), 1u);
  EXPECT_EQ((GateSpec{0.1, 1.0, 0}.validate().size()), 2u);
  EXPECT_TRUE(log_spaced_gates(0.1, 0.5, 3, 0.01).empty());
}

}  // namespace
}  // namespace cfrp::thermo
