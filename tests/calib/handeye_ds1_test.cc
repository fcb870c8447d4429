// The real hand-eye dataset DS1 (../shared/data/handeye-ds1 or $CFRP_DATA_DIR/handeye-ds1): 88
// images of a fixed 8×6-corner chessboard (28.5 mm) and the robot poses (mm). No ground truth:
// the checks are the pose-direction detection, the reprojection RMS after refinement and the
// agreement with OpenCV's robot-world/hand-eye solver on the same detections.
//
// The peers' figure (Caliban, ~1.40 px) is Ceres's sqrt(2·cost / (n_residuals − p)): per image
// coordinate. Ours is compared in that convention (rms_per_coordinate_px); rms_px is per corner
// (OpenCV's calibrateCamera convention), ≈ √2 larger for the same fit.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "calib/hand_eye.h"
#include "calib/intrinsics.h"
#include "calib/pattern.h"

namespace cfrp::calib {
namespace {

namespace fs = std::filesystem;

std::optional<fs::path> dataset() {
  std::vector<fs::path> dirs;
  if (const char* d = std::getenv("CFRP_DATA_DIR")) dirs.push_back(fs::path(d) / "handeye-ds1");
  dirs.push_back(fs::path(CFRP_SOURCE_DIR) / ".." / "shared" / "data" / "handeye-ds1");
  for (const auto& d : dirs)
    if (fs::exists(d / "robot_cali.txt")) return d;
  return std::nullopt;
}

TEST(HandEyeDs1, ConventionRmsAndAgreementWithOpenCv) {
  const auto dir = dataset();
  if (!dir) GTEST_SKIP() << "handeye-ds1 not found (set CFRP_DATA_DIR or put it in ../shared/data)";
  const PatternSpec spec{PatternKind::kChessboard, 8, 6, 0.0285};
  std::ifstream in(*dir / "robot_cali.txt");
  int n = 0;
  in >> n;
  ASSERT_EQ(n, 88);
  std::vector<HandEyeSample> samples;
  std::vector<IntrinsicsView> views;
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix4d M;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) in >> M(r, c);
    geometry::Pose3 T;
    T.matrix() = M;
    T.translation() *= 1e-3;
    char name[32];
    std::snprintf(name, sizeof name, "image%02d.png", i);
    const cv::Mat img = cv::imread((*dir / name).string(), cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(img.empty()) << name;
    auto corners = detect_pattern(img, spec);
    ASSERT_TRUE(corners) << name;
    samples.push_back({name, T, *corners});
    views.push_back({name, *corners});
  }
  IntrinsicsOptions io;
  io.pattern = spec;
  io.width = 640;
  io.height = 480;
  io.max_view_rms_px = 1e9;
  const auto K = calibrate_intrinsics(views, io);
  EXPECT_LT(K.rms_px, 0.3);
  HandEyeOptions o;
  o.pattern = spec;
  const auto r = calibrate_hand_eye(samples, geometry::PinholeCamera(K.intrinsics), o);
  EXPECT_TRUE(r.poses_inverted);  // the file holds T_flange_base, found from the residuals
  EXPECT_LT(r.rms_inverted_px, 0.2 * r.rms_as_given_px);
  // Every corner of every view is in the RMS (none dropped; the Huber loss only down-weights).
  EXPECT_EQ(r.corners_used, 88 * 48);
  // Fixed intrinsics, Huber 1 px: measured 1.593 px per corner, 1.127 px per coordinate.
  EXPECT_LT(r.rms_px, 1.65);
  EXPECT_LT(r.rms_per_coordinate_px, 1.25);  // the peers' 1.40 px, same convention
  EXPECT_NEAR(r.rms_per_coordinate_px, r.rms_px * std::sqrt(4224.0 / (2 * 4224.0 - 12)), 1e-9);
  // No view stands out (the error is in every view: the robot's, docs/calibration.md); over the
  // inlier corners (‖e‖ ≤ 3σ̂, measured 3.21 px: 4074 of 4224) the RMS is 1.485 px.
  EXPECT_EQ(r.outlier_views, 0);
  EXPECT_GT(r.inlier_corners, 4000);
  EXPECT_LT(r.rms_inliers_px, r.rms_px);
  const auto [Xo, Yo] = robot_world_hand_eye_opencv(r.T_base_flange, r.T_camera_pattern);
  EXPECT_LT(geometry::rotation_angle_between(Xo, r.T_flange_camera), geometry::deg_to_rad(1.0));
  EXPECT_LT(geometry::translation_distance(Xo, r.T_flange_camera), 0.050);
  // The printed pattern's scale refined as well: within 1 % of nominal, the fit no worse.
  o.refinement.refine_pattern_scale = true;
  const auto rs = calibrate_hand_eye(samples, geometry::PinholeCamera(K.intrinsics), o);
  EXPECT_NEAR(rs.pattern_scale, 1.0, 0.01);
  EXPECT_LE(rs.rms_px, r.rms_px + 1e-6);
  EXPECT_LT(geometry::rotation_angle_between(rs.T_flange_camera, r.T_flange_camera),
            geometry::deg_to_rad(0.1));
  // Intrinsics refined jointly as well: 1.37 px per corner, but on this set the intrinsics and
  // the hand-eye trade off (the hand-eye moves by several degrees), so it is not the result to
  // use (docs/calibration.md).
  o.refinement.refine_pattern_scale = false;
  o.refinement.refine_intrinsics = true;
  const auto rk = calibrate_hand_eye(samples, geometry::PinholeCamera(K.intrinsics), o);
  EXPECT_LT(rk.rms_px, 1.4);
}

}  // namespace
}  // namespace cfrp::calib
