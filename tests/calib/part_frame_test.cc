#include "calib/part_frame.h"

#include <gtest/gtest.h>

#include "calib/calibration_file.h"
#include "config/config_error.h"

namespace cfrp::calib {
namespace {

using Eigen::Vector3d;

geometry::Pose3 truth() {
  return geometry::from_translation_quaternion(
      {0.8, -0.2, 0.05},
      Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Vector3d(0.1, 0.2, 1).normalized())));
}

TEST(PartFrame, ThreeTouchedPoints) {
  const std::vector<Vector3d> cad{{0, 0, 0}, {0.4, 0, 0}, {0.1, 0.3, 0}};
  std::vector<Vector3d> touched;
  for (const auto& p : cad) touched.push_back(truth() * p);
  const auto f = part_frame_from_points(touched, cad);
  EXPECT_LT(geometry::translation_distance(f.T_base_part, truth()), 1e-12);
  EXPECT_LT(geometry::rotation_angle_between(f.T_base_part, truth()), 1e-12);
  EXPECT_LT(f.rms_m, 1e-12);
}

TEST(PartFrame, BadPointsAreErrors) {
  const std::vector<Vector3d> cad{{0, 0, 0}, {0.4, 0, 0}, {0.1, 0.3, 0}};
  std::vector<Vector3d> touched;
  for (const auto& p : cad) touched.push_back(truth() * p);
  auto expect = [](const std::vector<Vector3d>& b, const std::vector<Vector3d>& c, const char* s) {
    try {
      part_frame_from_points(b, c);
      ADD_FAILURE() << "no error";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(s), std::string::npos) << e.what();
    }
  };
  auto mm = touched;
  for (auto& p : mm) p *= 1000;  // millimetres given as metres
  expect(mm, cad, "do not match the CAD points");
  expect({touched[0], touched[1], 0.5 * (touched[0] + touched[1])},
         {cad[0], cad[1], 0.5 * (cad[0] + cad[1])}, "collinear");
  expect({touched[0], touched[1]}, {cad[0], cad[1]}, "at least 3");
  expect({touched[1], touched[0], touched[2]}, cad, "do not match");  // swapped order
}

TEST(PartFrame, FromPattern) {
  const geometry::Pose3 T_pattern_part =
      geometry::from_translation_quaternion({0.01, 0.02, 0.0}, Eigen::Quaterniond::Identity());
  const auto T = part_frame_from_pattern(truth(), T_pattern_part);
  EXPECT_LT((T.translation() - (truth() * Vector3d(0.01, 0.02, 0))).norm(), 1e-12);
}

TEST(CellCalibrationFile, RoundTripAndStrictness) {
  CellCalibration c;
  c.camera = geometry::CameraIntrinsics{800, 400, 1000, 1001, 399.5, 199.5, {-0.08, 0.01, 0, 0, 0}};
  c.T_flange_camera = truth();
  c.T_base_part = truth().inverse();
  c.method = "park + joint refinement (huber)";
  c.samples = 42;
  c.rms_px = 0.31;
  const auto text = format_cell_calibration(c);
  const auto r = parse_cell_calibration(text);
  ASSERT_TRUE(r.camera && r.T_flange_camera && r.T_base_part);
  EXPECT_FALSE(r.T_base_pattern);
  EXPECT_NEAR(r.camera->fy, 1001, 1e-9);
  EXPECT_LT(geometry::translation_distance(*r.T_flange_camera, truth()), 1e-9);
  EXPECT_LT(geometry::rotation_angle_between(*r.T_flange_camera, truth()), 1e-9);
  EXPECT_EQ(r.samples, 42);
  EXPECT_THROW(parse_cell_calibration(text + "\nflange_offset = 3\n"), config::ConfigError);
  EXPECT_THROW(parse_cell_calibration("format = \"cfrp-cell-calibration\"\nversion = 2\n"),
               config::ConfigError);
  EXPECT_THROW(
      parse_cell_calibration("format = \"cfrp-cell-calibration\"\nversion = 1\n"
                             "[T_flange_camera]\nxyz_m = [0, 0, 0]\nq_wxyz = [1, 1, 0, 0]\n"),
      config::ConfigError);
}

}  // namespace
}  // namespace cfrp::calib
