// mapping/structure_tensor.h: the single-image baseline on synthetic striations.
#include "mapping/structure_tensor.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "geometry/pose.h"
#include "mapping/fibre_estimator.h"

namespace cfrp::mapping {
namespace {

constexpr double kPi = std::numbers::pi;

geometry::PinholeCamera camera() {
  geometry::CameraIntrinsics k;
  k.width = 160;
  k.height = 120;
  k.fx = k.fy = 400;
  k.cx = 79.5;
  k.cy = 59.5;
  return geometry::PinholeCamera(k);
}

// A registered set of the plane z = 0 seen from T with striations along the in-plane azimuth
// psi (period 4 mm, ≈ 10 px); pixels with u < 10 are invalid.
RegisteredSet striped_plane(const geometry::PinholeCamera& cam, const geometry::Pose3& T, double psi) {
  RegisteredSet s;
  s.width = cam.width();
  s.height = cam.height();
  s.n = 3;
  const std::size_t np = static_cast<std::size_t>(s.width) * s.height;
  s.values.assign(np * 3, 0.0f);
  s.valid.assign(np, 0);
  s.point.assign(np, Eigen::Vector3f::Zero());
  s.normal.assign(np, Eigen::Vector3f::Zero());
  s.triangle_id.assign(np, 0);
  s.T_part_camera.assign(3, T);
  s.led = {0, 1, 2};
  const Eigen::Vector2d across(-std::sin(psi), std::cos(psi));
  const auto& K = cam.intrinsics();
  for (int v = 0; v < s.height; ++v) {
    for (int u = 0; u < s.width; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * s.width + u;
      const Eigen::Vector3d d = T.linear() * Eigen::Vector3d((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1);
      const double t = -T.translation().z() / d.z();
      const Eigen::Vector3d X = T.translation() + t * d;
      const double I = 1000 + 400 * std::cos(2 * kPi * across.dot(X.head<2>()) / 4e-3);
      for (int i = 0; i < 3; ++i) s.values[p * 3 + i] = static_cast<float>(I);
      s.point[p] = X.cast<float>();
      s.normal[p] = Eigen::Vector3f::UnitZ();
      s.valid[p] = u >= 10;
      s.num_valid += s.valid[p];
    }
  }
  return s;
}

TEST(StructureTensorTest, RecoversStriationAngleHeadOnAndOblique) {
  const geometry::PinholeCamera cam = camera();
  SurfaceFilterConfig filter;
  filter.max_inclination_deg = 30;
  filter.min_distance_m = 0.05;
  filter.max_distance_m = 0.5;
  const geometry::Pose3 head_on = geometry::look_at({0, 0, 0.15}, {0, 0, 0}, Eigen::Vector3d::UnitX());
  // 25° oblique and turned about the axis: image directions differ from tangent directions.
  const geometry::Pose3 oblique =
      geometry::look_at({0.07, 0.0, 0.15}, {0, 0, 0}, Eigen::Vector3d(1, 0.6, 0).normalized());
  FibreMeasurements m;
  for (const geometry::Pose3& T : {head_on, oblique}) {
    for (double deg : {0.0, 20.0, 45.0, 90.0, 137.0}) {
      const double psi = deg * kPi / 180;
      const RegisteredSet set = striped_plane(cam, T, psi);
      estimate_fibres_structure_tensor(set, cam, StructureTensorConfig{}, filter, m);
      ASSERT_GT(m.accepted, set.num_valid / 2) << deg;
      double worst = 0;
      for (std::size_t p = 0; p < m.valid.size(); ++p) {
        if (!m.valid[p]) continue;
        worst = std::max(worst, axial_difference_rad(m.angle_rad[p], psi));
        ASSERT_NEAR(m.direction[p].norm(), 1.0f, 1e-4);
      }
      EXPECT_LT(worst * 180 / kPi, 1.0) << deg;
    }
  }
  // Pixels whose window touches the invalid band are rejected.
  const RegisteredSet set = striped_plane(cam, head_on, 0.3);
  estimate_fibres_structure_tensor(set, cam, StructureTensorConfig{}, filter, m);
  for (int v = 0; v < set.height; ++v) EXPECT_FALSE(m.valid[static_cast<std::size_t>(v) * set.width + 11]);
  EXPECT_GT(m.rejected_low_modulation, 0u);
}

TEST(StructureTensorTest, UniformImageIsRejectedAndBadInputThrows) {
  const geometry::PinholeCamera cam = camera();
  RegisteredSet set = striped_plane(cam, geometry::look_at({0, 0, 0.15}, {0, 0, 0}, Eigen::Vector3d::UnitX()), 0);
  for (float& v : set.values) v = 500;
  SurfaceFilterConfig filter;
  FibreMeasurements m;
  estimate_fibres_structure_tensor(set, cam, StructureTensorConfig{}, filter, m);
  EXPECT_EQ(m.accepted, 0u);
  StructureTensorConfig bad;
  bad.window_sigma_px = 0;
  EXPECT_THROW(estimate_fibres_structure_tensor(set, cam, bad, filter, m), std::invalid_argument);
  geometry::CameraIntrinsics k = cam.intrinsics();
  k.width = 100;
  EXPECT_THROW(estimate_fibres_structure_tensor(set, geometry::PinholeCamera(k), StructureTensorConfig{},
                                                filter, m),
               std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::mapping
