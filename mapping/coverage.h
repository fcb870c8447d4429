// Coverage of a mesh by a FusionMap (docs/fusion-map.md "Coverage").
//
// Definition: each face is split into k² congruent sub-triangles (barycentric grid, k = ⌈longest
// edge / sample_spacing_m⌉); a sub-triangle's centroid is covered when the voxel containing it
// (or a voxel half a voxel above or below it along the face normal: a face on a voxel boundary
// has its measurements on either side by rounding) holds a fused measurement whose normal is within max_normal_angle_deg of the face normal (so a
// voxel at a crease does not cover the other side of the crease). The face's
// covered area = its area × covered sub-triangles / k². Total coverage = Σ covered area / Σ area
// over all faces (or over the faces with include_face, e.g. the inspected side).
// Uncovered regions: faces whose covered fraction < complete_fraction, grouped into connected
// sets by shared edges (two faces sharing both vertex indices of an edge); each region reports
// its faces, total area, uncovered area and bounding box — what a re-scan needs.
//
// Pure function of (mesh, map); thread-compatible.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "geometry/mesh.h"
#include "mapping/fusion_map.h"

namespace cfrp::mapping {

struct CoverageConfig {
  double sample_spacing_m = 0;        // 0: the map's voxel size
  double complete_fraction = 0.99;    // a face below this belongs to an uncovered region
  double max_normal_angle_deg = 30;   // voxel normal vs face normal
  std::vector<std::uint8_t> include_face;  // empty: all faces; else one flag per face
};

struct UncoveredRegion {
  std::vector<std::int32_t> faces;    // ascending
  double area_m2 = 0;                 // Σ face area
  double uncovered_area_m2 = 0;       // Σ face area × (1 − covered fraction)
  Eigen::Vector3f box_min, box_max;   // part frame
};

struct CoverageReport {
  std::vector<float> face_fraction;   // per face, [0, 1] (0 for excluded faces)
  double total_area_m2 = 0;           // of the included faces
  double covered_area_m2 = 0;
  double fraction = 0;                // covered / total (0 when total is 0)
  std::vector<UncoveredRegion> regions;  // largest uncovered area first
};

CoverageReport compute_coverage(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                const CoverageConfig& config = {});

}  // namespace cfrp::mapping
