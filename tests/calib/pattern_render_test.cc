#include "sim/pattern_render.h"

#include <gtest/gtest.h>

#include "calib/pattern.h"

namespace cfrp::sim {
namespace {

// The product's detector on the simulator's images finds the true corners (sub-pixel).
TEST(PatternRender, DetectedCornersMatchTruth) {
  const geometry::PinholeCamera cam(
      {800, 400, 1000, 1000, 399.5, 199.5, {-0.08, 0.01, 0.0005, -0.0003, 0}});
  const PatternRenderer r(cam);
  PatternTarget t;
  t.cols = 8;
  t.rows = 5;
  t.spacing_m = 0.015;
  const geometry::Pose3 T_pattern_camera =
      geometry::look_at({0.03, 0.02, -0.42}, {0.05, 0.03, 0}, {1, 0.1, 0});
  const geometry::Pose3 T_camera_pattern = T_pattern_camera.inverse();
  const cv::Mat img = r.render(T_camera_pattern, t, {}, 1);
  ASSERT_EQ(img.cols, 800);
  const auto det = calib::detect_pattern(img, {calib::PatternKind::kChessboard, 8, 5, 0.015});
  ASSERT_TRUE(det);
  const auto truth = r.project_points(T_camera_pattern, t);
  double worst = 0, sum = 0;
  for (std::size_t i = 0; i < truth.size(); ++i) {
    const double e = ((*det)[i] - *truth[i]).norm();
    worst = std::max(worst, e);
    sum += e * e;
  }
  EXPECT_LT(std::sqrt(sum / static_cast<double>(truth.size())), 0.1);
  EXPECT_LT(worst, 0.25);
  // Out of view: not found.
  const geometry::Pose3 away = geometry::look_at({0.6, 0.02, -0.42}, {0.6, 0.03, 0}, {1, 0, 0});
  EXPECT_FALSE(calib::detect_pattern(r.render(away.inverse(), t, {}, 2),
                                     {calib::PatternKind::kChessboard, 8, 5, 0.015}));
}

TEST(PatternRender, CirclesDetected) {
  const geometry::PinholeCamera cam({800, 400, 1000, 1000, 399.5, 199.5, {}});
  const PatternRenderer r(cam);
  PatternTarget t;
  t.kind = PatternTargetKind::kAsymmetricCircles;
  t.cols = 4;
  t.rows = 11;
  t.spacing_m = 0.008;
  const geometry::Pose3 T_pattern_camera =
      geometry::look_at({0.028, 0.04, -0.35}, {0.028, 0.04, 0}, {0, 1, 0});
  const auto det = calib::detect_pattern(r.render(T_pattern_camera.inverse(), t, {}, 3),
                                         {calib::PatternKind::kAsymmetricCircles, 4, 11, 0.008});
  ASSERT_TRUE(det);
  const auto truth = r.project_points(T_pattern_camera.inverse(), t);
  for (std::size_t i = 0; i < truth.size(); ++i)
    EXPECT_LT(((*det)[i] - *truth[i]).norm(), 0.3) << i;
}

}  // namespace
}  // namespace cfrp::sim
