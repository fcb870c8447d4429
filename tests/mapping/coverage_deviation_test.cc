// Coverage and deviation on synthetic measurements taken exactly on the surface: random points
// on the faces (uniform in area), the simulator's fibre field for the directions, a top-down
// view (inclination = angle between the face normal and +Z) at the stand-off.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <random>
#include <vector>

#include "mapping/coverage.h"
#include "mapping/deviation.h"
#include "mapping/fusion_map.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"

namespace cfrp::mapping {
namespace {

// A flat z = 0 plate over [-s, s]², n × n quads split into two triangles, faces up.
geometry::TriangleMesh flat_grid(double s, int n) {
  std::vector<Eigen::Vector3f> v;
  std::vector<Eigen::Vector3i> f;
  const double step = 2 * s / n;
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i)
      v.emplace_back(static_cast<float>(-s + i * step), static_cast<float>(-s + j * step), 0.f);
  const auto id = [n](int i, int j) { return j * (n + 1) + i; };
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      f.emplace_back(id(i, j), id(i + 1, j), id(i + 1, j + 1));
      f.emplace_back(id(i, j), id(i + 1, j + 1), id(i, j + 1));
    }
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

// `per_voxel` random samples per voxel area (s²) on every face with keep(face) true.
template <typename Keep, typename Dir>
std::vector<Measurement> sample_surface(const geometry::TriangleMesh& mesh, double s, double per_voxel,
                                        Keep keep, Dir direction, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Measurement> out;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    if (!keep(f)) continue;
    const double expect = mesh.face_areas()[f] / (s * s) * per_voxel;
    const auto n = static_cast<std::size_t>(expect) + (u(rng) < expect - std::floor(expect) ? 1 : 0);
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d a = mesh.vertex(fi, 0).cast<double>();
    const Eigen::Vector3d e1 = mesh.vertex(fi, 1).cast<double>() - a;
    const Eigen::Vector3d e2 = mesh.vertex(fi, 2).cast<double>() - a;
    const Eigen::Vector3f nf = mesh.face_normals()[f];
    for (std::size_t i = 0; i < n; ++i) {
      double x = u(rng), y = u(rng);
      if (x + y > 1) {
        x = 1 - x;
        y = 1 - y;
      }
      Measurement m;
      m.point = (a + x * e1 + y * e2).cast<float>();
      m.normal = nf;
      m.direction = direction(m.point, nf, fi);
      m.inclination_rad = std::acos(std::clamp(nf.z(), -1.f, 1.f));
      m.distance_m = 0.15f;
      m.confidence = 0.5f;
      m.triangle_id = fi;
      out.push_back(m);
    }
  }
  return out;
}

TEST(Coverage, HalfPlateAndOneUncoveredRegion) {
  const auto mesh = flat_grid(0.05, 20);  // 100 × 100 mm, 800 faces
  FusionMap map;
  const auto ms = sample_surface(
      mesh, 0.0005, 12,
      [&](std::size_t f) {  // faces with all vertices at x ≤ 0
        const int fi = static_cast<int>(f);
        return std::max({mesh.vertex(fi, 0).x(), mesh.vertex(fi, 1).x(), mesh.vertex(fi, 2).x()}) < 1e-6f;
      },
      [](const Eigen::Vector3f&, const Eigen::Vector3f&, int) { return Eigen::Vector3f::UnitX().eval(); }, 1);
  map.insert(ms);
  const auto rep = compute_coverage(mesh, map);
  EXPECT_NEAR(rep.total_area_m2, mesh.total_area(), 1e-12);
  // Half the plate plus at most a voxel-wide seam.
  EXPECT_NEAR(rep.fraction, 0.5, 0.01);
  ASSERT_EQ(rep.regions.size(), 1u);
  EXPECT_NEAR(rep.regions[0].uncovered_area_m2, 0.5 * mesh.total_area(), 0.01 * mesh.total_area());
  EXPECT_GT(rep.regions[0].box_min.x(), -0.001f);
  EXPECT_NEAR(rep.regions[0].box_max.x(), 0.05f, 1e-6f);

  // Stripes of "no fibre" measurements (resin gaps: seen, no axis) on the other half: inspected
  // surface, so covered; but they have no direction, so deviation skips them.
  auto gaps = sample_surface(
      mesh, 0.0005, 12, [](std::size_t) { return true; },
      [](const Eigen::Vector3f&, const Eigen::Vector3f&, int) { return Eigen::Vector3f::Zero().eval(); }, 2);
  std::erase_if(gaps, [](const Measurement& m) { return m.point.x() <= 0; });
  for (auto& m : gaps) m.fibre = false;
  map.insert(gaps);
  const auto both = compute_coverage(mesh, map);
  EXPECT_NEAR(both.fraction, 1.0, 0.005);
  EXPECT_TRUE(both.regions.empty());
  const NominalField nominal{std::vector<Eigen::Vector3f>(mesh.num_faces(), Eigen::Vector3f::UnitX()), {}};
  const auto dev = compute_deviation(mesh, map, nominal);
  EXPECT_GT(dev.voxels_skipped, 0u);
  EXPECT_EQ(dev.voxels - dev.voxels_skipped, static_cast<std::uint64_t>(std::count_if(
      dev.voxel_deg.begin(), dev.voxel_deg.end(), [](float d) { return std::isfinite(d); })));
  EXPECT_LT(dev.max_deg, 1e-3);
}

