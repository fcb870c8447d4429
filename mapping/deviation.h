// Deviation of the fused fibre map from a nominal fibre field (docs/fusion-map.md "Deviation").
//
// The nominal field is per mesh face (one fibre axis per triangle; for a fabric also the other
// yarn family's axis), read from the simulator's per-face field file (docs/fibre-field.md: a PLY
// whose face element has fx fy fz and optionally wx wy wz), e.g. the output of a draping
// simulation. Per voxel, with n its stored normal, d its fibre direction and f the nominal axis
// of its triangle — for a fabric the one of its two axes nearer to d (the fused map holds the
// family on top at each voxel, which a rotated weave changes from tow to tow):
//   kInPlane (default): d and f projected onto the tangent plane ⊥ n, deviation
//                       δ = acos(|d̂·f̂|) ∈ [0°, 90°] — the axial angle (mod 180°);
//   k3D:                δ = acos(|d·f|) on the 3D axes (includes out-of-plane tilt).
// A voxel passes when δ ≤ tolerance_deg. Per face: voxel count, mean and max δ, fraction
// failing, pass = mean δ ≤ tolerance. Summary: mean, RMS, median, p95, max δ over voxels, and
// the failing area estimated as failing voxels × voxel_size² (surface voxels ≈ one s² of area
// each on a flat surface; docs say where this over-counts) and as Σ face area × failing fraction.
// Voxels with a triangle id outside the field, or a degenerate projection, are skipped (counted).
//
// Regional rule (compute_regional_deviation; docs/fusion-map.md "Regional deviation"): what a
// quality engineer wants is the misaligned REGION, not every voxel of the estimator's tail.
//   1. per voxel the signed in-plane deviation θ ∈ (−90°, 90°] (rotation of the measured axis
//      from the nominal one about the voxel normal; signed_axial_deviation_rad);
//   2. smoothed over the voxels whose stored point is within smoothing_radius_m and whose
//      normal is within max_normal_angle_deg (no averaging across creases): the area-weighted
//      median of θ about the neighbourhood's circular mean (angles m·θ on the unit circle,
//      m = 360° / period: 2 for one family, 4 for an orthogonal fabric); zero-mean estimator
//      noise averages out, a patch (a coherent rotation) does not, and outliers spread over
//      the period (pixels straddling tow boundaries) do not pull it towards 0 as a mean would;
//   3. a voxel fails when |θ̄| > tolerance_deg; failing voxels connected through the 26
//      neighbours of the voxel grid form regions; regions below min_region_area_m2 are dropped
//      (counted) as noise.
// A voxel's area is face area × covered fraction / voxels of its face (so Σ over a fully seen
// face is its area, on any orientation of the surface to the grid).
//
// Thread-compatible; pure functions.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "geometry/mesh.h"
#include "mapping/fusion_map.h"

