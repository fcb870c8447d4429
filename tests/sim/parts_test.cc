// Procedural parts (sim/parts.h): face counts, exact bounding boxes, closed manifold solids with
// outward normals, smooth height-field tops, and self-occlusion of the complex part.
#include "sim/parts.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <map>
#include <numbers>
#include <unordered_map>

namespace cfrp::sim {
namespace {

constexpr double kPi = std::numbers::pi;

struct PartSpec {
  std::string name;
  double size_x_mm, size_y_mm, size_z_mm;
  int faces;
};

const PartSpec kSpecs[] = {
    {"three_hills", 400, 400, 20, 5974},
    {"spherical_bump", 700, 700, 120, 6246},
    {"complex_part", 900, 900, 160, 81690},
};

// Each part is built once per test binary.
const geometry::TriangleMesh& part(const std::string& name) {
  static std::map<std::string, geometry::TriangleMesh> cache;
  auto it = cache.find(name);
  if (it == cache.end()) {
    std::optional<geometry::TriangleMesh> mesh = make_named_part(name);
    EXPECT_TRUE(mesh.has_value()) << name;
    it = cache.emplace(name, mesh ? std::move(*mesh) : geometry::TriangleMesh{}).first;
  }
  return it->second;
}

class PartTest : public ::testing::TestWithParam<PartSpec> {};

TEST_P(PartTest, FaceCountWithinFivePercent) {
  const PartSpec& spec = GetParam();
  const auto& mesh = part(spec.name);
  EXPECT_NEAR(static_cast<double>(mesh.num_faces()), spec.faces, 0.05 * spec.faces);
}

TEST_P(PartTest, BoundingBoxIsExactAndInPartFrame) {
  const PartSpec& spec = GetParam();
  const auto& b = part(spec.name).bounds();
  constexpr double kTol = 1e-4;  // 0.1 mm
  EXPECT_NEAR(b.min.x(), -spec.size_x_mm * 5e-4, kTol);
  EXPECT_NEAR(b.max.x(), spec.size_x_mm * 5e-4, kTol);
  EXPECT_NEAR(b.min.y(), -spec.size_y_mm * 5e-4, kTol);
  EXPECT_NEAR(b.max.y(), spec.size_y_mm * 5e-4, kTol);
  EXPECT_NEAR(b.min.z(), 0.0, kTol);
  EXPECT_NEAR(b.max.z(), spec.size_z_mm * 1e-3, kTol);
}

TEST_P(PartTest, EveryEdgeSharedByExactlyTwoOppositelyOrientedFaces) {
  const auto& mesh = part(GetParam().name);
  const std::uint64_t nv = mesh.num_vertices();
  std::unordered_map<std::uint64_t, int> directed;
  for (const Eigen::Vector3i& f : mesh.faces()) {
    for (int k = 0; k < 3; ++k) {
      const std::uint64_t a = static_cast<std::uint64_t>(f[k]);
      const std::uint64_t b = static_cast<std::uint64_t>(f[(k + 1) % 3]);
      ASSERT_NE(a, b) << "face with a repeated vertex";
      ++directed[a * nv + b];
    }
  }
  int bad = 0;
  for (const auto& [key, count] : directed) {
    const std::uint64_t a = key / nv, b = key % nv;
    const auto rev = directed.find(b * nv + a);
    if (count != 1 || rev == directed.end() || rev->second != 1) ++bad;
  }
  EXPECT_EQ(bad, 0) << "directed edges used twice or without an opposite twin";
  // Euler characteristic of a closed genus-0 surface: V − E + F = 2.
  const long long e = static_cast<long long>(directed.size()) / 2;
  EXPECT_EQ(
      static_cast<long long>(mesh.num_vertices()) - e + static_cast<long long>(mesh.num_faces()),
      2);
}

TEST_P(PartTest, NoDegenerateFaces) {
  const auto& mesh = part(GetParam().name);
  double min_area = 1e9;
  for (double a : mesh.face_areas()) min_area = std::min(min_area, a);
  EXPECT_GT(min_area, 1e-9) << "smallest face " << min_area * 1e6 << " mm²";
}

TEST_P(PartTest, NormalsPointOutward) {
  const PartSpec& spec = GetParam();
  const auto& mesh = part(spec.name);
  double volume = 0;  // divergence theorem: Σ v0 · (v1 × v2) / 6
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d a = mesh.vertex(fi, 0).cast<double>(),
                          b = mesh.vertex(fi, 1).cast<double>(),
                          c = mesh.vertex(fi, 2).cast<double>();
    volume += a.dot(b.cross(c)) / 6.0;
  }
  const double box = spec.size_x_mm * spec.size_y_mm * spec.size_z_mm * 1e-9;
  EXPECT_GT(volume, 0.05 * box);
  EXPECT_LT(volume, box);

  // Bottom faces face −Z, side walls face out of their side, every other (top) face has n_z > 0.
  const double hx = spec.size_x_mm * 5e-4, hy = spec.size_y_mm * 5e-4;
  int top = 0, bad = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d n = mesh.face_normals()[f].cast<double>();
    auto all = [&](auto pred) {
      return pred(mesh.vertex(fi, 0)) && pred(mesh.vertex(fi, 1)) && pred(mesh.vertex(fi, 2));
    };
    auto on = [](double v, double target) { return std::abs(v - target) < 1e-6; };
    if (all([&](const Eigen::Vector3f& p) { return on(p.z(), 0); })) {
      bad += n.z() > -0.999;
    } else if (all([&](const Eigen::Vector3f& p) { return on(p.x(), -hx); })) {
      bad += n.x() > -0.999;
    } else if (all([&](const Eigen::Vector3f& p) { return on(p.x(), hx); })) {
      bad += n.x() < 0.999;
    } else if (all([&](const Eigen::Vector3f& p) { return on(p.y(), -hy); })) {
      bad += n.y() > -0.999;
    } else if (all([&](const Eigen::Vector3f& p) { return on(p.y(), hy); })) {
      bad += n.y() < 0.999;
    } else {
      ++top;
      bad += n.z() <= 0;
    }
  }
  EXPECT_EQ(bad, 0);
  EXPECT_GT(top, 0.9 * mesh.num_faces());
}

