// PinholeCamera against OpenCV (an independent implementation of the same plumb-bob model) and
// its own round trips, over pixel grids that include the image corners.
#include "geometry/camera.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cctype>
#include <cmath>
#include <iostream>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <random>
#include <string>
#include <vector>

namespace cfrp::geometry {
namespace {

using ::testing::HasSubstr;

struct CameraCase {
  const char* name;
  CameraIntrinsics k;
  // Bound on |ours − cv::undistortPoints| with OpenCV's default 5 iterations (px), from measured
  // values with a margin; see UndistortAgreesWithOpenCv.
  double opencv_default_tol_px;
};

// The simulated sensor (sim/sensor.h: 800×400 px, f = 1000 px) with its default distortion, and
// stronger sets up to |k1| = 0.3, some on a wider lens so the corners reach r ≈ 0.75.
std::vector<CameraCase> cases() {
  return {
      {"none", {800, 400, 1000, 1000, 399.5, 199.5, {0, 0, 0, 0, 0}}, 1e-9},
      {"default_sensor",
       {800, 400, 1000, 1000, 399.5, 199.5, {-0.08, 0.01, 0.001, -0.0005, 0}},
       1e-5},
      {"barrel_0.3", {800, 400, 1000, 1000, 399.5, 199.5, {-0.3, 0.08, -0.002, 0.001, 0}}, 0.01},
      {"pincushion_0.3",
       {800, 400, 1000, 1010, 405.0, 195.0, {0.3, -0.05, 0.002, 0.001, 0.01}},
       0.005},
      {"wide_barrel_0.3", {800, 400, 600, 600, 399.5, 199.5, {-0.3, 0.05, 0.001, -0.001, 0}}, 10.0},
      {"wide_k3", {640, 480, 500, 500, 320.0, 240.0, {-0.2, 0.03, 0.0005, 0.0005, -0.002}}, 1.0},
  };
}

// Pixel grid over the whole image: from the outer edge of the first pixel (−0.5) to the outer
// edge of the last (size − 0.5), so the four image corners are included.
std::vector<Eigen::Vector2d> pixel_grid(const PinholeCamera& cam, int steps) {
  std::vector<Eigen::Vector2d> uv;
  for (int j = 0; j <= steps; ++j) {
    for (int i = 0; i <= steps; ++i) {
      uv.emplace_back(-0.5 + cam.width() * static_cast<double>(i) / steps,
                      -0.5 + cam.height() * static_cast<double>(j) / steps);
    }
  }
  return uv;
}

cv::Matx33d camera_matrix(const CameraIntrinsics& k) {
  return {k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1};
}

std::vector<double> dist_coeffs(const CameraIntrinsics& k) {
  const Distortion& d = k.distortion;
  return {d.k1, d.k2, d.p1, d.p2, d.k3};
}

class CameraCaseTest : public ::testing::TestWithParam<CameraCase> {};

TEST_P(CameraCaseTest, ProjectAgreesWithOpenCv) {
  const CameraIntrinsics& k = GetParam().k;
  const PinholeCamera cam(k);
  // 3D points on the rays of the pixel grid at random depths, plus random points in a cone a
  // little wider than the image.
  std::mt19937 rng(21);
  std::uniform_real_distribution<double> depth(0.05, 3.0), unit(-1.0, 1.0);
  std::vector<cv::Point3d> pts;
  for (const auto& uv : pixel_grid(cam, 40)) {
    const auto ray = cam.unproject(uv);
    ASSERT_TRUE(ray.has_value()) << uv.transpose();
    const Eigen::Vector3d p = *ray * depth(rng);
    pts.emplace_back(p.x(), p.y(), p.z());
  }
  const double half_w = 0.5 * cam.width() / k.fx, half_h = 0.5 * cam.height() / k.fy;
  for (int i = 0; i < 2000; ++i) {
    const double z = depth(rng);
    pts.emplace_back(unit(rng) * half_w * z, unit(rng) * half_h * z, z);
  }
  std::vector<cv::Point2d> cv_uv;
  cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), camera_matrix(k), dist_coeffs(k),
                    cv_uv);
  double worst = 0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const auto uv = cam.project({pts[i].x, pts[i].y, pts[i].z});
    ASSERT_TRUE(uv.has_value());
    worst = std::max(worst, (*uv - Eigen::Vector2d(cv_uv[i].x, cv_uv[i].y)).norm());
  }
  EXPECT_LT(worst, 1e-6) << GetParam().name;
  RecordProperty("max_project_vs_opencv_px", std::to_string(worst));
}

