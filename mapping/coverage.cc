#include "mapping/coverage.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <numbers>
#include <stdexcept>
#include <utility>

namespace cfrp::mapping {

CoverageReport compute_coverage(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                const CoverageConfig& config) {
  const std::size_t nf = mesh.num_faces();
  if (!config.include_face.empty() && config.include_face.size() != nf)
    throw std::invalid_argument("coverage: include_face has " +
                                std::to_string(config.include_face.size()) +
                                " entries but the mesh has " + std::to_string(nf) + " faces");
  const double spacing =
      config.sample_spacing_m > 0 ? config.sample_spacing_m : map.config().voxel_size_m;
  const float cos_max =
      static_cast<float>(std::cos(config.max_normal_angle_deg * std::numbers::pi / 180));
  CoverageReport rep;
  rep.face_fraction.assign(nf, 0.f);
  FusedVoxel v;
  for (std::size_t f = 0; f < nf; ++f) {
    if (!config.include_face.empty() && !config.include_face[f]) continue;
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d a = mesh.vertex(fi, 0).cast<double>();
    const Eigen::Vector3d e1 = mesh.vertex(fi, 1).cast<double>() - a;
    const Eigen::Vector3d e2 = mesh.vertex(fi, 2).cast<double>() - a;
    const double longest = std::max({e1.norm(), e2.norm(), (e2 - e1).norm()});
    const int k = std::clamp(static_cast<int>(std::ceil(longest / spacing)), 1, 4096);
    const Eigen::Vector3f n = mesh.face_normals()[f];
    std::int64_t covered = 0;
    // A surface lying on a voxel boundary (a flat face at z = k · voxel) puts its measurements
    // on either side of it by float rounding: the sample looks in its own voxel and in the
    // voxels half a voxel above and below it along the face normal.
    const Eigen::Vector3d half_n = 0.5 * map.config().voxel_size_m * n.cast<double>();
    Eigen::Vector3i last_key[3] = {{INT32_MIN, 0, 0}, {INT32_MIN, 0, 0}, {INT32_MIN, 0, 0}};
    bool last_ok = false;
    const auto test = [&](double u, double w) {
      const Eigen::Vector3d pd = a + u * e1 + w * e2;
      const Eigen::Vector3i keys[3] = {map.voxel_of(pd.cast<float>()),
                                       map.voxel_of((pd + half_n).cast<float>()),
                                       map.voxel_of((pd - half_n).cast<float>())};
      if (keys[0] != last_key[0] || keys[1] != last_key[1] || keys[2] != last_key[2]) {
        last_ok = false;
        for (int c = 0; c < 3 && !last_ok; ++c) {
          if (c > 0 && (keys[c] == keys[0] || keys[c] == keys[c - 1])) continue;
          last_ok = map.find(keys[c], v) && v.normal.dot(n) >= cos_max;
        }
        for (int c = 0; c < 3; ++c) last_key[c] = keys[c];
      }
      covered += last_ok ? 1 : 0;
    };
    // k² congruent sub-triangles of the barycentric grid; their centroids.
    for (int i = 0; i < k; ++i)
      for (int j = 0; i + j < k; ++j) {
        test((i + 1.0 / 3) / k, (j + 1.0 / 3) / k);
        if (i + j <= k - 2) test((i + 2.0 / 3) / k, (j + 2.0 / 3) / k);
      }
    const double frac = static_cast<double>(covered) / (static_cast<double>(k) * k);
    rep.face_fraction[f] = static_cast<float>(frac);
    rep.total_area_m2 += mesh.face_areas()[f];
    rep.covered_area_m2 += mesh.face_areas()[f] * frac;
  }
  rep.fraction = rep.total_area_m2 > 0 ? rep.covered_area_m2 / rep.total_area_m2 : 0;

  // Uncovered regions: faces below complete_fraction, connected through shared edges.
  std::vector<std::uint8_t> open(nf, 0);
  for (std::size_t f = 0; f < nf; ++f)
    open[f] = (config.include_face.empty() || config.include_face[f]) &&
              rep.face_fraction[f] < config.complete_fraction;
  std::map<std::pair<int, int>, std::vector<int>> edges;
  const auto& faces = mesh.faces();
  for (std::size_t f = 0; f < nf; ++f) {
    if (!open[f]) continue;
    for (int c = 0; c < 3; ++c) {
      int p = faces[f][c], q = faces[f][(c + 1) % 3];
      if (p > q) std::swap(p, q);
      edges[{p, q}].push_back(static_cast<int>(f));
    }
  }
  std::vector<std::vector<int>> adj(nf);
  for (const auto& [e, fs] : edges)
    for (std::size_t i = 0; i < fs.size(); ++i)
      for (std::size_t j = i + 1; j < fs.size(); ++j) {
        adj[static_cast<std::size_t>(fs[i])].push_back(fs[j]);
        adj[static_cast<std::size_t>(fs[j])].push_back(fs[i]);
      }
  std::vector<std::uint8_t> seen(nf, 0);
  std::vector<int> stack;
  for (std::size_t f0 = 0; f0 < nf; ++f0) {
    if (!open[f0] || seen[f0]) continue;
    UncoveredRegion r;
    r.box_min = Eigen::Vector3f::Constant(INFINITY);
    r.box_max = Eigen::Vector3f::Constant(-INFINITY);
    stack.assign(1, static_cast<int>(f0));
    seen[f0] = 1;
    while (!stack.empty()) {
      const int f = stack.back();
      stack.pop_back();
      const auto fu = static_cast<std::size_t>(f);
      r.faces.push_back(f);
      r.area_m2 += mesh.face_areas()[fu];
      r.uncovered_area_m2 += mesh.face_areas()[fu] * (1.0 - rep.face_fraction[fu]);
      for (int c = 0; c < 3; ++c) {
        r.box_min = r.box_min.cwiseMin(mesh.vertex(f, c));
        r.box_max = r.box_max.cwiseMax(mesh.vertex(f, c));
      }
      for (int g : adj[fu])
        if (!seen[static_cast<std::size_t>(g)]) {
          seen[static_cast<std::size_t>(g)] = 1;
          stack.push_back(g);
        }
    }
    std::sort(r.faces.begin(), r.faces.end());
    rep.regions.push_back(std::move(r));
  }
  std::stable_sort(rep.regions.begin(), rep.regions.end(),
                   [](const UncoveredRegion& x, const UncoveredRegion& y) {
                     return x.uncovered_area_m2 > y.uncovered_area_m2;
                   });
  return rep;
}

}  // namespace cfrp::mapping