TEST(Coverage, SimulatedTopDownScanMatchesVisibleArea) {
  // three_hills seen from above: visible = faces within the 10° inclination filter (a height
  // field seen top-down has no occlusion at zero inclination).
  const auto mesh = sim::make_three_hills();
  const double max_incl = 10 * std::numbers::pi / 180;
  double visible = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f)
    if (std::acos(std::clamp(static_cast<double>(mesh.face_normals()[f].z()), -1.0, 1.0)) <= max_incl)
      visible += mesh.face_areas()[f];
  FusionMap map;
  const auto ms = sample_surface(
      mesh, 0.0005, 5, [](std::size_t) { return true; },
      [](const Eigen::Vector3f&, const Eigen::Vector3f&, int) { return Eigen::Vector3f::UnitX().eval(); }, 2);
  map.insert(ms, 2);
  EXPECT_GT(map.counters().rejected_inclination, 0u);
  const auto rep = compute_coverage(mesh, map);
  std::printf("three_hills: visible %.6f m², covered %.6f m² (%.3f %%), total %.6f m², %zu regions\n",
              visible, rep.covered_area_m2, 100 * (rep.covered_area_m2 / visible - 1),
              rep.total_area_m2, rep.regions.size());
  EXPECT_NEAR(rep.covered_area_m2, visible, 0.01 * visible);
  EXPECT_FALSE(rep.regions.empty());
}

