#include "mapping/registration.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "tests/mapping/test_meshes.h"

namespace cfrp::mapping {
namespace {

// Mean distance between where the registration sampled the reference pixels in every image and
// where the true surface point projects, for a sensor gliding over a plate at constant speed and
// reported poses with white noise (the robot's, MODELS.md F: 0.05 mm, 0.01° — scaled up here).
double mean_registration_error(int pose_smoothing_degree) {
  const auto mesh = testing::make_grid(0.1, 8);
  const auto camera = testing::make_camera(160, 120, 200.0);
  RegistrationConfig rc;
  rc.set_size = 8;
  rc.pose_smoothing_degree = pose_smoothing_degree;
  Registration reg(mesh, camera, rc);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> g(0.0, 1.0);
  const cv::Mat image(120, 160, CV_32FC1, cv::Scalar(100.0f));
  std::vector<geometry::Pose3> truth;
  for (int i = 0; i < 8; ++i) {
    const Eigen::Vector3d eye(-0.004 + 0.001 * i, 0.0005 * i, 0.15);
    const geometry::Pose3 T = testing::look_at(eye, eye - Eigen::Vector3d(0, 0, 0.15));
    truth.push_back(T);
    geometry::Pose3 reported = T;
    reported.translation() += 0.0005 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    const Eigen::Vector3d w = 0.001 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    reported.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix() * T.linear();
    EXPECT_EQ(reg.add_frame({image, reported, i, static_cast<std::uint64_t>(i)}), SetStatus::kOk);
  }
  RegisteredSet set;
  SampleLocations where;
  EXPECT_EQ(reg.register_latest(set, &where), SetStatus::kOk);
  // The true point behind each reference pixel: intersect the true reference ray with the plate
  // (the grid's bumps are ±2 mm: use the registered point's height, good to first order).
  const geometry::PinholeCamera pinhole = camera.undistorted();
  double sum = 0;
  int count = 0;
  for (int v = 10; v < 110; v += 7) {
    for (int u = 10; u < 150; u += 7) {
      const std::size_t p = static_cast<std::size_t>(v) * 160 + u;
      if (!set.valid[p]) continue;
      const geometry::Pose3& Tr = truth[4];
      const Eigen::Vector3d ray = Tr.linear() * pinhole.unproject({u, v}).value();
      const double z = set.point[p].z();
      const Eigen::Vector3d X = Tr.translation() + ray * ((z - Tr.translation().z()) / ray.z());
      for (int i = 0; i < 8; ++i) {
        const auto uv = camera.project(truth[static_cast<std::size_t>(i)].inverse() * X);
        if (!uv) continue;
        sum += (where.uv[p * 8 + i].cast<double>() - *uv).norm();
        ++count;
      }
    }
  }
  EXPECT_GT(count, 1000);
  return sum / count;
}

TEST(RegistrationTest, SmoothingTheReportedPosesOfASetCutsTheRegistrationError) {
  const double raw = mean_registration_error(-1);
  const double smoothed = mean_registration_error(2);
  EXPECT_GT(raw, 0.5);  // 0.5 mm at 0.75 mm/px, 0.06° at 200 px focal length
  EXPECT_LT(smoothed, 0.75 * raw) << "raw " << raw << " smoothed " << smoothed;
}

TEST(RegistrationTest, RejectsASmoothingDegreeTheSetCannotDetermine) {
  RegistrationConfig rc;
  rc.set_size = 5;
  rc.pose_smoothing_degree = 4;
  EXPECT_FALSE(rc.validate().empty());
  rc.pose_smoothing_degree = 2;
  EXPECT_TRUE(rc.validate().empty());
}

}  // namespace
}  // namespace cfrp::mapping
