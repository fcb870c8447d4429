#include "calib/intrinsics.h"

#include <gtest/gtest.h>

#include <random>

#include "calib/pattern.h"
#include "sim/pattern_render.h"

namespace cfrp::calib {
namespace {

using Eigen::Vector3d;
using geometry::Pose3;

geometry::CameraIntrinsics truth() {
  return {640, 480, 620.0, 618.0, 322.0, 236.0, {-0.15, 0.06, 0.0005, -0.0003, 0.0}};
}

// Views of the target from random poses around it, rendered and detected.
std::vector<IntrinsicsView> rendered_views(const sim::PatternTarget& t, const PatternSpec& spec,
                                           int n, std::uint64_t seed, int* rendered = nullptr) {
  const geometry::PinholeCamera cam(truth());
  const sim::PatternRenderer r(cam);
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  Vector3d c = Vector3d::Zero();
  for (const auto& p : t.points()) c += p;
  c /= static_cast<double>(t.points().size());
  std::vector<IntrinsicsView> views;
  int tries = 0;
  while (static_cast<int>(views.size()) < n && tries++ < 20 * n) {
    const Vector3d dir = Vector3d(0.5 * u(rng), 0.5 * u(rng), -1).normalized();
    const Vector3d eye = c + (0.30 + 0.08 * u(rng)) * dir;
    const Vector3d look = c + Vector3d(0.04 * u(rng), 0.03 * u(rng), 0);
    const double roll = 0.4 * u(rng);
    const Pose3 T_pattern_camera =
        geometry::look_at(eye, look, Vector3d(std::cos(roll), std::sin(roll), 0));
    const cv::Mat img = r.render(T_pattern_camera.inverse(), t, {}, rng());
    auto corners = detect_pattern(img, spec);
    if (!corners) continue;
    views.push_back({"v" + std::to_string(views.size()), *corners});
  }
  if (rendered) *rendered = tries;
  return views;
}

TEST(Intrinsics, ChessboardRenderedRecoversCamera) {
  sim::PatternTarget t;
  t.cols = 9;
  t.rows = 6;
  t.spacing_m = 0.02;
  const PatternSpec spec{PatternKind::kChessboard, 9, 6, 0.02};
  auto views = rendered_views(t, spec, 12, 1);
  ASSERT_GE(views.size(), 10u);
  IntrinsicsOptions o;
  o.pattern = spec;
  o.width = 640;
  o.height = 480;
  const auto r = calibrate_intrinsics(views, o);
  EXPECT_LT(r.rms_px, 0.3);
  EXPECT_EQ(r.used_views, static_cast<int>(views.size()));
  EXPECT_NEAR(r.intrinsics.fx, truth().fx, 0.01 * truth().fx);
  EXPECT_NEAR(r.intrinsics.fy, truth().fy, 0.01 * truth().fy);
  EXPECT_NEAR(r.intrinsics.cx, truth().cx, 5.0);
  EXPECT_NEAR(r.intrinsics.distortion.k1, truth().distortion.k1, 0.03);
  for (const auto& v : r.views) EXPECT_LT(v.rms_px, 0.5) << v.id;
}

TEST(Intrinsics, AsymmetricCirclesRenderedRecoversCamera) {
  sim::PatternTarget t;
  t.kind = sim::PatternTargetKind::kAsymmetricCircles;
  t.cols = 4;
  t.rows = 11;
  t.spacing_m = 0.01;
  const PatternSpec spec{PatternKind::kAsymmetricCircles, 4, 11, 0.01};
  auto views = rendered_views(t, spec, 10, 2);
  ASSERT_GE(views.size(), 8u);
  IntrinsicsOptions o;
  o.pattern = spec;
  o.width = 640;
  o.height = 480;
  const auto r = calibrate_intrinsics(views, o);
  EXPECT_LT(r.rms_px, 0.3);
  EXPECT_NEAR(r.intrinsics.fx, truth().fx, 0.015 * truth().fx);
}

TEST(Intrinsics, RejectsABadView) {
  sim::PatternTarget t;
  t.cols = 9;
  t.rows = 6;
  t.spacing_m = 0.02;
  const PatternSpec spec{PatternKind::kChessboard, 9, 6, 0.02};
  auto views = rendered_views(t, spec, 10, 3);
  ASSERT_GE(views.size(), 8u);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> g(0, 4.0);
  for (auto& c : views[2].corners) c += Eigen::Vector2d(g(rng), g(rng));  // a smeared view
  views.push_back({"missing", {}});
  IntrinsicsOptions o;
  o.pattern = spec;
  o.width = 640;
  o.height = 480;
  const auto r = calibrate_intrinsics(views, o);
  EXPECT_FALSE(r.views[2].used);
  EXPECT_NE(r.views[2].note.find("rejected"), std::string::npos);
  EXPECT_GT(r.views[2].rms_px, 2.0);
  EXPECT_FALSE(r.views.back().found);
  EXPECT_EQ(r.used_views, static_cast<int>(views.size()) - 2);
  EXPECT_LT(r.rms_px, 0.3);
}

TEST(Intrinsics, TooFewViewsIsAnError) {
  IntrinsicsOptions o;
  o.pattern = {PatternKind::kChessboard, 9, 6, 0.02};
  o.width = 640;
  o.height = 480;
  std::vector<IntrinsicsView> views{{"a", {}}, {"b", {}}};
  try {
    calibrate_intrinsics(views, o);
    FAIL() << "no error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("only 0 usable views"), std::string::npos) << e.what();
  }
  o.width = 0;
  EXPECT_THROW(calibrate_intrinsics(views, o), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::calib
