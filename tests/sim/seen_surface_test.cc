// SeenSurface: the truth of what a scan saw, on a flat plate with frame truths computed
// analytically (ray–plane intersection), so the expected areas are known in closed form.
#include "sim/seen_surface.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <vector>

namespace cfrp::sim {
namespace {

using geometry::Pose3;

// A 0.2 × 0.2 m plate in z = 0 (normal +Z), two triangles.
geometry::TriangleMesh plate() {
  return geometry::TriangleMesh(
      {{-0.1f, -0.1f, 0}, {0.1f, -0.1f, 0}, {0.1f, 0.1f, 0}, {-0.1f, 0.1f, 0}},
      {{0, 1, 2}, {0, 2, 3}});
}

geometry::PinholeCamera small_camera() {
  geometry::CameraIntrinsics k;
  k.width = 80;
  k.height = 40;
  k.fx = k.fy = 100;
  k.cx = 39.5;
  k.cy = 19.5;
  return geometry::PinholeCamera(k);
}

// Camera looking straight down (−Z) from height h above (x, y): camera Z = −part Z.
Pose3 looking_down(double x, double y, double h) {
  Pose3 T = Pose3::Identity();
  T.linear() << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  T.translation() = Eigen::Vector3d(x, y, h);
  return T;
}

// Truth of a frame over the plate: every pixel ray meets z = 0 (face 0 or 1 inside the plate);
// pixels whose ray first meets an occluder plane z = occluder_z over x < occluder_x get a point
// there instead (a closer surface).
FrameTruth plate_truth(const geometry::PinholeCamera& cam, const Pose3& T, double occluder_z = 0,
                       double occluder_x = -1) {
  FrameTruth t;
  t.width = cam.width();
  t.height = cam.height();
  const std::size_t np = static_cast<std::size_t>(t.width) * t.height;
  t.face.assign(np, -1);
  t.point.assign(np, Eigen::Vector3f::Zero());
  for (int v = 0; v < t.height; ++v) {
    for (int u = 0; u < t.width; ++u) {
      const auto r = cam.unproject({u, v});
      const Eigen::Vector3d d = T.linear() * *r, o = T.translation();
      const std::size_t i = static_cast<std::size_t>(v) * t.width + u;
      if (occluder_z > 0) {
        const double s = (occluder_z - o.z()) / d.z();
        const Eigen::Vector3d p = o + s * d;
        if (p.x() < occluder_x) {
          t.face[i] = 7;
          t.point[i] = p.cast<float>();
          continue;
        }
      }
      const double s = -o.z() / d.z();
      const Eigen::Vector3d p = o + s * d;
      if (std::abs(p.x()) <= 0.1 && std::abs(p.y()) <= 0.1) {
        t.face[i] = p.y() <= p.x() ? 0 : 1;
        t.point[i] = p.cast<float>();
      }
    }
  }
  return t;
}

double footprint_m2(const geometry::PinholeCamera& cam, double h) {
  const auto& k = cam.intrinsics();
  return (k.width - 1) * h / k.fx * (k.height - 1) * h / k.fy;
}

TEST(SeenSurface, SamplesCarryTheWholeArea) {
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0.5e-3;
  const SeenSurface s(plate(), c);
  EXPECT_NEAR(s.total_area_m2(), 0.04, 1e-8);  // float vertices
  EXPECT_EQ(s.seen_area_m2(), 0.0);
  // ≈ area / spacing² samples.
  EXPECT_NEAR(static_cast<double>(s.num_samples()), 0.04 / (0.5e-3 * 0.5e-3), 0.02 * 160000);
}

TEST(SeenSurface, OneSetSeesTheFootprint) {
  const auto cam = small_camera();
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0.25e-3;
  SeenSurface s(plate(), c);
  const Pose3 T = looking_down(0.01, -0.02, 0.15);
  const FrameTruth t = plate_truth(cam, T);
  const FrameTruth* frames[] = {&t, &t, &t};
  const Pose3 poses[] = {T, T, T};
  s.add_set(frames, poses, cam, 1);
  // The pixel-centre hull: (W − 1) × (H − 1) pixels at 1.5 mm per pixel, to the sampling error.
  EXPECT_NEAR(s.seen_area_m2() / footprint_m2(cam, 0.15), 1.0, 0.01);
  const auto ff = s.face_fraction();
  ASSERT_EQ(ff.size(), 2u);
  EXPECT_GT(ff[0], 0.0f);
  EXPECT_LT(ff[0], 1.0f);
  // Restricted by a predicate on the samples: the footprint is centred on x = 0.01 m, so the
  // samples with x > 0.01 carry half of it; every sample → all of it; none → 0; by face → the
  // face fractions.
  using V = Eigen::Vector3f;
  EXPECT_NEAR(s.seen_area_m2_where([](const V& p, const V&, std::int32_t) {
    return p.x() > 0.01f;
  }) / s.seen_area_m2(),
              0.5, 0.01);
  EXPECT_EQ(s.seen_area_m2_where([](const V&, const V&, std::int32_t) { return true; }),
            s.seen_area_m2());
  EXPECT_EQ(s.seen_area_m2_where([](const V&, const V&, std::int32_t) { return false; }), 0.0);
  const double face0 = s.seen_area_m2_where(
      [](const V&, const V& n, std::int32_t f) { return f == 0 && n.z() > 0.99f; });
  EXPECT_NEAR(
      face0 + s.seen_area_m2_where([](const V&, const V&, std::int32_t f) { return f == 1; }),
      s.seen_area_m2(), 1e-12);
  EXPECT_GT(face0, 0.0);
}

TEST(SeenSurface, PointsMustBeVisibleInEveryFrameOfTheSet) {
  const auto cam = small_camera();
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0.25e-3;
  // Frames shifted along x by 20 mm each: only the overlap of the three footprints is seen.
  SeenSurface s(plate(), c);
  const Pose3 T[] = {looking_down(-0.02, 0, 0.15), looking_down(0, 0, 0.15),
                     looking_down(0.02, 0, 0.15)};
  const FrameTruth t[] = {plate_truth(cam, T[0]), plate_truth(cam, T[1]), plate_truth(cam, T[2])};
  const FrameTruth* frames[] = {&t[0], &t[1], &t[2]};
  s.add_set(frames, T, cam, 1);
  const double fx = 79 * 0.15 / 100, fy = 39 * 0.15 / 100;  // footprint 118.5 × 58.5 mm
  EXPECT_NEAR(s.seen_area_m2() / ((fx - 0.04) * fy), 1.0, 0.01);
}

TEST(SeenSurface, OccludedPointsAreNotSeen) {
  const auto cam = small_camera();
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0.25e-3;
  SeenSurface s(plate(), c);
  const Pose3 T = looking_down(0, 0, 0.15);
  // In the last frame an occluder 20 mm above the plate covers x < 0 (as seen along the rays).
  const FrameTruth clear = plate_truth(cam, T), blocked = plate_truth(cam, T, 0.02, 0.0);
  const FrameTruth* frames[] = {&clear, &clear, &blocked};
  const Pose3 poses[] = {T, T, T};
  s.add_set(frames, poses, cam, 1);
  // The occluder at z = 0.02 hides the plate points whose ray crosses z = 0.02 at x < 0, i.e.
  // plate x < 0 (the rays are symmetric about x = 0 for the centred camera): half the view.
  EXPECT_NEAR(s.seen_area_m2() / (0.5 * footprint_m2(cam, 0.15)), 1.0, 0.02);
  // The same occluder 0.5 mm above the plate is within the tolerance (1 mm): all seen.
  SeenSurface s2(plate(), c);
  const FrameTruth near_plate = plate_truth(cam, T, 0.0005, 0.0);
  const FrameTruth* frames2[] = {&clear, &clear, &near_plate};
  s2.add_set(frames2, poses, cam, 1);
  EXPECT_NEAR(s2.seen_area_m2() / footprint_m2(cam, 0.15), 1.0, 0.01);
}

TEST(SeenSurface, ViewFiltersApplyAtTheReference) {
  const auto cam = small_camera();
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0.5e-3;
  // Tilted 15° about x: inclination 15° > 10°: nothing seen; with a 20° limit: seen.
  Pose3 T = looking_down(0, 0, 0.15);
  T.linear() =
      T.linear() *
      Eigen::AngleAxisd(geometry::deg_to_rad(15), Eigen::Vector3d::UnitX()).toRotationMatrix();
  const FrameTruth t = plate_truth(cam, T);
  const FrameTruth* frames[] = {&t};
  const Pose3 poses[] = {T};
  SeenSurface s(plate(), c);
  s.add_set(frames, poses, cam, 0);
  EXPECT_EQ(s.seen_area_m2(), 0.0);
  c.max_inclination_deg = 20;
  SeenSurface s20(plate(), c);
  s20.add_set(frames, poses, cam, 0);
  EXPECT_GT(s20.seen_area_m2(), 0.5 * footprint_m2(cam, 0.15));
  // Distance window [0.12, 0.14]: a camera 0.15 m above the plate sees nothing.
  SeenSurfaceConfig cd;
  cd.sample_spacing_m = 0.5e-3;
  cd.max_distance_m = 0.14;
  SeenSurface sd(plate(), cd);
  const Pose3 Td = looking_down(0, 0, 0.15);
  const FrameTruth td = plate_truth(cam, Td);
  const FrameTruth* fd[] = {&td};
  const Pose3 pd[] = {Td};
  sd.add_set(fd, pd, cam, 0);
  EXPECT_EQ(sd.seen_area_m2(), 0.0);
}

TEST(SeenSurface, BadInputIsRefusedWithAReason) {
  SeenSurfaceConfig c;
  c.sample_spacing_m = 0;
  EXPECT_THROW(SeenSurface(plate(), c), std::invalid_argument);
  c.sample_spacing_m = 1e-7;  // 4e12 samples on the plate
  EXPECT_THROW(SeenSurface(plate(), c), std::invalid_argument);
  SeenSurface s(plate());
  const auto cam = small_camera();
  const Pose3 T = looking_down(0, 0, 0.15);
  const FrameTruth t = plate_truth(cam, T);
  const FrameTruth* frames[] = {&t, &t};
  const Pose3 one[] = {T};
  EXPECT_THROW(s.add_set(frames, one, cam, 0), std::invalid_argument);
  const Pose3 two[] = {T, T};
  EXPECT_THROW(s.add_set(frames, two, cam, 2), std::invalid_argument);
  FrameTruth wrong = t;
  wrong.width = 10;
  const FrameTruth* bad[] = {&t, &wrong};
  EXPECT_THROW(s.add_set(bad, two, cam, 0), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::sim
