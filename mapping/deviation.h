// Deviation of the fused fibre map from a nominal fibre field (docs/fusion-map.md "Deviation").
//
// The nominal field is per mesh face (one fibre axis per triangle), read from the simulator's
// per-face field file (docs/fibre-field.md: a PLY whose face element has fx fy fz), e.g. the
// output of a draping simulation. Per voxel, with n its stored normal, d its fibre direction and
// f the nominal of its triangle:
//   kInPlane (default): d and f projected onto the tangent plane ⊥ n, deviation
//                       δ = acos(|d̂·f̂|) ∈ [0°, 90°] — the axial angle (mod 180°);
//   k3D:                δ = acos(|d·f|) on the 3D axes (includes out-of-plane tilt).
// A voxel passes when δ ≤ tolerance_deg. Per face: voxel count, mean and max δ, fraction
// failing, pass = mean δ ≤ tolerance. Summary: mean, RMS, median, p95, max δ over voxels, and
// the failing area estimated as failing voxels × voxel_size² (surface voxels ≈ one s² of area
// each on a flat surface; docs say where this over-counts) and as Σ face area × failing fraction.
// Voxels with a triangle id outside the field, or a degenerate projection, are skipped (counted).
//
// Thread-compatible; pure functions.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <vector>

#include "geometry/mesh.h"
#include "mapping/fusion_map.h"

namespace cfrp::mapping {

// Per face unit fibre axes (index = triangle id). Throws std::runtime_error whose message starts
// with "nominal fibre field '<path>':" (missing file, not a PLY, no fx/fy/fz, face count ≠ mesh,
// zero/non-finite direction, truncated). ASCII and binary (little/big endian) PLY.
std::vector<Eigen::Vector3f> load_nominal_field(const std::filesystem::path& path,
                                                const geometry::TriangleMesh& mesh);

enum class DeviationMode { kInPlane, k3D };

struct DeviationConfig {
  double tolerance_deg = 3.0;
  DeviationMode mode = DeviationMode::kInPlane;
};

struct FaceDeviation {
  std::uint32_t voxels = 0;
  float mean_deg = 0, max_deg = 0;
  float fail_fraction = 0;   // of its voxels
  bool pass = true;          // no voxels: pass (and coverage says it is not covered)
};

struct DeviationReport {
  std::vector<float> voxel_deg;      // per voxel in for_each_voxel() order; NaN when skipped
  std::vector<FaceDeviation> faces;  // per mesh face
  std::uint64_t voxels = 0, voxels_failed = 0, voxels_skipped = 0;
  double mean_deg = 0, rms_deg = 0, median_deg = 0, p95_deg = 0, max_deg = 0;
  double failed_area_voxels_m2 = 0;  // failing voxels × s²
  double failed_area_faces_m2 = 0;   // Σ face area × fail_fraction
  std::uint32_t faces_failed = 0;
};

// Axial angle between two directions (rad, [0, π/2]); in-plane when n is non-zero.
double axial_deviation_rad(const Eigen::Vector3f& d, const Eigen::Vector3f& f,
                           const Eigen::Vector3f& n);

DeviationReport compute_deviation(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                  const std::vector<Eigen::Vector3f>& nominal,
                                  const DeviationConfig& config = {});

}  // namespace cfrp::mapping
