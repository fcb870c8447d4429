// The simulated IR cell (sim/ir_cell.h) and the thermography chain on it at a small size:
// 160 × 128 px (same field of view as the 640 × 512 default), 300 frames at 12 Hz (25 s, so
// bin 1 is the evaluation's 0.04 Hz), segmentation apertures scaled by ¼.
#include "sim/ir_cell.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "mapping/surface_projector.h"
#include "thermo/defects.h"
#include "thermo/ppt.h"
#include "thermo/segmentation.h"

namespace cfrp {
namespace {

sim::IrCellConfig small_config() {
  sim::IrCellConfig c;
  c.camera.width = 160;
  c.camera.height = 128;
  c.camera.fx = c.camera.fy = 200;
  c.camera.fps = 12;
  c.camera.frames_after_flash = 300;
  c.keyframes = 20;
  return c;
}

cv::Mat phase_of(const sim::IrViewRenderer& r, const sim::IrCellConfig& c) {
  thermo::PptConfig p;
  p.frame_period_s = 1.0 / c.camera.fps;
  p.num_frames = c.camera.frames_after_flash;
  p.first_frame = r.flash_frame() + 1;
  p.frequencies_hz = {0.04};
  thermo::PptAccumulator acc(p, c.camera.width, c.camera.height);
  cv::Mat f;
  for (int k = 0; k < r.num_frames(); ++k) {
    r.render_frame(k, f);
    EXPECT_TRUE(acc.add_frame(f));
  }
  EXPECT_TRUE(acc.complete());
  return acc.result().phase[0];
}

class IrCellTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    cell_ = new sim::IrCell(small_config());
    sim::GlueDefect missing;
    missing.type = sim::GlueDefectType::kMissing;
    missing.s_m = 0.03;  // view 0 looks at s = 0 (middle of the +X end)
    missing.length_m = 0.04;
    reference_ = new sim::IrPart(cell_->make_part(10, {}));
    defective_ = new sim::IrPart(cell_->make_part(11, {missing}));
  }
  static void TearDownTestSuite() {
    delete defective_;
    delete reference_;
    delete cell_;
  }
  static sim::IrCell* cell_;
  static sim::IrPart* reference_;
  static sim::IrPart* defective_;
};
sim::IrCell* IrCellTest::cell_ = nullptr;
sim::IrPart* IrCellTest::reference_ = nullptr;
sim::IrPart* IrCellTest::defective_ = nullptr;

TEST_F(IrCellTest, PartAndViewpoints) {
  const auto& mesh = cell_->mesh();
  EXPECT_NEAR(mesh.bounds().size().x(), 1.2, 1e-3);
  EXPECT_NEAR(mesh.bounds().size().y(), 0.30, 1e-3);
  EXPECT_GT(mesh.num_faces(), 20000u);
  // Perimeter of the bead line: rounded rectangle 1.156 × 0.256 m, r = 38 mm.
  const double a = 0.578, b = 0.128, r = 0.038;
  EXPECT_NEAR(cell_->perimeter_m(), 4 * (a - r) + 4 * (b - r) + 2 * std::numbers::pi * r, 1e-9);
  // Perimeter coordinates: a point on the bead line at the +Y side, 5 mm outside it.
  const Eigen::Vector2d sn = cell_->perimeter_coords(0.0, b + 0.005);
  EXPECT_NEAR(sn.y(), 0.005, 1e-9);
  EXPECT_NEAR(sn.x(), (b - r) + std::numbers::pi * r / 2 + (a - r), 1e-9);
  // Every view looks straight at the bead from the stand-off and sees the glue.
  for (int v = 0; v < cell_->config().views; v += 4) {
    sim::IrViewRenderer rr(*cell_, *reference_, v, 1);
    const auto& t = rr.truth();
    EXPECT_GT(cv::countNonZero(t.glue), 500) << "view " << v;
    EXPECT_GT(cv::countNonZero(t.foreground), 0.4 * 160 * 128) << "view " << v;
    EXPECT_EQ(cv::countNonZero(t.defect), 0) << "view " << v;
  }
}

TEST_F(IrCellTest, SequenceShape) {
  sim::IrViewRenderer rr(*cell_, *reference_, 0, 1);
  ASSERT_EQ(rr.num_frames(), 5 + 1 + 300);
  cv::Mat f;
  rr.render_frame(0, f);
  const cv::Mat& fg = rr.truth().foreground;
  EXPECT_NEAR(cv::mean(f, fg)[0], 8000, 5);  // ambient
  rr.render_frame(rr.flash_frame(), f);
  EXPECT_EQ(cv::mean(f)[0], 65535);
  rr.render_frame(rr.flash_frame() + 1, f);
  const double early = cv::mean(f, fg)[0] - 8000;
  rr.render_frame(rr.flash_frame() + 120, f);
  const double late = cv::mean(f, fg)[0] - 8000;
  // ~8 K / √(π t) · ε at t = 1/12 s: ≈ 14 K; cooling by ≥ 3× by t = 10 s.
  EXPECT_GT(early, 8000);
  EXPECT_LT(early, 20000);
  EXPECT_LT(late, early / 3);
  EXPECT_GT(late, 0);
}