TEST(Deviation, InjectedPatchFoundWithItsArea) {
  const auto mesh = flat_grid(0.08, 64);  // 160 × 160 mm, 2.5 mm cells
  sim::FibreFieldConfig nominal_cfg;
  nominal_cfg.waviness_std_deg = 0;
  auto truth_cfg = nominal_cfg;
  truth_cfg.patch.center_x_mm = 20;
  truth_cfg.patch.center_y_mm = -10;
  truth_cfg.patch.radius_mm = 30;
  truth_cfg.patch.delta_deg = 5;
  const auto truth = sim::make_fibre_field(truth_cfg);
  const auto nominal_field = sim::make_fibre_field(nominal_cfg);
  const auto path = std::filesystem::temp_directory_path() / "cfrp_deviation_test_nominal.ply";
  sim::write_fibre_field(path, mesh, *nominal_field);
  const auto nominal = load_nominal_field(path, mesh);
  std::filesystem::remove(path);
  ASSERT_EQ(nominal.num_faces(), mesh.num_faces());
  EXPECT_TRUE(nominal.other.empty());  // UD: one family

  const auto dir = [&](const Eigen::Vector3f& p, const Eigen::Vector3f& n, int f) {
    return truth->sample(p.cast<double>(), n.cast<double>(), f).direction.cast<float>().eval();
  };
  FusionMap map;
  map.insert(sample_surface(mesh, 0.0005, 4, [](std::size_t) { return true; }, dir, 3), 2);
  DeviationConfig dc;
  dc.tolerance_deg = 2.5;
  const auto rep = compute_deviation(mesh, map, nominal, dc);

  // Ground truth: area where the true field deviates from the nominal by more than the
  // tolerance, from a dense grid on the plate (independent of the map).
  double truth_area = 0;
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  const double h = 0.0002;
  for (double x = -0.08 + h / 2; x < 0.08; x += h)
    for (double y = -0.08 + h / 2; y < 0.08; y += h) {
      const Eigen::Vector3d p(x, y, 0), n = Eigen::Vector3d::UnitZ();
      const Eigen::Vector3f d = truth->sample(p, n, -1).direction.cast<float>();
      const Eigen::Vector3f f0 = nominal_field->sample(p, n, -1).direction.cast<float>();
      if (axial_deviation_rad(d, f0, Eigen::Vector3f::UnitZ()) * 180 / std::numbers::pi > 2.5) {
        truth_area += h * h;
        centroid += p;
      }
    }
  centroid /= truth_area / (h * h);
  ASSERT_GT(truth_area, 1e-4);
  // Where the map finds it.
  Eigen::Vector3d found = Eigen::Vector3d::Zero();
  std::size_t i = 0, nfail = 0;
  map.for_each_voxel([&](const FusedVoxel& v) {
    if (rep.voxel_deg[i++] > 2.5f) {
      found += v.point.cast<double>();
      ++nfail;
    }
  });
  found /= static_cast<double>(nfail);
  std::printf("patch: truth %.1f mm², map %.1f mm² (voxels), %.1f mm² (faces); max %.2f°, "
              "centre (%.1f, %.1f) mm vs (%.1f, %.1f) mm\n",
              truth_area * 1e6, rep.failed_area_voxels_m2 * 1e6, rep.failed_area_faces_m2 * 1e6,
              rep.max_deg, found.x() * 1e3, found.y() * 1e3, centroid.x() * 1e3, centroid.y() * 1e3);
  EXPECT_NEAR(rep.failed_area_voxels_m2, truth_area, 0.1 * truth_area);
  EXPECT_NEAR(rep.failed_area_faces_m2, truth_area, 0.1 * truth_area);
  EXPECT_LT((found - centroid).norm(), 0.002);
  EXPECT_NEAR(rep.max_deg, 5.0, 0.3);
  EXPECT_GT(rep.faces_failed, 0u);
  EXPECT_LT(rep.median_deg, 0.1);  // most of the plate is nominal
  EXPECT_EQ(rep.voxels_skipped, 0u);
  EXPECT_EQ(rep.voxels, map.num_voxels());
}

