#include "sim/scan_path.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "sim/parts.h"
#include "sim/ray_caster.h"

namespace cfrp::sim {
namespace {

geometry::TriangleMesh box_mesh(const Eigen::Vector3d& size) {
  // Axis-aligned closed box with its min corner at -size/2 (12 faces, outward CCW).
  const Eigen::Vector3f h = (0.5 * size).cast<float>();
  std::vector<Eigen::Vector3f> v;
  for (int i = 0; i < 8; ++i) {
    v.emplace_back(i & 1 ? h.x() : -h.x(), i & 2 ? h.y() : -h.y(), i & 4 ? h.z() : -h.z());
  }
  std::vector<Eigen::Vector3i> f = {{0, 2, 1}, {1, 2, 3}, {4, 5, 6}, {5, 7, 6}, {0, 1, 4}, {1, 5, 4},
                                    {2, 6, 3}, {3, 6, 7}, {0, 4, 2}, {2, 4, 6}, {1, 3, 5}, {3, 7, 5}};
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

geometry::CameraIntrinsics default_camera() {
  return {800, 400, 1000, 1000, 399.5, 199.5, {}};
}

TEST(ScanPathTest, BoxMeshIsOutwardWound) {
  const auto m = box_mesh({0.4, 0.3, 0.02});
  for (std::size_t i = 0; i < m.num_faces(); ++i) {
    const Eigen::Vector3f c = (m.vertex(i, 0) + m.vertex(i, 1) + m.vertex(i, 2)) / 3.0f;
    EXPECT_GT(m.face_normals()[i].dot(c), 0.0f) << "face " << i;
  }
}

TEST(ScanPathTest, CoveragePathLooksDownAtTheStandoffWithConstantSpeed) {
  const auto mesh = box_mesh({0.4, 0.3, 0.02});
  ScanPathConfig c;
  const Trajectory t = plan_path(mesh, default_camera(), c);
  ASSERT_GT(t.T_part_camera.size(), 100u);
  const double top = mesh.bounds().max.z();
  double ymin = 1e9, ymax = -1e9;
  for (std::size_t k = 0; k < t.T_part_camera.size(); k += 10) {
    const auto& T = t.T_part_camera[k];
    EXPECT_NEAR(T.translation().z() - top, c.standoff_m, 1e-6);
    EXPECT_NEAR(T.linear().col(2).dot(-Eigen::Vector3d::UnitZ()), 1.0, 1e-9);
    ymin = std::min(ymin, T.translation().y());
    ymax = std::max(ymax, T.translation().y());
    if (k + 1 < t.T_part_camera.size()) {
      const double step = (t.T_part_camera[k + 1].translation() - T.translation()).norm();
      EXPECT_LE(step, c.speed_mps * c.sample_dt_s * 1.0001);
    }
  }
  // Strips span the part across (footprint height 60 mm: first/last strip centred 30 mm inside).
  EXPECT_NEAR(ymax - ymin, 0.3 - 0.06, 0.002);
  // Total length ≈ strips × length / speed.
  EXPECT_GT(geometry::to_seconds(t.duration()), 5 * 0.3 / c.speed_mps);
}

TEST(ScanPathTest, ThinYPlateIsScannedAlongY) {
  // Like 1002_tray_bottom.STL: Y is the thin axis.
  const auto mesh = box_mesh({0.35, 0.003, 0.35});
  ScanPathConfig c;
  const Trajectory t = plan_path(mesh, default_camera(), c);
  ASSERT_FALSE(t.T_part_camera.empty());
  const auto& T = t.T_part_camera[t.T_part_camera.size() / 2];
  EXPECT_NEAR(T.linear().col(2).dot(-Eigen::Vector3d::UnitY()), 1.0, 1e-9);
  EXPECT_NEAR(T.translation().y(), mesh.bounds().max.y() + c.standoff_m, 1e-6);
  c.side = -1;
  const Trajectory b = plan_path(mesh, default_camera(), c);
  EXPECT_NEAR(b.T_part_camera.front().linear().col(2).dot(Eigen::Vector3d::UnitY()), 1.0, 1e-9);
}

TEST(ScanPathTest, RotatePathTurnsAboutTheOpticalAxisAtTheConfiguredRate) {
  const auto mesh = box_mesh({0.4, 0.3, 0.02});
  ScanPathConfig c;
  c.kind = PathKind::kRotate;
  c.rotation_rate_deg_s = 45;
  c.rotate_seconds = 2;
  const Trajectory t = plan_path(mesh, default_camera(), c);
  const auto a = t.at(geometry::from_seconds(0.5)), b = t.at(geometry::from_seconds(1.5));
  EXPECT_NEAR(geometry::rad_to_deg(geometry::rotation_angle_between(a, b)), 45.0, 1e-6);
  EXPECT_NEAR((a.translation() - b.translation()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(a.linear().col(2).dot(b.linear().col(2)), 1.0, 1e-12);
}

TEST(ScanPathTest, SixDofPathKeepsThePartInViewAndMovesInAllAxes) {
  const auto mesh = box_mesh({0.4, 0.3, 0.02});
  ScanPathConfig c;
  c.kind = PathKind::kSixDof;
  const Trajectory t = plan_path(mesh, default_camera(), c);
  const RayCaster caster(mesh);
  double max_tilt = 0;
  for (std::size_t k = 0; k < t.T_part_camera.size(); k += 50) {
    const auto& T = t.T_part_camera[k];
    const Eigen::Vector3d z = T.linear().col(2);
    max_tilt = std::max(max_tilt, std::acos(std::clamp(-z.z(), -1.0, 1.0)));
    const RayHit h = caster.intersect(T.translation().cast<float>(), z.cast<float>());
    EXPECT_GE(h.face, 0) << "optical axis misses the part at sample " << k;
  }
  EXPECT_GT(geometry::rad_to_deg(max_tilt), 5.0);
}

TEST(ScanPathTest, InterpolatesBetweenSamples) {
  Trajectory t;
  t.dt = std::chrono::milliseconds(10);
  t.T_part_camera = {geometry::Pose3::Identity(), geometry::Pose3::Identity()};
  t.T_part_camera[1].translation() = Eigen::Vector3d(1, 0, 0);
  EXPECT_NEAR(t.at(std::chrono::milliseconds(5)).translation().x(), 0.5, 1e-12);
  EXPECT_NEAR(t.at(std::chrono::milliseconds(50)).translation().x(), 1.0, 1e-12);
  EXPECT_NEAR(t.at(-std::chrono::milliseconds(5)).translation().x(), 0.0, 1e-12);
}

// Blending (ScanPathConfig::blend_m) smooths the velocity changes at the planned waypoints: on
// Three Hills the path over 12 frames at 125 fps is much closer to a quadratic in time (what the
// registration's pose polynomial assumes), it keeps its timing (the same samples) and stays
// within the corner cut of the polyline.
TEST(ScanPathTest, BlendingSmoothsTheMotionAndStaysNearThePolyline) {
  const auto mesh = make_three_hills();
  ScanPathConfig c;
  const Trajectory raw = plan_path(mesh, default_camera(), c);
  c.blend_m = 0.005;
  const Trajectory blended = plan_path(mesh, default_camera(), c);
  ASSERT_EQ(blended.T_part_camera.size(), raw.T_part_camera.size());
  // How far the path is from a quadratic over 12 frames at 125 fps (96 ms), the span over which
  // the registration fits its pose polynomial: the RMS residual of a least-squares quadratic in
  // time, per window (every 50 ms), as a distribution over the path (the strip turns, where any
  // path bends by a strip spacing, are a few % of the windows).
  auto quadratic_residuals = [](const Trajectory& t) {
    std::vector<double> rms;
    const int frames = 12, step = 8;  // samples of 1 ms
    Eigen::MatrixXd A(frames, 3);
    for (int i = 0; i < frames; ++i) A.row(i) << 1.0, i, double(i) * i;
    const Eigen::MatrixXd P = A * (A.transpose() * A).ldlt().solve(A.transpose());
    for (std::size_t k0 = 0; k0 + frames * step < t.T_part_camera.size(); k0 += 50) {
      Eigen::MatrixXd Y(frames, 3);
      for (int i = 0; i < frames; ++i) {
        Y.row(i) = t.T_part_camera[k0 + static_cast<std::size_t>(i * step)].translation().transpose();
      }
      rms.push_back(std::sqrt((Y - P * Y).squaredNorm() / frames));
    }
    std::sort(rms.begin(), rms.end());
    return rms;
  };
  const auto r_raw = quadratic_residuals(raw), r_blended = quadratic_residuals(blended);
  auto at = [](const std::vector<double>& v, double q) { return v[static_cast<std::size_t>(q * (v.size() - 1))]; };
  for (const double q : {0.5, 0.9, 0.99}) {
    std::printf("quadratic residual over 96 ms, %2.0f %%: polyline %.4f mm, blended %.4f mm\n",
                100 * q, at(r_raw, q) * 1e3, at(r_blended, q) * 1e3);
    EXPECT_LT(at(r_blended, q), at(r_raw, q) / 2.5) << "quantile " << q;
  }
  double max_dev = 0, max_angle = 0;
  for (std::size_t k = 0; k < raw.T_part_camera.size(); ++k) {
    max_dev = std::max(max_dev, (blended.T_part_camera[k].translation() -
                                 raw.T_part_camera[k].translation()).norm());
    max_angle = std::max(max_angle, geometry::rotation_angle_between(blended.T_part_camera[k],
                                                                    raw.T_part_camera[k]));
  }
  std::printf("blended vs polyline: largest offset %.3f mm, rotation %.3f deg\n", max_dev * 1e3,
              max_angle * 180 / M_PI);
  EXPECT_LT(max_dev, c.blend_m / 2);
  EXPECT_GT(max_dev, 0.0);
  c.blend_m = 0.06;
  EXPECT_THROW(plan_path(mesh, default_camera(), c), std::invalid_argument);
}

TEST(ScanPathTest, InvalidConfigIsRejected) {
  const auto mesh = box_mesh({0.4, 0.3, 0.02});
  ScanPathConfig c;
  c.speed_mps = 0;
  EXPECT_THROW(plan_path(mesh, default_camera(), c), std::invalid_argument);
  EXPECT_THROW(parse_path_kind("spiral"), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::sim
