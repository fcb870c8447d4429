// A thermography scan's defect report (docs/thermography.md "Through the daemon"): the defect
// list as JSON and pictures of the part from the sides of its bounding box, with the faces of
// every defect drawn in red and the defects seen labelled with their viewpoint, index, kind and
// area.
//
//   defects.json   {"scan_id", "part", "defects": [{"viewpoint", "index", "kind", "area_mm2",
//                   "area_px", "centroid_part_m": [x, y, z], "faces": [...]}, ...],
//                   "total_area_mm2"}
//   defects_top.png  seen from +Z (always written); defects_bottom / front (from −Y) / back /
//                  left (from −X) / right .png: written when a defect face is seen from there.
//                  width_px wide (height from the part's aspect), BGR 8 bit
//
// Thread-compatible (the projector is used).
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "geometry/mesh.h"
#include "mapping/surface_projector.h"
#include "thermo/defects.h"

namespace cfrp::thermo {

struct ReportedDefect {
  std::uint32_t viewpoint = 0;
  int index = 0;  // within its viewpoint
  std::string kind = "unknown";
  DefectRegion region;
};

// Writes the files into `dir` (created); returns them (defects.json first, then the pictures
// in the order above). Throws std::runtime_error when a file cannot be written or the projector
// refuses a view.
std::vector<std::filesystem::path> write_defect_report(
    const std::filesystem::path& dir, const std::string& scan_id, const std::string& part,
    const geometry::TriangleMesh& mesh, mapping::SurfaceProjector& projector,
    std::span<const ReportedDefect> defects, int width_px = 1600);

}  // namespace cfrp::thermo