TEST_F(IrCellTest, GlueContrastSegmentationComparisonAndGeometry) {
  sim::IrViewRenderer rr(*cell_, *reference_, 0, 1);
  sim::IrViewRenderer rd(*cell_, *defective_, 0, 2);
  const auto& tr = rr.truth();
  const auto& td = rd.truth();
  ASSERT_GT(cv::countNonZero(td.defect), 100);
  ASSERT_EQ(td.defect_ids, std::vector<int>{0});
  const cv::Mat pr = phase_of(rr, cell_->config()), pd = phase_of(rd, cell_->config());
  // Phase contrast: glue vs the air-backed flange in the reference (the glue lags less at this
  // bin of the truncated sequence here; docs/thermography.md).
  cv::Mat glue, air;
  cv::erode(tr.glue, glue, cv::Mat::ones(5, 5, CV_8UC1));
  cv::Mat not_glue = ~tr.glue & tr.foreground;
  cv::erode(not_glue, air, cv::Mat::ones(9, 9, CV_8UC1));
  EXPECT_GT(cv::mean(pr, glue)[0], cv::mean(pr, air)[0] + 0.04);
  // The chain: geometry from the reported pose, segmentation, comparison.
  auto proj = mapping::make_surface_projector("raster", cell_->mesh());
  const auto geo =
      thermo::compute_view_geometry(*proj, cell_->camera(), cell_->reported_view_pose(0, 3));
  cv::Mat fg_diff;
  cv::bitwise_xor(geo.foreground, tr.foreground, fg_diff);
  EXPECT_LT(cv::countNonZero(fg_diff), 0.01 * cv::countNonZero(tr.foreground));
  thermo::GlueSegmentationConfig sc;
  sc.median_aperture_px = 3;
  sc.usm_kernel_px = 25;
  sc.min_contour_area_px = 10;
  thermo::ComparisonConfig cc;
  cc.soft_blur_px = 7;
  cc.min_region_px = 4;
  const cv::Mat r8 = thermo::phase_to_8bit(pr, geo.foreground);
  const cv::Mat d8 = thermo::phase_to_8bit(pd, geo.foreground);
  const cv::Mat mr = thermo::segment_glue(r8, geo.foreground, sc);
  const cv::Mat md = thermo::segment_glue(d8, geo.foreground, sc);
  cv::Mat inter;
  cv::bitwise_and(mr, tr.glue, inter);
  EXPECT_GT(cv::countNonZero(inter), 0.7 * cv::countNonZero(tr.glue));
  // Comparison: little is flagged outside the true defect at this coarse size (the part-to-part
  // variation of the bead, the emissivity, heating and noise differences mostly stay under the
  // threshold). The
  // missing glue itself is NOT reliably found at 0.04 Hz on this cell (its phase contrast is
  // ≈ 0.07 rad here, 10 levels < 25): a measured limitation, docs/thermography.md.
  const auto c = thermo::compare_with_reference(d8, md, r8, mr, geo.foreground, cc);
  cv::Mat fp;
  cv::bitwise_and(c.defect_mask, ~td.defect, fp);
  EXPECT_LT(cv::countNonZero(fp), 0.05 * cv::countNonZero(c.union_mask));  // measured 3.4 %
  const auto regions = thermo::measure_regions(c.labels, c.num_regions, geo);
  EXPECT_EQ(static_cast<int>(regions.size()), c.num_regions);
  // The sim's footprints and thermo's agree where both are defined.
  EXPECT_NEAR(thermo::masked_area_m2(tr.foreground, tr.footprint_m2),
              thermo::masked_area_m2(geo.foreground, geo.footprint_m2),
              0.01 * thermo::masked_area_m2(tr.foreground, tr.footprint_m2));
}

TEST(IrCellConfig, ValidateListsProblems) {
  sim::IrCellConfig c;
  c.views = 0;
  c.keyframes = 2;
  c.camera.width = 4;
  EXPECT_EQ(c.validate().size(), 3u);
  EXPECT_THROW(sim::IrCell{c}, std::invalid_argument);
}

}  // namespace
}  // namespace cfrp
