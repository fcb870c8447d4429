// points_from_map(): the FusionMap side of the exporters (kept apart so the exporters build and
// test on plain spans).
#include <numbers>
#include <stdexcept>

#include "mapping/exporters.h"
#include "mapping/fusion_map.h"

namespace cfrp::mapping {

std::vector<ExportPoint> points_from_map(const FusionMap& map, std::span<const float> deviation_deg) {
  if (!deviation_deg.empty() && deviation_deg.size() != map.num_voxels()) {
    throw std::invalid_argument("points_from_map: " + std::to_string(deviation_deg.size()) +
                                " deviations for " + std::to_string(map.num_voxels()) + " voxels");
  }
  constexpr float kDeg = 180.f / std::numbers::pi_v<float>;
  std::vector<ExportPoint> out;
  out.reserve(map.num_voxels());
  std::size_t index = 0;  // of the voxel, in for_each_voxel() order
  map.for_each_voxel([&](const FusedVoxel& v) {
    const std::size_t i = index++;
    if (!v.fibre) return;  // "no fibre": nothing to export but its coverage (pictures)
    ExportPoint p;
    p.point = v.point;
    p.normal = v.normal;
    p.direction = v.direction;
    p.azimuth_deg = v.azimuth_rad * kDeg;
    p.inclination_deg = v.inclination_rad * kDeg;
    p.confidence = v.confidence;
    if (!deviation_deg.empty()) p.deviation_deg = deviation_deg[i];
    p.triangle_id = v.triangle_id;
    out.push_back(p);
  });
  return out;
}

}  // namespace cfrp::mapping
