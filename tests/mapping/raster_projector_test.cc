// RasterProjector behaviour on small generated meshes: fill rule, coverage, SSE2 == AVX2,
// baselines == raster, degenerate input, the visibility query, agreement with Embree.
#include "mapping/raster_projector.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <limits>
#include <random>

#include "mapping/embree_projector.h"
#include "mapping/internal/raster_common.h"
#include "mapping/internal/raster_setup.h"
#include "mapping/surface_projector.h"
#include "tests/mapping/test_meshes.h"

namespace cfrp::mapping {
namespace {

using geometry::Pose3;
using testing::look_at;
using testing::make_box;
using testing::make_camera;
using testing::make_grid;

std::size_t count_hits(const ProjectionBuffers& b) {
  std::size_t n = 0;
  for (std::size_t i = 0; i < b.num_pixels(); ++i) n += b.triangle_id[i] >= 0;
  return n;
}

TEST(RasterProjector, SingleTriangleFrontVisibleBackCulled) {
  // CCW seen from +Z: normal +Z.
  geometry::TriangleMesh tri({{-0.05f, -0.05f, 0.f}, {0.05f, -0.05f, 0.f}, {0.f, 0.05f, 0.f}},
                             {{0, 1, 2}});
  const auto cam = make_camera();
  RasterProjector rp(tri);
  ProjectionBuffers out;
  const Pose3 above = look_at({0, 0, 0.2}, {0, 0, 0}, {1, 0, 0});
  ASSERT_EQ(rp.project(cam, above, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
  const std::size_t hits = count_hits(out);
  EXPECT_GT(hits, 1000u);
  // Centre pixel: depth 0.2, point at the origin.
  const std::size_t c = static_cast<std::size_t>(59) * 160 + 79;
  EXPECT_EQ(out.triangle_id[c], 0);
  EXPECT_NEAR(out.depth_m[c], 0.2, 1e-4);
  EXPECT_NEAR(out.point_z[c], 0.0, 1e-7);
  // Barycentrics reproduce the point.
  const Eigen::Vector3f p = (1 - out.bary1[c] - out.bary2[c]) * tri.vertices()[0] +
                            out.bary1[c] * tri.vertices()[1] + out.bary2[c] * tri.vertices()[2];
  EXPECT_LT((p - out.point(c)).norm(), 1e-6);
  const Pose3 below = look_at({0, 0, -0.2}, {0, 0, 0}, {1, 0, 0});
  ASSERT_EQ(rp.project(cam, below, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
  EXPECT_EQ(count_hits(out), 0u);
  EmbreeProjector ep(tri);
  ASSERT_EQ(ep.project(cam, below, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
  EXPECT_EQ(count_hits(out), 0u);
  ASSERT_EQ(ep.project(cam, above, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
  EXPECT_NEAR(static_cast<double>(count_hits(out)), static_cast<double>(hits), 0.01 * hits);
}

// A fan of triangles around a vertex that sits exactly on a pixel centre, with edges through
// pixel centres: every sample inside the fan is covered by exactly one triangle.
TEST(RasterProjector, FanAroundPixelCentreHasNoCracksAndNoDoubleCoverage) {
  const auto cam = make_camera(64, 64, 100.0);  // cx = cy = 31.5
  // Camera at z = 1 looking down -Z with image x = +X, y = -Y; plane z = 0. Pixel (u, v) sees
  // X = (u - 31.5)/100, Y = -(v - 31.5)/100. The apex at pixel (32, 32): X = 0.005, Y = -0.005.
  const Pose3 T = look_at({0, 0, 1}, {0, 0, 0}, {1, 0, 0});
  const int kSpokes = 12;
  std::vector<Eigen::Vector3f> v = {{0.005f, -0.005f, 0.f}};
  for (int k = 0; k < kSpokes; ++k) {
    const double a = 2 * geometry::kPi * k / kSpokes;
    v.emplace_back(static_cast<float>(0.005 + 1.0 * std::cos(a)),
                   static_cast<float>(-0.005 + 1.0 * std::sin(a)), 0.f);
  }
  // Spokes at 0°, 90°, 180°, 270° run exactly through rows/columns of pixel centres.
  std::vector<Eigen::Vector3i> f;
  for (int k = 0; k < kSpokes; ++k) f.emplace_back(0, 1 + k, 1 + (k + 1) % kSpokes);
  geometry::TriangleMesh fan(v, f);
  ProjectionBuffers out;
  RasterProjector all(fan);
  ASSERT_EQ(all.project(cam, T, ProjectionMode::kDepthOnly, out), ProjectionStatus::kOk);
  std::vector<int> coverage(out.num_pixels(), 0);
  for (int k = 0; k < kSpokes; ++k) {
    geometry::TriangleMesh one(v, {f[k]});
    RasterProjector rp(one);
    ProjectionBuffers b;
    ASSERT_EQ(rp.project(cam, T, ProjectionMode::kDepthOnly, b), ProjectionStatus::kOk);
    for (std::size_t i = 0; i < b.num_pixels(); ++i) coverage[i] += b.triangle_id[i] >= 0;
  }
  for (std::size_t i = 0; i < out.num_pixels(); ++i) {
    ASSERT_LE(coverage[i], 1) << "pixel " << i << " covered twice";
    // The fan (radius 1 m) spans the whole 64×64 view (±0.32 m): no holes.
    ASSERT_EQ(coverage[i], 1) << "pixel " << i << " not covered";
    ASSERT_GE(out.triangle_id[i], 0);
  }
  // The apex pixel belongs to exactly one triangle.
  EXPECT_EQ(coverage[32 * 64 + 32], 1);
}

TEST(RasterProjector, WatertightSurfaceFillingTheViewLeavesNoHole) {
  const auto mesh = make_grid(0.6, 100, 0.3);
  const auto cam = make_camera(200, 100, 250.0);
  RasterProjector rp(mesh);
  ProjectionBuffers out;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int k = 0; k < 60; ++k) {
    const double tilt = geometry::deg_to_rad(45.0 * (k % 7) / 6.0);
    const double az = 2 * geometry::kPi * (u(rng) + 1) / 2;
    const Eigen::Vector3d target(0.05 * u(rng), 0.05 * u(rng), 0);
    const Eigen::Vector3d dir(std::sin(tilt) * std::cos(az), std::sin(tilt) * std::sin(az),
                              std::cos(tilt));
    const Pose3 T = look_at(target + 0.15 * dir, target, Eigen::Vector3d(-std::sin(az), std::cos(az), 0));
    ASSERT_EQ(rp.project(cam, T, ProjectionMode::kDepthOnly, out), ProjectionStatus::kOk);
    ASSERT_EQ(count_hits(out), out.num_pixels()) << "pose " << k;
  }
}

// SSE2 (4 lanes), AVX2 (8) and AVX-512 (16) kernels give the same bits for every output: small
// triangles (the per-sample int32 path), and a coarse grid whose triangles span hundreds of
// pixels (the span path); odd width and height (SIMD tails).
TEST(RasterProjector, Sse2Avx2Avx512AreBitIdentical) {
  if (!internal::cpu_has_avx2_fma()) GTEST_SKIP() << "CPU has no AVX2/FMA";
  if (!internal::cpu_has_avx512()) {
    std::printf("note: no AVX-512 on this CPU, comparing SSE2 and AVX2 only\n");
  }
  const auto cam = make_camera(203, 101, 240.0);
  for (const int cells : {80, 6}) {
    const auto mesh = make_grid(0.3, cells, 0.3 / cells);
    RasterProjectorConfig c;
    c.backend = RasterBackend::kSse2;
    RasterProjector sse(mesh, c);
    std::vector<std::unique_ptr<RasterProjector>> wide;
    c.backend = RasterBackend::kAvx2;
    wide.push_back(std::make_unique<RasterProjector>(mesh, c));
    if (internal::cpu_has_avx512()) {
      c.backend = RasterBackend::kAvx512;
      wide.push_back(std::make_unique<RasterProjector>(mesh, c));
    }
    ProjectionBuffers a, b;
    std::mt19937 rng(3);
    std::uniform_real_distribution<double> u(-1, 1);
    std::size_t hits = 0;
    for (int k = 0; k < 100; ++k) {
      const Eigen::Vector3d target(0.2 * u(rng), 0.2 * u(rng), 0);
      const Eigen::Vector3d dir = Eigen::Vector3d(0.8 * u(rng), 0.8 * u(rng), 1).normalized();
      const Pose3 T = look_at(target + (0.05 + 0.2 * (u(rng) + 1)) * dir, target,
                              Eigen::Vector3d(u(rng), u(rng), 0.01));
      ASSERT_EQ(sse.project(cam, T, ProjectionMode::kSurfaceWithNormals, a), ProjectionStatus::kOk);
      hits += count_hits(a);
      for (auto& w : wide) {
        ASSERT_EQ(w->project(cam, T, ProjectionMode::kSurfaceWithNormals, b),
                  ProjectionStatus::kOk);
        for (std::size_t i = 0; i < a.num_pixels(); ++i) {
          ASSERT_EQ(a.triangle_id[i], b.triangle_id[i])
              << w->kernel_isa() << " cells " << cells << " pose " << k << " px " << i;
          ASSERT_EQ(std::memcmp(&a.depth_m[i], &b.depth_m[i], 4), 0) << w->kernel_isa() << " px " << i;
          using Plane = std::vector<float> ProjectionBuffers::*;
          for (const Plane v : {Plane{&ProjectionBuffers::point_x}, &ProjectionBuffers::point_y,
                                &ProjectionBuffers::point_z, &ProjectionBuffers::bary1,
                                &ProjectionBuffers::bary2, &ProjectionBuffers::normal_x,
                                &ProjectionBuffers::normal_y, &ProjectionBuffers::normal_z}) {
            ASSERT_EQ(std::memcmp(&(a.*v)[i], &(b.*v)[i], 4), 0) << w->kernel_isa() << " px " << i;
          }
        }
      }
    }
    EXPECT_GT(hits, 100u * a.num_pixels() / 4) << "cells " << cells;  // the views see the grid
  }
}

// The SIMD vertex transforms (AVX2, AVX-512) give every field of CameraFrame::transform bit for
// bit, including the flagged cases (behind or on the near plane, beyond the guard band, NaN and
// infinite coordinates) and a count that is not a whole number of SIMD groups.
TEST(RasterProjector, SimdVertexTransformMatchesTheScalarSnap) {
  std::vector<internal::Isa> isas;
  if (internal::cpu_has_avx2_fma()) isas.push_back(internal::Isa::kAvx2);
  if (internal::cpu_has_avx512()) isas.push_back(internal::Isa::kAvx512);
  if (isas.empty()) GTEST_SKIP() << "CPU has neither AVX2/FMA nor AVX-512";
  geometry::CameraIntrinsics k;
  k.width = 203, k.height = 101, k.fx = 240.0, k.fy = 250.0, k.cx = 101.3, k.cy = 49.8;
  const Pose3 T = look_at(Eigen::Vector3d(0.01, -0.02, 0.2), Eigen::Vector3d(0.0, 0.01, 0.0),
                          Eigen::Vector3d(0.3, 1.0, 0.0));
  internal::CameraFrame f;
  f.init(k, T, 0.01);
  std::vector<Eigen::Vector3f> pts;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-0.3f, 0.3f);
  for (int i = 0; i < 40; ++i) pts.emplace_back(u(rng), u(rng), 0.5f * u(rng));
  // Behind the camera, on and just past the near plane, far beyond the guard band.
  const Eigen::Vector3d c = T.translation(), z = T.linear().col(2), x = T.linear().col(0);
  const std::vector<Eigen::Vector3d> special = {c - 0.1 * z, c + 0.01 * z, c + 0.0100001 * z,
                                                c + 0.005 * z, c + 1e-4 * z + 0.2 * x,
                                                c + 0.02 * z + 50.0 * x};
  for (const Eigen::Vector3d& p : special) pts.push_back(p.cast<float>());
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  pts.emplace_back(nan, 0.0f, 0.0f);
  pts.emplace_back(0.0f, 0.0f, inf);
  pts.emplace_back(-inf, 0.0f, 0.0f);
  const std::size_t n = pts.size();  // 49: not a whole number of groups
  const std::size_t padded = (n + 7) / 8 * 8;
  std::vector<float> xs(padded), ys(padded), zs(padded);
  for (std::size_t i = 0; i < n; ++i) xs[i] = pts[i].x(), ys[i] = pts[i].y(), zs[i] = pts[i].z();
  std::size_t flagged = 0, outside = 0;
  for (const internal::Isa isa : isas) {
    std::vector<double> px(padded), py(padded), pz(padded);
    std::vector<std::int64_t> X(padded), Y(padded);
    std::vector<std::uint32_t> flags(padded), outcode(padded);
    const internal::CamVertexPlanes planes{px.data(), py.data(), pz.data(), X.data(),
                                           Y.data(), flags.data(), outcode.data()};
    internal::transform_vertices(isa, xs.data(), ys.data(), zs.data(), n, f, planes);
    for (std::size_t i = 0; i < n; ++i) {
      internal::CamVertex want;
      const float p[3] = {xs[i], ys[i], zs[i]};
      f.transform(p, want);
      const internal::CamVertex got = planes.get(i);
      for (int a = 0; a < 3; ++a) {
        EXPECT_TRUE(std::memcmp(&got.p[a], &want.p[a], sizeof(double)) == 0 ||
                    (std::isnan(got.p[a]) && std::isnan(want.p[a])))
            << "point " << i << " axis " << a << ": " << got.p[a] << " vs " << want.p[a];
      }
      EXPECT_EQ(got.X, want.X) << "point " << i;
      EXPECT_EQ(got.Y, want.Y) << "point " << i;
      EXPECT_EQ(got.flags, want.flags) << "point " << i;
      EXPECT_EQ(got.outcode, want.outcode) << "point " << i;
      flagged += want.flags != 0;
      outside += want.flags == 0 && want.outcode != 0;
    }
  }
  // The cases above reach every branch of the snap.
  EXPECT_GE(flagged, 6u * isas.size());
  EXPECT_GE(outside, 1u * isas.size());
}

// The z-buffer is not cleared per frame (the resolve pass leaves it empty for the next one):
// a projector reused across poses and image sizes (including widths with the same padded row
// stride, whose padding columns the raster pass may have written) gives exactly the pixels of
// a fresh projector.
TEST(RasterProjector, ReusedProjectorMatchesFreshOneAcrossImageSizes) {
  const auto mesh = make_grid(0.3, 60, 0.3);
  const int widths[] = {160, 159, 161, 160, 150, 159, 160};
  for (const char* backend : {"raster", "raster-sse2", "rect"}) {
    auto reused = make_surface_projector(backend, mesh);
    ProjectionBuffers a, b;
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> u(-1, 1);
    for (int k = 0; k < 28; ++k) {
      const int w = widths[k % 7];
      const auto cam = make_camera(w, 80, 200.0);
      const Eigen::Vector3d target(0.1 * u(rng), 0.1 * u(rng), 0);
      const Eigen::Vector3d dir = Eigen::Vector3d(0.6 * u(rng), 0.6 * u(rng), 1).normalized();
      const Pose3 T = look_at(target + (0.08 + 0.1 * (u(rng) + 1)) * dir, target,
                              Eigen::Vector3d(u(rng), u(rng), 0.01));
      auto fresh = make_surface_projector(backend, mesh);
      ASSERT_EQ(reused->project(cam, T, ProjectionMode::kSurface, a), ProjectionStatus::kOk);
      ASSERT_EQ(fresh->project(cam, T, ProjectionMode::kSurface, b), ProjectionStatus::kOk);
      ASSERT_GT(count_hits(a), a.num_pixels() / 2) << backend << " pose " << k;
      ASSERT_EQ(a.triangle_id, b.triangle_id) << backend << " pose " << k << " width " << w;
      for (std::size_t i = 0; i < a.num_pixels(); ++i) {
        ASSERT_EQ(std::memcmp(&a.depth_m[i], &b.depth_m[i], 4), 0) << backend << " px " << i;
        ASSERT_EQ(std::memcmp(&a.bary1[i], &b.bary1[i], 4), 0) << backend << " px " << i;
      }
    }
  }
}

TEST(RasterProjector, BaselinesProduceTheSamePixels) {
  const auto mesh = make_grid(0.3, 40, 0.3);
  const auto cam = make_camera(160, 80, 200.0);
  auto raster = make_surface_projector("raster-sse2", mesh);
  auto rect = make_surface_projector("rect", mesh);
  auto scan = make_surface_projector("scanline-all", mesh);
  ProjectionBuffers a, b, c;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int k = 0; k < 30; ++k) {
    const Eigen::Vector3d target(0.2 * u(rng), 0.2 * u(rng), 0);
    const Eigen::Vector3d dir = Eigen::Vector3d(0.6 * u(rng), 0.6 * u(rng), 1).normalized();
    const Pose3 T = look_at(target + 0.15 * dir, target, Eigen::Vector3d(u(rng), u(rng), 0.01));
    ASSERT_EQ(raster->project(cam, T, ProjectionMode::kSurface, a), ProjectionStatus::kOk);
    ASSERT_EQ(rect->project(cam, T, ProjectionMode::kSurface, b), ProjectionStatus::kOk);
    ASSERT_EQ(scan->project(cam, T, ProjectionMode::kSurface, c), ProjectionStatus::kOk);
    ASSERT_EQ(a.triangle_id, b.triangle_id) << "rect, pose " << k;
    ASSERT_EQ(a.triangle_id, c.triangle_id) << "scanline-all, pose " << k;
    for (std::size_t i = 0; i < a.num_pixels(); ++i) {
      ASSERT_EQ(std::memcmp(&a.depth_m[i], &b.depth_m[i], 4), 0);
      ASSERT_EQ(std::memcmp(&a.depth_m[i], &c.depth_m[i], 4), 0);
    }
  }
}

TEST(RasterProjector, RejectsNonFiniteAndNonRigidPoses) {
  const auto mesh = make_grid(0.1, 4);
  const auto cam = make_camera();
  for (const char* backend : {"raster", "raster-sse2", "embree-packet", "embree-1", "rect",
                              "scanline-all"}) {
    auto p = make_surface_projector(backend, mesh);
    ProjectionBuffers out;
    Pose3 T = look_at({0, 0, 0.2}, {0, 0, 0});
    ASSERT_EQ(p->project(cam, T, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
    EXPECT_GT(count_hits(out), 0u);
    Pose3 bad = T;
    bad.translation().x() = std::numeric_limits<double>::quiet_NaN();
    EXPECT_EQ(p->project(cam, bad, ProjectionMode::kSurface, out), ProjectionStatus::kInvalidPose)
        << backend;
    EXPECT_FALSE(out.valid);
    EXPECT_EQ(count_hits(out), 0u) << "buffers must read as no hit after an error";
    bad = T;
    bad.linear()(1, 1) = std::numeric_limits<double>::infinity();
    EXPECT_EQ(p->project(cam, bad, ProjectionMode::kDepthOnly, out),
              ProjectionStatus::kInvalidPose);
    bad = T;
    bad.linear() *= 1.1;  // scaled: not rigid
    EXPECT_EQ(p->project(cam, bad, ProjectionMode::kDepthOnly, out),
              ProjectionStatus::kInvalidPose);
    bad = T;
    bad.linear().col(0) *= -1;  // reflection: det -1
    EXPECT_EQ(p->project(cam, bad, ProjectionMode::kDepthOnly, out),
              ProjectionStatus::kInvalidPose);
    std::uint8_t vis = 0;
    const Eigen::Vector3f pt(0, 0, 0);
    EXPECT_EQ(check_visibility(out, {&pt, 1}, 1e-3, {&vis, 1}).status,
              ProjectionStatus::kInvalidArgument);
  }
}

TEST(RasterProjector, DegenerateViewsAndMeshes) {
  const auto cam = make_camera();
  const auto box = make_box({-0.1, -0.1, 0}, {0.1, 0.1, 0.05});
  RasterProjector rp(box);
  EmbreeProjector ep(box);
  ProjectionBuffers out;
  // Camera inside the closed box: only back faces around it, nothing is seen.
  for (const Pose3& T : {look_at({0, 0, 0.025}, {0.05, 0.02, 0.01}),
                         look_at({0.01, 0.02, 0.03}, {0, 0, 0.2})}) {
    ASSERT_EQ(rp.project(cam, T, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
    EXPECT_EQ(count_hits(out), 0u);
    ASSERT_EQ(ep.project(cam, T, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
    EXPECT_EQ(count_hits(out), 0u);
  }
  // Pointing away from the part, and the part entirely behind the camera.
  ASSERT_EQ(rp.project(cam, look_at({0, 0, 0.3}, {0, 0, 1}), ProjectionMode::kSurface, out),
            ProjectionStatus::kOk);
  EXPECT_EQ(count_hits(out), 0u);
  ASSERT_EQ(rp.project(cam, look_at({0.5, 0.5, 0.3}, {1, 1, 0.3}), ProjectionMode::kSurface, out),
            ProjectionStatus::kOk);
  EXPECT_EQ(count_hits(out), 0u);
  // Camera just above the top face (closer than the near plane to the surface elsewhere):
  // clipping, then whatever is beyond; agree with Embree.
  ProjectionBuffers e;
  for (const Pose3& T : {look_at({0, 0, 0.052}, {0.3, 0.1, 0.0}),
                         look_at({0.098, 0.0, 0.06}, {0.3, 0.0, -0.2})}) {
    ASSERT_EQ(rp.project(cam, T, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
    ASSERT_EQ(ep.project(cam, T, ProjectionMode::kSurface, e), ProjectionStatus::kOk);
    std::size_t agree = 0;
    for (std::size_t i = 0; i < out.num_pixels(); ++i) agree += out.triangle_id[i] == e.triangle_id[i];
    EXPECT_GE(static_cast<double>(agree), 0.995 * out.num_pixels());
  }
  // Zero-area faces are never hit; a mesh of one face works.
  geometry::TriangleMesh zero({{0, 0, 0}, {0.1f, 0, 0}, {0.2f, 0, 0}, {0, 0.1f, 0}},
                              {{0, 1, 2}, {0, 1, 3}, {1, 1, 3}});
  RasterProjector rz(zero);
  EmbreeProjector ez(zero);
  // Off the exact pixel grid: a sample centre on the open hypotenuse is a tie (the fill rule
  // excludes it, Embree includes it).
  const Pose3 T = look_at({0.03013, 0.03027, 0.2}, {0.03013, 0.03027, 0});
  ASSERT_EQ(rz.project(cam, T, ProjectionMode::kSurface, out), ProjectionStatus::kOk);
  ASSERT_EQ(ez.project(cam, T, ProjectionMode::kSurface, e), ProjectionStatus::kOk);
  std::size_t hits = 0, agree = 0;
  for (std::size_t i = 0; i < out.num_pixels(); ++i) {
    ASSERT_TRUE(out.triangle_id[i] == -1 || out.triangle_id[i] == 1);
    hits += out.triangle_id[i] == 1;
    agree += out.triangle_id[i] == e.triangle_id[i];
  }
  EXPECT_GT(hits, 100u);
  EXPECT_GE(static_cast<double>(agree), 0.999 * out.num_pixels());
}

TEST(RasterProjector, ImageTooLargeIsRejected) {
  const auto mesh = make_grid(0.1, 4);
  geometry::CameraIntrinsics k;
  k.width = kMaxImageSide + 1;
  k.height = 2;
  k.fx = k.fy = 100;
  k.cx = k.width / 2.0;
  k.cy = 1;
  RasterProjector rp(mesh);
  ProjectionBuffers out;
  EXPECT_EQ(rp.project(geometry::PinholeCamera(k), look_at({0, 0, 0.2}, {0, 0, 0}),
                       ProjectionMode::kDepthOnly, out),
            ProjectionStatus::kInvalidCamera);
}

TEST(RasterProjector, ConfigValidationListsEveryProblem) {
  RasterProjectorConfig c;
  c.near_m = -1;
  c.cluster_size = 3;
  EXPECT_EQ(c.validate().size(), 2u);
  EXPECT_THROW(RasterProjector(make_grid(0.1, 2), c), std::invalid_argument);
  EXPECT_THROW(make_surface_projector("raster-sse3", make_grid(0.1, 2)), std::invalid_argument);
}

TEST(CheckVisibility, DepthTestWithTolerance) {
  const auto box = make_box({-0.05, -0.05, 0}, {0.05, 0.05, 0.05});
  const auto cam = make_camera();
  RasterProjector rp(box);
  ProjectionBuffers view;
  const Pose3 T = look_at({0, 0, 0.25}, {0, 0, 0});
  ASSERT_EQ(rp.project(cam, T, ProjectionMode::kDepthOnly, view), ProjectionStatus::kOk);
  const std::vector<Eigen::Vector3f> pts = {
      {0.01f, 0.01f, 0.05f},   // on the top face: visible
      {0.01f, 0.01f, 0.0f},    // bottom face under it: occluded
      {0.01f, 0.01f, 0.049f},  // 1 mm below the top: occluded at 0.5 mm tolerance
      {0.0f, 0.0f, 0.1f},      // in front of the box: visible
      {0.0f, 0.0f, 0.30f},     // behind the camera
      {1.0f, 0.0f, 0.0f},      // outside the image
      {std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f},
  };
  std::vector<std::uint8_t> vis(pts.size(), 7);
  const auto r = check_visibility(view, pts, 5e-4, vis);
  ASSERT_EQ(r.status, ProjectionStatus::kOk);
  EXPECT_EQ(r.num_visible, 2u);
  EXPECT_EQ(vis, (std::vector<std::uint8_t>{1, 0, 0, 1, 0, 0, 0}));
  std::vector<std::uint8_t> wrong(2);
  EXPECT_EQ(check_visibility(view, pts, 5e-4, wrong).status, ProjectionStatus::kInvalidArgument);
}

TEST(RasterProjector, NormalsAreUnitAndFollowTheSurface) {
  const auto mesh = make_grid(0.2, 20);
  const auto cam = make_camera();
  RasterProjector rp(mesh);
  ProjectionBuffers out;
  ASSERT_EQ(rp.project(cam, look_at({0.01, 0, 0.2}, {0, 0, 0}), ProjectionMode::kSurfaceWithNormals,
                       out),
            ProjectionStatus::kOk);
  for (std::size_t i = 0; i < out.num_pixels(); ++i) {
    ASSERT_GE(out.triangle_id[i], 0);
    ASSERT_NEAR(out.normal(i).norm(), 1.0, 1e-5);
    ASSERT_GT(out.normal_z[i], 0.8);
  }
}

}  // namespace
}  // namespace cfrp::mapping
