// Small meshes and views for the projector tests (header-only, test code).
#pragma once

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"

namespace cfrp::mapping::testing {

inline geometry::PinholeCamera make_camera(int w = 160, int h = 120, double f = 200.0) {
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = f;
  k.cx = (w - 1) / 2.0;
  k.cy = (h - 1) / 2.0;
  return geometry::PinholeCamera(k);
}

// Camera at `eye` looking at `target` (part frame), +X of the image roughly along x_hint.
inline geometry::Pose3 look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target,
                               const Eigen::Vector3d& x_hint = Eigen::Vector3d::UnitX()) {
  return geometry::look_at(eye, target, x_hint);
}

// A z = height plane over [-s, s]², n×n quads, faces up (+Z), vertices jittered in x, y.
inline geometry::TriangleMesh make_grid(double s, int n, double jitter = 0.0, double height = 0.0,
                                        unsigned seed = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-jitter, jitter);
  std::vector<Eigen::Vector3f> v;
  std::vector<Eigen::Vector3i> f;
  const double step = 2 * s / n;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      const bool border = i == 0 || j == 0 || i == n || j == n;
      const double jx = border ? 0 : u(rng) * step, jy = border ? 0 : u(rng) * step;
      v.emplace_back(static_cast<float>(-s + i * step + jx), static_cast<float>(-s + j * step + jy),
                     static_cast<float>(height + 0.002 * std::sin(3.0 * i) * std::cos(2.0 * j)));
    }
  }
  auto id = [n](int i, int j) { return j * (n + 1) + i; };
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      f.emplace_back(id(i, j), id(i + 1, j), id(i + 1, j + 1));
      f.emplace_back(id(i, j), id(i + 1, j + 1), id(i, j + 1));
    }
  }
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

// Closed axis-aligned box [lo, hi], faces outward.
inline geometry::TriangleMesh make_box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  std::vector<Eigen::Vector3f> v;
  for (int k = 0; k < 8; ++k) {
    v.emplace_back(static_cast<float>((k & 1) ? hi.x() : lo.x()),
                   static_cast<float>((k & 2) ? hi.y() : lo.y()),
                   static_cast<float>((k & 4) ? hi.z() : lo.z()));
  }
  std::vector<Eigen::Vector3i> f = {
      {0, 2, 3}, {0, 3, 1},  // z = lo (normal -Z)
      {4, 5, 7}, {4, 7, 6},  // z = hi (+Z)
      {0, 1, 5}, {0, 5, 4},  // y = lo (-Y)
      {2, 6, 7}, {2, 7, 3},  // y = hi (+Y)
      {0, 4, 6}, {0, 6, 2},  // x = lo (-X)
      {1, 3, 7}, {1, 7, 5},  // x = hi (+X)
  };
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

}  // namespace cfrp::mapping::testing
