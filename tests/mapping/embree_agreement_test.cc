// Acceptance 1 of issue 3: the rasterizer agrees with Embree ray casting on ≥ 500 poses over
// all parts (the three procedural parts and the real plate_holes.STL): real scan-path poses,
// oblique views up to 60° from the surface normal, views partly off the part, close views
// (near-plane clipping) and self-occluding views of complex_part.
//   same triangle id on ≥ 99.9 % of the pixels that either backend hits,
//   |p_raster - p_embree| ≤ 1e-6 m and |Z_raster - Z_embree| ≤ 1e-6 m where the ids agree and
//   the ray meets the surface at ≤ kMaxIncidenceDeg from its normal. Beyond that (grazing rays,
//   on flanks seen obliquely) the ray/plane intersection is ill-conditioned in float (error
//   ∝ 1 / cos incidence) and Embree's points drift by up to ~3e-5 m; there the raster is checked
//   against the exact point instead (the pixel's ray on the face's plane, in double): within
//   1e-6 m at every incidence up to 89.94°, and beyond 1e-6 m on ≤ 1e-6 of the pixels.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>

#include "geometry/mesh.h"
#include "mapping/embree_projector.h"
#include "mapping/raster_projector.h"
#include "sim/parts.h"
#include "sim/scan_path.h"