INSTANTIATE_TEST_SUITE_P(AllParts, PartTest, ::testing::ValuesIn(kSpecs),
                         [](const auto& param_info) { return param_info.param.name; });

TEST(PartsTest, NamesAndLookup) {
  ASSERT_EQ(part_names(),
            (std::vector<std::string>{"three_hills", "spherical_bump", "complex_part"}));
  EXPECT_FALSE(make_named_part("four_hills").has_value());
  EXPECT_FALSE(make_named_part("").has_value());
}

TEST(PartsTest, ThreeHillsFlanksAreSmoothNotVertical) {
  const auto& mesh = part("three_hills");
  double min_nz = 1;
  int raised = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const Eigen::Vector3f n = mesh.face_normals()[f];
    const int fi = static_cast<int>(f);
    const bool top = mesh.vertex(fi, 0).z() > 1e-6 && mesh.vertex(fi, 1).z() > 1e-6 &&
                     mesh.vertex(fi, 2).z() > 1e-6 && std::abs(n.z()) > 1e-3;
    if (!top) continue;
    min_nz = std::min(min_nz, static_cast<double>(n.z()));
    raised += mesh.vertex(fi, 0).z() > 0.0075;
  }
  EXPECT_GT(min_nz, std::cos(60.0 * kPi / 180.0)) << "a flank steeper than 60°";
  EXPECT_LT(min_nz, std::cos(20.0 * kPi / 180.0)) << "no real flank";
  EXPECT_GT(raised, 300);
}

TEST(PartsTest, SphericalBumpApexIsCentralAndPlateIsFlat) {
  const auto& mesh = part("spherical_bump");
  Eigen::Vector3f apex = Eigen::Vector3f::Zero();
  for (const auto& v : mesh.vertices()) {
    if (v.z() > apex.z()) apex = v;
    if (std::hypot(v.x(), v.y()) > 0.2 && v.z() > 1e-6) {  // top plate, not the bottom corners
      EXPECT_NEAR(v.z(), 0.01, 1e-3) << "plate not flat";
    }
  }
  EXPECT_LT(std::hypot(apex.x(), apex.y()), 0.01);
}

// Möller–Trumbore, both sides; hit distance t > eps or -1.
double ray_triangle(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& a,
                    const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d e1 = b - a, e2 = c - a, p = d.cross(e2);
  const double det = e1.dot(p);
  if (std::abs(det) < 1e-18) return -1;
  const Eigen::Vector3d s = o - a;
  const double u = s.dot(p) / det;
  if (u < 0 || u > 1) return -1;
  const Eigen::Vector3d q = s.cross(e1);
  const double v = d.dot(q) / det;
  if (v < 0 || u + v > 1) return -1;
  const double t = e2.dot(q) / det;
  return t > 1e-6 ? t : -1;
}

TEST(PartsTest, ComplexPartSelfOccludesAtSixtyDegrees) {
  const auto& mesh = part("complex_part");
  // Points on the pocket floor on a coarse grid; view directions 60° from +Z at 4 azimuths.
  int samples = 0, occluded = 0;
  std::vector<int> candidates;
  for (std::size_t f = 0; f < mesh.num_faces(); f += 97) {
    if (mesh.face_normals()[f].z() > 0.9) candidates.push_back(static_cast<int>(f));
  }
  for (std::size_t k = 0; k < candidates.size() && samples < 160; k += 3) {
    const int f = candidates[k];
    const Eigen::Vector3d p = (mesh.vertex(f, 0).cast<double>() + mesh.vertex(f, 1).cast<double>() +
                               mesh.vertex(f, 2).cast<double>()) /
                              3.0;
    if (std::abs(p.x()) > 0.33 || std::abs(p.y()) > 0.33) continue;  // inside the pocket
    for (int az = 0; az < 4; ++az) {
      const double phi = az * kPi / 2 + 0.3;
      const Eigen::Vector3d d(std::sin(kPi / 3) * std::cos(phi), std::sin(kPi / 3) * std::sin(phi),
                              std::cos(kPi / 3));
      const Eigen::Vector3d o = p + 1e-5 * Eigen::Vector3d::UnitZ();
      bool hit = false;
      for (std::size_t g = 0; g < mesh.num_faces() && !hit; ++g) {
        if (static_cast<int>(g) == f) continue;
        const int gi = static_cast<int>(g);
        hit =
            ray_triangle(o, d, mesh.vertex(gi, 0).cast<double>(), mesh.vertex(gi, 1).cast<double>(),
                         mesh.vertex(gi, 2).cast<double>()) > 0;
      }
      ++samples;
      occluded += hit;
    }
  }
  ASSERT_GT(samples, 100);
  const double fraction = static_cast<double>(occluded) / samples;
  RecordProperty("occluded_fraction", std::to_string(fraction));
  EXPECT_GT(fraction, 0.05) << "a 60° view should see surfaces hidden behind ribs";
  EXPECT_LT(fraction, 0.9);
}

}  // namespace
}  // namespace cfrp::sim