TEST_P(CameraCaseTest, UnprojectProjectRoundTripOverTheWholeImage) {
  const PinholeCamera cam(GetParam().k);
  double worst_px = 0, worst_norm = 0;
  for (const auto& uv : pixel_grid(cam, 200)) {
    const auto ray = cam.unproject(uv);
    ASSERT_TRUE(ray.has_value()) << GetParam().name << " at " << uv.transpose();
    ASSERT_NEAR(ray->norm(), 1.0, 1e-12);
    ASSERT_GT(ray->z(), 0);
    const auto back = cam.project(*ray * 0.15);
    ASSERT_TRUE(back.has_value());
    worst_px = std::max(worst_px, (*back - uv).norm());
    // distort ∘ undistort on normalised coordinates.
    const Eigen::Vector2d xd = cam.to_normalized(uv);
    const auto xu = cam.undistort(xd);
    ASSERT_TRUE(xu.has_value());
    worst_norm = std::max(worst_norm, (cam.distort(*xu) - xd).norm());
  }
  EXPECT_LT(worst_px, 1e-6) << GetParam().name;
  EXPECT_LT(worst_norm, 1e-12) << GetParam().name;
}

TEST_P(CameraCaseTest, UndistortAgreesWithOpenCv) {
  const CameraIntrinsics& k = GetParam().k;
  const PinholeCamera cam(k);
  const auto grid = pixel_grid(cam, 40);
  std::vector<cv::Point2d> src;
  for (const auto& uv : grid) src.emplace_back(uv.x(), uv.y());
  // OpenCV's default undistortPoints runs 5 fixed-point iterations, which is far from converged
  // at the corners of a strongly distorted image; with a termination criterion it converges.
  std::vector<cv::Point2d> cv_default, cv_converged;
  cv::undistortPoints(src, cv_default, camera_matrix(k), dist_coeffs(k));
  cv::undistortPoints(
      src, cv_converged, camera_matrix(k), dist_coeffs(k), cv::noArray(), cv::noArray(),
      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 200, 1e-15));
  double worst_default = 0, worst_converged = 0;
  for (std::size_t i = 0; i < grid.size(); ++i) {
    const auto xu = cam.undistort(cam.to_normalized(grid[i]));
    ASSERT_TRUE(xu.has_value());
    // Compare in pixels of the undistorted pinhole image.
    const Eigen::Vector2d ours = cam.undistorted().to_pixel(*xu);
    const Eigen::Vector2d d = cam.undistorted().to_pixel({cv_default[i].x, cv_default[i].y});
    const Eigen::Vector2d c = cam.undistorted().to_pixel({cv_converged[i].x, cv_converged[i].y});
    worst_default = std::max(worst_default, (ours - d).norm());
    worst_converged = std::max(worst_converged, (ours - c).norm());
  }
  // Converged OpenCV agrees to 1e-6 px (measured ~1e-12). The 5-iteration default is what most
  // OpenCV users get and is only as accurate as its iteration: measured 4e-7 px at the default
  // sensor's corners, 1e-3 px for |k1| = 0.3 at f = 1000 px, 0.27 px and 5.4 px on the wide
  // lenses (corners at r ≈ 0.8 / 0.75). Its bound is therefore loose and set per case.
  EXPECT_LT(worst_converged, 1e-6) << GetParam().name;
  const std::string name = GetParam().name;
  EXPECT_LT(worst_default, GetParam().opencv_default_tol_px) << name;
  RecordProperty("max_undistort_vs_opencv_default_px", std::to_string(worst_default));
  RecordProperty("max_undistort_vs_opencv_converged_px", std::to_string(worst_converged));
  std::cout << name << ": |ours - cv::undistortPoints| max " << worst_default
            << " px (5 iterations), " << worst_converged << " px (converged)\n";
}