// A plate in the plane spanned by the columns u, v of R (normal R·z), n × n quads over
// [-s, s]² of the plate's own coordinates, placed at the part origin.
geometry::TriangleMesh rotated_grid(double s, int n, const Eigen::Matrix3f& R) {
  auto flat = flat_grid(s, n);
  std::vector<Eigen::Vector3f> v = flat.vertices();
  for (auto& p : v) p = R * p;
  std::vector<Eigen::Vector3i> f = flat.faces();
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

// Patch profile of the simulator (sim/fibre_field.cc): b(r) = (1 − r²/R²)² inside R.
double patch_profile(double r, double radius) {
  if (r >= radius) return 0;
  const double x = 1 - r * r / (radius * radius);
  return x * x;
}

TEST(Deviation, RegionalRuleFindsPatchesAndRejectsNoise) {
  // Tilted plate (normal 40° off +Z: voxel counts × s² would over-count its area by ≈ 1.5×),
  // nominal fibre axis = the plate's u axis everywhere. The true axis turns about the normal by
  // δ(p) = 5° b(|p − c₁|, 30 mm) + 5° b(|p − c₂|, 20 mm) (two patches, plate coordinates), plus a
  // 2 × 2 mm cluster at 8° (too small to be a region) and per-measurement estimator noise:
  // σ = 0.8° plus 5 % outliers up to ±7° (the per-voxel rule counts those).
  const Eigen::Matrix3f R =
      Eigen::AngleAxisf(0.7f, Eigen::Vector3f(1, 1, 0).normalized()).toRotationMatrix();
  const auto mesh = rotated_grid(0.08, 64, R);  // 160 × 160 mm
  const Eigen::Vector3f u = R.col(0);
  const Eigen::Vector2d c1(-0.035, 0.0), c2(0.040, 0.035), cluster(0.030, -0.045);
  const double deg = std::numbers::pi / 180;
  const auto true_delta = [&](const Eigen::Vector2d& q) {
    double d = 5 * deg * patch_profile((q - c1).norm(), 0.030) +
               5 * deg * patch_profile((q - c2).norm(), 0.020);
    if (std::abs(q.x() - cluster.x()) < 0.001 && std::abs(q.y() - cluster.y()) < 0.001) d = 8 * deg;
    return d;
  };
  const auto local = [&](const Eigen::Vector3f& p) {
    const Eigen::Vector3f l = R.transpose() * p;
    return Eigen::Vector2d(l.x(), l.y());
  };
  std::mt19937_64 rng(11);
  std::normal_distribution<double> noise(0, 0.8 * deg);
  std::uniform_real_distribution<double> uni(0, 1);
  const auto dir = [&](const Eigen::Vector3f& p, const Eigen::Vector3f& n, int) -> Eigen::Vector3f {
    double a = true_delta(local(p)) + noise(rng);
    if (uni(rng) < 0.05) a += (uni(rng) * 2 - 1) * 7 * deg;
    const Eigen::Matrix3f turn = Eigen::AngleAxisf(static_cast<float>(a), n).toRotationMatrix();
    return turn * u;
  };
  auto ms = sample_surface(mesh, 0.0005, 12, [](std::size_t) { return true; }, dir, 5);
  for (auto& m : ms) m.inclination_rad = 0;  // the sensor looks along the plate's normal
  FusionMap map;
  map.insert(ms, 2);
  const NominalField nominal{std::vector<Eigen::Vector3f>(mesh.num_faces(), u), {}};

  // Truth: analytic per patch, π (0.5412 R)² for δ > 2.5° (b > ½); the cluster is not a region.
  const double k = 1 - std::sqrt(0.5);
  const double truth1 = std::numbers::pi * k * 0.030 * 0.030;  // 828 mm²
  const double truth2 = std::numbers::pi * k * 0.020 * 0.020;  // 368 mm²

  DeviationConfig dc;
  dc.tolerance_deg = 2.5;
  const auto per_voxel = compute_deviation(mesh, map, nominal, dc);
  RegionalDeviationConfig rc;
  rc.tolerance_deg = 2.5;
  const auto rep = compute_regional_deviation(mesh, map, nominal, rc);
  std::printf("regional: truth %.1f + %.1f mm²; per-voxel rule %.1f mm² (faces); %zu regions:",
              truth1 * 1e6, truth2 * 1e6, per_voxel.failed_area_faces_m2 * 1e6, rep.regions.size());
  for (const auto& g : rep.regions)
    std::printf(" %.1f mm² (max %.2f°, mean signed %.2f°)", g.area_m2 * 1e6, g.max_deg,
                g.mean_signed_deg);
  std::printf("; %u small regions (%.1f mm²)\n", rep.small_regions, rep.small_regions_area_m2 * 1e6);
  // The per-voxel rule counts the noise: well above the truth.
  EXPECT_GT(per_voxel.failed_area_faces_m2, 1.3 * (truth1 + truth2));
  ASSERT_EQ(rep.regions.size(), 2u);
  EXPECT_NEAR(rep.regions[0].area_m2, truth1, 0.1 * truth1);
  EXPECT_NEAR(rep.regions[1].area_m2, truth2, 0.1 * truth2);
  EXPECT_NEAR(rep.failed_area_m2, truth1 + truth2, 0.1 * (truth1 + truth2));
  EXPECT_LT((local(rep.regions[0].centroid) - c1).norm(), 0.002);
  EXPECT_LT((local(rep.regions[1].centroid) - c2).norm(), 0.002);
  EXPECT_GT(rep.regions[0].mean_signed_deg, 2.5f);  // turned about +n
  EXPECT_NEAR(rep.regions[0].max_deg, 5.0, 0.5);
  EXPECT_NEAR(rep.area_m2, mesh.total_area(), 0.02 * mesh.total_area());
  EXPECT_EQ(rep.samples, map.num_voxels());
  EXPECT_EQ(rep.samples_skipped, 0u);
  // Region labels agree with the regions.
  std::vector<std::uint32_t> labelled(rep.regions.size(), 0);
  for (std::int32_t g : rep.region)
    if (g >= 0) ++labelled[static_cast<std::size_t>(g)];
  for (std::size_t g = 0; g < rep.regions.size(); ++g) EXPECT_EQ(labelled[g], rep.regions[g].voxels);

  // Without smoothing the noise fails voxel by voxel: the minimum area drops those (and the 2 mm
  // cluster, 4 mm² < 30 mm²) as small regions, the patches stay.
  rc.smoothing_radius_m = 0;
  const auto raw = compute_regional_deviation(mesh, map, nominal, rc);
  std::printf("unsmoothed: %zu regions, %.1f mm²; %u small regions (%.1f mm²)\n", raw.regions.size(),
              raw.failed_area_m2 * 1e6, raw.small_regions, raw.small_regions_area_m2 * 1e6);
  EXPECT_GT(raw.small_regions, 50u);
  ASSERT_GE(raw.regions.size(), 2u);
  EXPECT_LT((local(raw.regions[0].centroid) - c1).norm(), 0.003);
  for (const auto& g : raw.regions) {
    const Eigen::Vector2d q = local(g.centroid);
    EXPECT_GT((q - cluster).norm(), 0.003) << "the 4 mm² cluster is not a region";
  }
  // And with neither, every failing voxel counts (the per-voxel rule's area, by face weights).
  rc.min_region_area_m2 = 0;
  const auto all = compute_regional_deviation(mesh, map, nominal, rc);
  EXPECT_NEAR(static_cast<double>(all.samples_failed), static_cast<double>(per_voxel.voxels_failed), 3);
  EXPECT_NEAR(all.failed_area_m2, per_voxel.failed_area_faces_m2, 0.02 * per_voxel.failed_area_faces_m2);
}

TEST(Deviation, TwillPatchAgainstBothYarnFamilies) {
  // A ±45° twill turned by 5° in a disc: the turned tows move, so at many points the true
  // visible family differs from the nominal's (+45° over −45°: 90° apart point by point). Against
  // the nearer of the nominal's two families the patch is a 5° rotation again, and the regional
  // rule finds it with its area; against the visible family alone it cannot.
  const auto mesh = flat_grid(0.08, 64);  // 2.5 mm cells, 3 mm tows
  sim::FibreFieldConfig nominal_cfg = sim::fibre_field_preset("twill");
  nominal_cfg.waviness_std_deg = 0;
  auto truth_cfg = nominal_cfg;
  truth_cfg.patch = {.center_x_mm = -15, .center_y_mm = 10, .radius_mm = 30, .delta_deg = 5};
  const auto truth = sim::make_fibre_field(truth_cfg);
  const auto nominal_field = sim::make_fibre_field(nominal_cfg);
  const auto path = std::filesystem::temp_directory_path() / "cfrp_deviation_test_twill.ply";
  sim::write_fibre_field(path, mesh, *nominal_field);
  const auto nominal = load_nominal_field(path, mesh);
  std::filesystem::remove(path);
  ASSERT_EQ(nominal.other.size(), mesh.num_faces());
  for (std::size_t f = 0; f < mesh.num_faces(); f += 97) {
    EXPECT_NEAR(std::abs(nominal.axis[f].dot(nominal.other[f])), 0.0, 0.08) << "face " << f;
  }
  const auto dir = [&](const Eigen::Vector3f& p, const Eigen::Vector3f& n, int f) {
    return truth->sample(p.cast<double>(), n.cast<double>(), f).direction.cast<float>().eval();
  };
  auto ms = sample_surface(mesh, 0.0005, 4, [](std::size_t) { return true; }, dir, 7);
  for (auto& m : ms) m.inclination_rad = 0;
  FusionMap map;
  map.insert(ms, 2);

  // Truth from a dense grid: the true visible axis against the nearer nominal family at the
  // point (the simulator's field, not the per-face file).
  const double deg = std::numbers::pi / 180;
  double truth_area = 0;
  const double h = 0.0002;
  const Eigen::Vector3f z = Eigen::Vector3f::UnitZ();
  for (double x = -0.08 + h / 2; x < 0.08; x += h)
    for (double y = -0.08 + h / 2; y < 0.08; y += h) {
      const Eigen::Vector3d p(x, y, 0), n = Eigen::Vector3d::UnitZ();
      const Eigen::Vector3f d = truth->sample(p, n, -1).direction.cast<float>();
      const sim::FibreSample ns = nominal_field->sample(p, n, -1);
      const double a = std::min(axial_deviation_rad(d, ns.direction.cast<float>(), z),
                                axial_deviation_rad(d, ns.other_direction.cast<float>(), z));
      if (a > 2.5 * deg) truth_area += h * h;
    }
  const double disc = std::numbers::pi * 0.030 * 0.030;
  ASSERT_GT(truth_area, 0.2 * disc);
  ASSERT_LT(truth_area, disc);

  RegionalDeviationConfig rc;
  rc.tolerance_deg = 2.5;
  const auto rep = compute_regional_deviation(mesh, map, nominal, rc);
  NominalField visible_only = nominal;
  visible_only.other.clear();
  const auto old_rule = compute_regional_deviation(mesh, map, visible_only, rc);
  std::printf("twill patch: truth %.1f mm² (disc %.1f); both families: %zu regions %.1f mm²; "
              "visible family only: %zu regions %.1f mm²\n",
              truth_area * 1e6, disc * 1e6, rep.regions.size(), rep.failed_area_m2 * 1e6,
              old_rule.regions.size(), old_rule.failed_area_m2 * 1e6);
  ASSERT_EQ(rep.regions.size(), 1u);
  EXPECT_NEAR(rep.regions[0].area_m2, truth_area, 0.1 * truth_area);
  EXPECT_LT((rep.regions[0].centroid - Eigen::Vector3f(-0.015f, 0.010f, 0)).norm(), 0.002);
  EXPECT_GT(rep.regions[0].mean_signed_deg, 2.5f);  // both families turned about +z
  // Against the visible family alone, every voxel whose tow differs from its face's centroid's
  // fails (90°), patch or not.
  EXPECT_GT(old_rule.failed_area_m2, 1.4 * truth_area);
  DeviationConfig dc;
  dc.tolerance_deg = 2.5;
  const auto both = compute_deviation(mesh, map, nominal, dc);
  const auto visible = compute_deviation(mesh, map, visible_only, dc);
  std::printf("per voxel: both families %lu failing (max %.1f°), visible only %lu (max %.1f°)\n",
              static_cast<unsigned long>(both.voxels_failed), both.max_deg,
              static_cast<unsigned long>(visible.voxels_failed), visible.max_deg);
  EXPECT_LT(both.max_deg, 5.5);
  EXPECT_GT(visible.max_deg, 80);
  EXPECT_GT(visible.voxels_failed, 2 * both.voxels_failed);
}

TEST(Deviation, SignedAngleAndRegionalConfig) {
  const Eigen::Vector3f n = Eigen::Vector3f::UnitZ();
  const float r = std::numbers::pi_v<float> / 180;
  const auto sdeg = [&](float a, float b) {
    return signed_axial_deviation_rad(Eigen::Vector3f(std::cos(a), std::sin(a), 0),
                                      Eigen::Vector3f(std::cos(b), std::sin(b), 0), n) /
           r;
  };
  EXPECT_NEAR(sdeg(5 * r, 0), 5.0, 1e-4);
  EXPECT_NEAR(sdeg(0, 5 * r), -5.0, 1e-4);
  EXPECT_NEAR(sdeg(178 * r, 0), -2.0, 1e-4);  // axial: 178° ≡ −2°
  EXPECT_NEAR(sdeg(185 * r, 0), 5.0, 1e-4);
  EXPECT_NEAR(sdeg(89 * r, 0), 89.0, 1e-4);
  EXPECT_NEAR(sdeg(91 * r, 0), -89.0, 1e-4);
  EXPECT_TRUE(std::isnan(signed_axial_deviation_rad(n, Eigen::Vector3f::UnitX(), n)));
  // Flipping the normal flips the sign.
  EXPECT_NEAR(signed_axial_deviation_rad(Eigen::Vector3f(std::cos(5 * r), std::sin(5 * r), 0),
                                         Eigen::Vector3f::UnitX(), -n) / r,
              -5.0, 1e-4);
  RegionalDeviationConfig bad;
  bad.tolerance_deg = -1;
  bad.smoothing_radius_m = NAN;
  bad.min_region_area_m2 = -1;
  EXPECT_EQ(bad.validate().size(), 3u);
  EXPECT_THROW(regional_deviation({}, bad), std::invalid_argument);
  EXPECT_TRUE(RegionalDeviationConfig{}.validate().empty());
  RegionalDeviationConfig fabric;
  fabric.period_deg = 90;
  fabric.tolerance_deg = 50;  // beyond half the period
  EXPECT_EQ(fabric.validate().size(), 1u);
  fabric.period_deg = 120;    // neither one family nor an orthogonal fabric
  fabric.tolerance_deg = 3;
  EXPECT_EQ(fabric.validate().size(), 1u);
  // Empty input: no regions.
  const auto none = regional_deviation({});
  EXPECT_TRUE(none.regions.empty());
  EXPECT_EQ(none.samples, 0u);
}

TEST(Deviation, AxialAngleIsModulo180) {
  const Eigen::Vector3f n = Eigen::Vector3f::UnitZ();
  const auto deg = [&](float a, float b) {
    return axial_deviation_rad(Eigen::Vector3f(std::cos(a), std::sin(a), 0),
                               Eigen::Vector3f(std::cos(b), std::sin(b), 0), n) * 180 / std::numbers::pi;
  };
  const float r = std::numbers::pi_v<float> / 180;
  EXPECT_NEAR(deg(1 * r, 179 * r), 2.0, 1e-4);
  EXPECT_NEAR(deg(0, 90 * r), 90.0, 1e-4);
  EXPECT_NEAR(deg(10 * r, 190 * r), 0.0, 1e-4);
  // In-plane: a tilt out of the tangent plane does not count; in 3D it does.
  const Eigen::Vector3f tilted = Eigen::Vector3f(1, 0, 0.1f).normalized();
  EXPECT_NEAR(axial_deviation_rad(tilted, Eigen::Vector3f::UnitX(), n), 0.0, 1e-6);
  EXPECT_NEAR(axial_deviation_rad(tilted, Eigen::Vector3f::UnitX(), Eigen::Vector3f::Zero()),
              std::atan(0.1), 1e-5);
}

TEST(Deviation, LoaderNamesTheProblem) {
  const auto mesh = flat_grid(0.01, 2);
  const auto dir = std::filesystem::temp_directory_path();
  const auto bad = dir / "cfrp_deviation_bad.ply";
  {
    std::ofstream out(bad);
    out << "ply\nformat ascii 1.0\nelement face 3\nproperty float fx\nproperty float fy\n"
           "property float fz\nend_header\n1 0 0\n1 0 0\n1 0 0\n";
  }
  try {
    load_nominal_field(bad, mesh);
    FAIL() << "expected a throw";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("has 3 faces but the mesh has 8"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).rfind("nominal fibre field '", 0), 0u);
  }
  {
    std::ofstream out(bad);
    out << "ply\nformat ascii 1.0\nelement face 8\nproperty float fx\nproperty float fy\n"
           "property float fz\nend_header\n";
    for (int i = 0; i < 8; ++i) out << "0 " << (i + 1) << " 0\n";
  }
  const auto f = load_nominal_field(bad, mesh);
  ASSERT_EQ(f.num_faces(), 8u);
  EXPECT_NEAR(f.axis[3].y(), 1.f, 1e-6f);
  EXPECT_TRUE(f.other.empty());
  // A fabric's second family: wx wy wz (all three), zero = none on that face.
  {
    std::ofstream out(bad);
    out << "ply\nformat ascii 1.0\nelement face 8\nproperty float fx\nproperty float fy\n"
           "property float fz\nproperty float wx\nproperty float wy\nproperty float wz\n"
           "end_header\n";
    for (int i = 0; i < 8; ++i) out << "1 0 0 " << (i == 5 ? "0 0 0\n" : "0 2 0\n");
  }
  const auto w = load_nominal_field(bad, mesh);
  ASSERT_EQ(w.other.size(), 8u);
  EXPECT_NEAR(w.other[2].y(), 1.f, 1e-6f);
  EXPECT_EQ(w.other[5], Eigen::Vector3f::Zero());
  const Eigen::Vector3f near_y(0.1f, 1, 0), z = Eigen::Vector3f::UnitZ();
  EXPECT_EQ(&w.nearest(2, near_y, z), &w.other[2]);
  EXPECT_EQ(&w.nearest(2, Eigen::Vector3f(1, 0.1f, 0), z), &w.axis[2]);
  EXPECT_EQ(&w.nearest(5, near_y, z), &w.axis[5]);  // no second family on face 5
  {
    std::ofstream out(bad);
    out << "ply\nformat ascii 1.0\nelement face 8\nproperty float fx\nproperty float fy\n"
           "property float fz\nproperty float wx\nproperty float wy\nend_header\n";
    for (int i = 0; i < 8; ++i) out << "1 0 0 0 1\n";
  }
  try {
    load_nominal_field(bad, mesh);
    FAIL() << "expected a throw";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("only some of the wx/wy/wz"), std::string::npos) << e.what();
  }
  std::filesystem::remove(bad);
  EXPECT_THROW(load_nominal_field(dir / "cfrp_no_such_file.ply", mesh), std::runtime_error);
}

}  // namespace
}  // namespace cfrp::mapping