namespace cfrp::mapping {
namespace {

using geometry::Pose3;

std::filesystem::path data_dir() {
  if (const char* env = std::getenv("CFRP_DATA_DIR")) return env;
  return CFRP_DEFAULT_DATA_DIR;
}

geometry::CameraIntrinsics camera(int w, int h) {
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 1.25 * w;  // 120 × 60 mm at 0.15 m, at any resolution
  k.cx = 0.5 * w - 0.5;
  k.cy = 0.5 * h - 0.5;
  return k;
}

// Views of random surface points facing +Z-ish (area-weighted), tilted up to 60° from the face
// normal, at stand-offs 0.03–0.25 m, with random roll. Points near the outline give views that
// are partly off the part; tilted views over ribs and hills are self-occluding.
std::vector<Pose3> random_views(const geometry::TriangleMesh& mesh, int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<double> cdf;
  std::vector<int> faces;
  double acc = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    if (mesh.face_normals()[f].z() > 0.2f) {
      acc += mesh.face_areas()[f];
      cdf.push_back(acc);
      faces.push_back(static_cast<int>(f));
    }
  }
  std::uniform_real_distribution<double> u01(0, 1);
  std::vector<Pose3> out;
  while (static_cast<int>(out.size()) < n) {
    const double r = u01(rng) * acc;
    const int f = faces[std::lower_bound(cdf.begin(), cdf.end(), r) - cdf.begin()];
    double a = u01(rng), b = u01(rng);
    if (a + b > 1) a = 1 - a, b = 1 - b;
    const Eigen::Vector3d p = (1 - a - b) * mesh.vertex(f, 0).cast<double>() +
                              a * mesh.vertex(f, 1).cast<double>() +
                              b * mesh.vertex(f, 2).cast<double>();
    const Eigen::Vector3d nrm = mesh.face_normals()[f].cast<double>();
    const Eigen::Vector3d t1 = nrm.unitOrthogonal(), t2 = nrm.cross(t1);
    const double tilt = geometry::deg_to_rad(60.0) * std::sqrt(u01(rng));
    const double az = 2 * geometry::kPi * u01(rng);
    const Eigen::Vector3d dir =
        std::cos(tilt) * nrm + std::sin(tilt) * (std::cos(az) * t1 + std::sin(az) * t2);
    const double standoff = 0.03 + 0.22 * u01(rng);
    const double roll = 2 * geometry::kPi * u01(rng);
    const Eigen::Vector3d s1 = dir.unitOrthogonal(), s2 = dir.cross(s1);
    out.push_back(geometry::look_at(p + standoff * dir, p,
                                    std::cos(roll) * s1 + std::sin(roll) * s2));
  }
  return out;
}

constexpr double kMaxIncidenceDeg = 84.0;
constexpr double kMinCosExact = 1e-3;  // 89.94° incidence: the ray nearly in the face's plane

struct Agreement {
  std::size_t pixels = 0, hit_pixels = 0, id_agree_hit = 0, compared = 0, grazing = 0;
  std::size_t grazing_over_tol = 0;
  double max_point_err = 0, max_depth_err = 0, max_bary_err = 0, max_point_err_grazing = 0;
  double max_bary_vs_embree = 0;
  // Against the exact point (the pixel's ray on the face's plane, in double): the raster's
  // largest error where the ray is more than 0.06° off the plane, and its pixels over 1e-6 m at
  // any incidence; Embree's at grazing incidence.
  double max_raster_exact_err = 0, max_grazing_embree_err = 0;
  std::size_t raster_exact_over_tol = 0, grazing_embree_over_tol = 0;
};

void compare(const ProjectionBuffers& r, const ProjectionBuffers& e,
             const geometry::TriangleMesh& mesh, Agreement& a) {
  const double min_cos = std::cos(geometry::deg_to_rad(kMaxIncidenceDeg));
  const Eigen::Matrix3d R = r.T_part_camera.linear();
  const Eigen::Vector3d o = r.T_part_camera.translation();
  const auto& k = r.intrinsics;
  for (std::size_t i = 0; i < r.num_pixels(); ++i) {
    ++a.pixels;
    const bool any = r.triangle_id[i] >= 0 || e.triangle_id[i] >= 0;
    if (!any) continue;
    ++a.hit_pixels;
    if (r.triangle_id[i] != e.triangle_id[i]) continue;
    ++a.id_agree_hit;
    const double dp = (r.point(i).cast<double>() - e.point(i).cast<double>()).norm();
    const double dz = std::abs(double{r.depth_m[i]} - e.depth_m[i]);
    const int u = static_cast<int>(i % static_cast<std::size_t>(r.width));
    const int v = static_cast<int>(i / static_cast<std::size_t>(r.width));
    const Eigen::Vector3d ray =
        (R * Eigen::Vector3d((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0)).normalized();
    const double cos_inc = std::abs(ray.dot(mesh.face_normals()[r.triangle_id[i]].cast<double>()));
    // Each backend against the exact point: the pixel's ray on the face's plane, in double.
    const int f = r.triangle_id[i];
    const Eigen::Vector3d n = mesh.face_normals()[f].cast<double>();
    const Eigen::Vector3d exact =
        o + (n.dot(mesh.vertex(f, 0).cast<double>() - o) / n.dot(ray)) * ray;
    const double er = (r.point(i).cast<double>() - exact).norm();
    const double ee = (e.point(i).cast<double>() - exact).norm();
    if (cos_inc >= kMinCosExact) a.max_raster_exact_err = std::max(a.max_raster_exact_err, er);
    a.raster_exact_over_tol += er > 1e-6;
    if (cos_inc < min_cos) {
      ++a.grazing;
      a.grazing_over_tol += dp > 1e-6;
      a.max_point_err_grazing = std::max(a.max_point_err_grazing, dp);
      a.max_grazing_embree_err = std::max(a.max_grazing_embree_err, ee);
      a.grazing_embree_over_tol += ee > 1e-6;
      continue;
    }
    ++a.compared;
    a.max_point_err = std::max(a.max_point_err, dp);
    a.max_depth_err = std::max(a.max_depth_err, dz);
    // Barycentrics: the raster's must reproduce its point, p(b) = v0 + b1 e1 + b2 e2, and agree
    // with Embree's u, v by the surface offset their difference implies, |Δb1 e1 + Δb2 e2|.
    const Eigen::Vector3d v0 = mesh.vertex(f, 0).cast<double>();
    const Eigen::Vector3d e1 = mesh.vertex(f, 1).cast<double>() - v0;
    const Eigen::Vector3d e2 = mesh.vertex(f, 2).cast<double>() - v0;
    // (For slivers the barycentrics of a float point are ill-conditioned, ∝ edge / height:
    // checked on faces with longest edge ≤ 20 × height.)
    const Eigen::Vector3d pb = v0 + double{r.bary1[i]} * e1 + double{r.bary2[i]} * e2;
    const double longest = std::max({e1.norm(), e2.norm(), (e2 - e1).norm()});
    const double height = e1.cross(e2).norm() / longest;
    if (longest <= 20 * height) {
      a.max_bary_err = std::max(a.max_bary_err, (pb - r.point(i).cast<double>()).norm());
      const double db =
          ((double{r.bary1[i]} - e.bary1[i]) * e1 + (double{r.bary2[i]} - e.bary2[i]) * e2).norm();
      a.max_bary_vs_embree = std::max(a.max_bary_vs_embree, db);
    }
  }
}

TEST(EmbreeAgreement, FiveHundredPosesOverAllParts) {
  struct Part {
    std::string name;
    geometry::TriangleMesh mesh;
  };
  std::vector<Part> parts;
  for (const auto& name : sim::part_names()) parts.push_back({name, *sim::make_named_part(name)});
  const auto plate = data_dir() / "meshes" / "plate_holes.STL";
  const bool have_plate = std::filesystem::exists(plate);
  if (have_plate) {
    parts.push_back({"plate_holes", geometry::load_mesh(plate, {}).mesh});
  } else {
    std::printf("note: %s not found; plate_holes not covered\n", plate.c_str());
  }
  const geometry::PinholeCamera cam(camera(400, 200));
  EmbreeProjectorConfig ec;
  ec.robust = true;  // the reference: watertight traversal
  int total_poses = 0;
  Agreement all;
  for (const Part& part : parts) {
    RasterProjector rp(part.mesh);
    EmbreeProjector ep(part.mesh, ec);
    std::vector<Pose3> poses;
    sim::ScanPathConfig sc;
    const auto traj = sim::plan_path(part.mesh, camera(800, 400), sc);
    const std::size_t ns = traj.T_part_camera.size();
    for (int i = 0; i < 40; ++i) poses.push_back(traj.T_part_camera[i * (ns - 1) / 39]);
    const auto views = random_views(part.mesh, 100, 17);
    poses.insert(poses.end(), views.begin(), views.end());
    Agreement a;
    ProjectionBuffers r, e;
    for (const Pose3& T : poses) {
      ASSERT_EQ(rp.project(cam, T, ProjectionMode::kSurface, r), ProjectionStatus::kOk);
      ASSERT_EQ(ep.project(cam, T, ProjectionMode::kSurface, e), ProjectionStatus::kOk);
      compare(r, e, part.mesh, a);
    }
    total_poses += static_cast<int>(poses.size());
    const double agree = static_cast<double>(a.id_agree_hit) / std::max<std::size_t>(1, a.hit_pixels);
    std::printf("%-15s poses %zu  hit pixels %zu  id agreement %.5f %%  max |dp| %.2e m  "
                "max |dZ| %.2e m  |p(b) - p| %.2e m  |db e| vs embree %.2e m  grazing pixels %zu (max |dp| %.2e m, %zu over "
                "1e-6 m; embree vs the exact point max %.2e m, %zu over)  raster vs the exact point "
                "max %.2e m, %zu over 1e-6 m\n",
                part.name.c_str(), poses.size(), a.hit_pixels, 100 * agree, a.max_point_err,
                a.max_depth_err, a.max_bary_err, a.max_bary_vs_embree, a.grazing, a.max_point_err_grazing,
                a.grazing_over_tol, a.max_grazing_embree_err, a.grazing_embree_over_tol,
                a.max_raster_exact_err, a.raster_exact_over_tol);
    EXPECT_GE(agree, 0.999) << part.name;
    EXPECT_LE(a.max_point_err, 1e-6) << part.name;
    EXPECT_LE(a.max_depth_err, 1e-6) << part.name;
    EXPECT_LE(a.max_bary_err, 1e-6) << part.name;
    EXPECT_LE(a.max_bary_vs_embree, 1e-6) << part.name;
    EXPECT_LE(static_cast<double>(a.grazing_over_tol), 1e-4 * a.id_agree_hit) << part.name;
    // The raster's own point is exact to 1e-6 m at every incidence but the last 0.06° (where
    // the excess over Embree above is Embree's float error), and beyond 1e-6 m on ≤ 1e-6 of
    // the pixels.
    EXPECT_LE(a.max_raster_exact_err, 1e-6) << part.name;
    EXPECT_LE(static_cast<double>(a.raster_exact_over_tol), 1e-6 * a.id_agree_hit) << part.name;
    EXPECT_GT(a.hit_pixels, a.pixels / 4) << part.name << ": views should mostly see the part";
    all.pixels += a.pixels;
    all.hit_pixels += a.hit_pixels;
    all.id_agree_hit += a.id_agree_hit;
  }
  EXPECT_GE(total_poses, have_plate ? 560 : 420);
}

}  // namespace
}  // namespace cfrp::mapping