TEST_P(CameraCaseTest, RayTableMatchesUnproject) {
  CameraIntrinsics k = GetParam().k;
  // A small image with the same normalised field of view keeps the table small.
  const double s = 0.05;
  k.width = static_cast<int>(k.width * s);
  k.height = static_cast<int>(k.height * s);
  k.fx *= s;
  k.fy *= s;
  k.cx = (k.cx + 0.5) * s - 0.5;
  k.cy = (k.cy + 0.5) * s - 0.5;
  const PinholeCamera cam(k);
  const auto table = cam.ray_table();
  ASSERT_EQ(table.size(), static_cast<std::size_t>(k.width * k.height));
  for (int v = 0; v < k.height; ++v) {
    for (int u = 0; u < k.width; ++u) {
      const auto r = cam.unproject(Eigen::Vector2d(u, v));
      ASSERT_TRUE(r.has_value());
      ASSERT_LT((table[v * k.width + u].cast<double>() - *r).norm(), 1e-6);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Distortions, CameraCaseTest, ::testing::ValuesIn(cases()),
                         [](const ::testing::TestParamInfo<CameraCase>& param_info) {
                           std::string n = param_info.param.name;
                           for (char& c : n) {
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           }
                           return n;
                         });

TEST(CameraTest, ProjectRejectsPointsBehindAndNonFinite) {
  const PinholeCamera cam(cases()[1].k);
  EXPECT_FALSE(cam.project({0, 0, 0}).has_value());
  EXPECT_FALSE(cam.project({0.1, 0, -1}).has_value());
  EXPECT_FALSE(cam.project({std::numeric_limits<double>::quiet_NaN(), 0, 1}).has_value());
  EXPECT_FALSE(cam.project({0, std::numeric_limits<double>::infinity(), 1}).has_value());
  // The principal point is where the optical axis lands.
  EXPECT_LT((*cam.project({0, 0, 2}) - Eigen::Vector2d(399.5, 199.5)).norm(), 1e-12);
  EXPECT_FALSE(cam.unproject({std::numeric_limits<double>::quiet_NaN(), 0}).has_value());
}

TEST(CameraTest, UndistortFailsOutsideTheModelDomain) {
  // r_d(r) = r (1 − 0.3 r²) peaks at r_d ≈ 0.703: distorted radii beyond it have no preimage.
  const PinholeCamera cam({800, 400, 1000, 1000, 399.5, 199.5, {-0.3, 0, 0, 0, 0}});
  EXPECT_TRUE(cam.undistort({0.69, 0}).has_value());
  EXPECT_FALSE(cam.undistort({0.8, 0}).has_value());
  EXPECT_FALSE(cam.undistort({5.0, 5.0}).has_value());
}

TEST(CameraTest, UndistortedCameraAndFieldOfView) {
  const PinholeCamera cam(cases()[1].k);
  const PinholeCamera u = cam.undistorted();
  EXPECT_TRUE(u.intrinsics().distortion.is_zero());
  EXPECT_EQ(u.intrinsics().fx, cam.intrinsics().fx);
  EXPECT_NEAR(u.horizontal_fov_rad(), 2 * std::atan(400.0 / 1000.0), 1e-12);
  EXPECT_NEAR(u.vertical_fov_rad(), 2 * std::atan(200.0 / 1000.0), 1e-12);
}

void expect_invalid(const CameraIntrinsics& k, const std::vector<std::string>& keywords) {
  try {
    const PinholeCamera cam(k);
    ADD_FAILURE() << "accepted " << describe(k);
  } catch (const std::invalid_argument& e) {
    for (const auto& w : keywords) EXPECT_THAT(e.what(), HasSubstr(w)) << describe(k);
  }
}

TEST(CameraTest, InvalidIntrinsicsThrow) {
  const CameraIntrinsics good = cases()[1].k;
  CameraIntrinsics k = good;
  k.width = 0;
  expect_invalid(k, {"image size"});
  k = good;
  k.height = -4;
  expect_invalid(k, {"image size"});
  k = good;
  k.fx = 0;
  expect_invalid(k, {"focal"});
  k = good;
  k.fy = -1000;
  expect_invalid(k, {"focal"});
  k = good;
  k.cx = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(k, {"finite"});
  k = good;
  k.distortion.k2 = std::numeric_limits<double>::infinity();
  expect_invalid(k, {"finite"});
  k = good;
  k.cx = 5000;
  expect_invalid(k, {"principal point"});
  // Every problem is named at once.
  k = good;
  k.width = 0;
  k.fx = -1;
  expect_invalid(k, {"image size", "focal"});
  // Distortion that folds the image: with k1 = −2, r_d(r) = r (1 − 2 r²) turns back at
  // r ≈ 0.41, inside the corners (r_d ≈ 0.45).
  k = good;
  k.distortion = {-2.0, 0, 0, 0, 0};
  expect_invalid(k, {"folds"});
  // Barrel distortion whose maximum distorted radius (0.703 for k1 = −0.3) is smaller than the
  // image corner's (0.89 on an f = 500 px lens): no ray reaches the corners.
  k = good;
  k.fx = k.fy = 500;
  k.distortion = {-0.3, 0, 0, 0, 0};
  expect_invalid(k, {"folds"});
  // The same just past the peak (corner r_d = 447.2 / 621 = 0.72 > 0.703): dr_d/dr is still
  // ≥ 0.3 out to 1.2 × the corner radius, so only a check that follows r_d catches it.
  k.fx = k.fy = 621;
  expect_invalid(k, {"folds"});
  k.fx = k.fy = 700;  // corner r_d = 0.64: reachable
  EXPECT_NO_THROW(PinholeCamera{k});
  EXPECT_NO_THROW(PinholeCamera{good});
}

}  // namespace
}  // namespace cfrp::geometry