namespace cfrp::mapping {

// Per face (index = triangle id) the unit fibre axis and, for fabrics, the unit axis of the other
// yarn family (zero: none). `other` is empty when no face has one (UD).
struct NominalField {
  std::vector<Eigen::Vector3f> axis;
  std::vector<Eigen::Vector3f> other;
  std::size_t num_faces() const { return axis.size(); }
  // The face's axis nearer to d (in-plane when n ≠ 0): `other` when it exists and is nearer.
  const Eigen::Vector3f& nearest(std::size_t face, const Eigen::Vector3f& d,
                                 const Eigen::Vector3f& n) const;
};

// Throws std::runtime_error whose message starts with "nominal fibre field '<path>':" (missing
// file, not a PLY, no fx/fy/fz, only some of wx/wy/wz, face count ≠ mesh, zero/non-finite
// direction, truncated). ASCII and binary (little/big endian) PLY.
NominalField load_nominal_field(const std::filesystem::path& path,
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

// Of a fabric's two axes a and b, the one nearer to d (in-plane when n ≠ 0); a when b is zero
// or the angles are undefined.
const Eigen::Vector3f& nearer_axis(const Eigen::Vector3f& d, const Eigen::Vector3f& a,
                                   const Eigen::Vector3f& b, const Eigen::Vector3f& n);

// Axial angle between two directions (rad, [0, π/2]); in-plane when n is non-zero.
double axial_deviation_rad(const Eigen::Vector3f& d, const Eigen::Vector3f& f,
                           const Eigen::Vector3f& n);

DeviationReport compute_deviation(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                  const NominalField& nominal, const DeviationConfig& config = {});

// Signed axial angle (rad, (−π/2, π/2]) that turns f onto d about n (right hand), both
// projected onto the plane ⊥ n; NaN for a degenerate projection or n = 0.
double signed_axial_deviation_rad(const Eigen::Vector3f& d, const Eigen::Vector3f& f,
                                  const Eigen::Vector3f& n);

struct RegionalDeviationConfig {
  double tolerance_deg = 3.0;
  // Angular period of the deviation: 180 (one fibre family, axial) or 90 (an orthogonal fabric:
  // θ against the nearer family ∈ (−45°, 45°]). compute_regional_deviation sets it from the
  // nominal (90 when it has a second family); regional_deviation uses it as given.
  double period_deg = 180;
  // 3 mm: the estimator's error is correlated over its smoothing window (3 × 3 px ≈ 1 mm at
  // 400 × 200 px and the stand-off), so a 3 mm disc (≈ 110 voxels at 0.5 mm) averages tens of independent errors
  // (σ ≈ 0.6° per voxel → ≈ 0.1°) while a patch's boundary moves by ≈ r²/8 · ∇²δ / |∇δ|
  // (0.1 mm for the 30 mm, 5° patch). 0: no smoothing (the per-voxel angle).
  double smoothing_radius_m = 0.003;
  double max_normal_angle_deg = 30;  // neighbours with normals further apart are not averaged
  // 30 mm² ≈ the smoothing disc (π · 3²): a failing region smaller than the neighbourhood that
  // decided it is below the rule's resolution.
  double min_region_area_m2 = 30e-6;
  std::vector<std::string> validate() const;  // every violation, empty when valid
};

// Input of the regional rule, one per voxel (compute_regional_deviation builds them from a map;
// evaluations build them from a true field to get the truth on the same voxels).
struct DeviationSample {
  Eigen::Vector3i key;             // voxel coordinates (connectivity)
  Eigen::Vector3f point, normal;   // part frame; unit normal
  float signed_rad = NAN;          // θ, (−π/2, π/2] (wrapped to the config's period); NaN: skipped
  float area_m2 = 0;               // the surface area this voxel stands for
  std::int32_t triangle_id = -1;   // informational (the nominal's face)
};

struct DeviationRegion {
  double area_m2 = 0;
  std::uint32_t voxels = 0;
  Eigen::Vector3f centroid = Eigen::Vector3f::Zero();  // area weighted
  Eigen::Vector3f box_min, box_max;
  float mean_deg = 0, max_deg = 0;  // |θ̄| over the region
  float mean_signed_deg = 0;        // θ̄ area-weighted: the sense of the rotation about n
};

struct RegionalDeviationReport {
  std::vector<float> smoothed_deg;        // per sample / voxel (for_each_voxel order): |θ̄|, NaN
  std::vector<std::int32_t> region;       // per sample: index into regions, −1 none
  std::vector<DeviationRegion> regions;   // ≥ min_region_area_m2, largest first
  double failed_area_m2 = 0;              // Σ regions' area
  double area_m2 = 0;                     // Σ area of the samples that were evaluated
  std::uint64_t samples = 0, samples_skipped = 0;
  std::uint64_t samples_failed = 0;       // |θ̄| > tolerance (before the region filter)
  std::uint32_t small_regions = 0;        // dropped: below min_region_area_m2
  double small_regions_area_m2 = 0;
};

// Throws std::invalid_argument for an invalid config (every problem).
RegionalDeviationReport regional_deviation(std::span<const DeviationSample> samples,
                                           const RegionalDeviationConfig& config = {});

// The map's voxels against the per-face nominal (in-plane angle, whatever the mode; a fabric's
// nearer axis). face_fraction: covered fraction per face (compute_coverage().face_fraction);
// empty: computed here.
std::vector<DeviationSample> deviation_samples(const geometry::TriangleMesh& mesh,
                                               const FusionMap& map, const NominalField& nominal,
                                               std::span<const float> face_fraction = {});
RegionalDeviationReport compute_regional_deviation(const geometry::TriangleMesh& mesh,
                                                   const FusionMap& map,
                                                   const NominalField& nominal,
                                                   const RegionalDeviationConfig& config = {},
                                                   std::span<const float> face_fraction = {});

}  // namespace cfrp::mapping
