// Fibre fields on a part surface: the hidden truth the simulator renders from.
//
// A field gives, at a surface point, the fibre axis f (unit, axial: f ≡ −f), the resin coverage
// c ∈ [0, 1] (1 on fibre, 0 in gaps and resin-rich zones) and a texture factor A along the fibre
// (filament striations, tow-edge darkening; ≈ 1). Fields are defined in the part's XY plane and
// draped onto curved surfaces by projecting the in-plane direction onto the tangent plane at the
// point; weave crimp then tilts f out of the tangent plane by θ(s) (MODELS.md A).
//
// Point vs area samples: sample() gives the values at the point. sample_area() gives what a pixel
// whose footprint on the surface has diameter footprint_m (m) sees: the texture and the coverage
// box-filtered over the footprint across the tows (docs/fibre-field.md "Pixel footprint"); the
// direction and `coverage` stay the point values, `footprint_coverage` is the filtered one.
// footprint_m = 0 reproduces sample() exactly.
//
// Thread-safe: sample() may run concurrently (tabulated waviness tiles are filled lazily and
// published atomically).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "geometry/mesh.h"

namespace cfrp::sim {

struct FibreSample {
  Eigen::Vector3d direction = Eigen::Vector3d::UnitX();  // unit fibre axis, part frame
  double coverage = 1.0;                                 // 1 = fibre, 0 = resin / gap
  double texture = 1.0;                                  // multiplicative, ≈ 1
  // Fraction of the pixel footprint on fibre (sample_area); equals `coverage` for a point sample.
  double footprint_coverage = 1.0;
  // Fabrics: the unit axis of the yarn family NOT on top at this point (draped, without crimp
  // tilt), e.g. the weft where the warp is visible. Zero for UD and for per-face fields without
  // one. A nominal field needs it: at a given point a rotated weave may show either family.
  Eigen::Vector3d other_direction = Eigen::Vector3d::Zero();
};

class FibreField {
 public:
  virtual ~FibreField() = default;
  // p_part: point on the surface (m); n_part: unit outward surface normal; face: triangle id
  // (used by per-face fields loaded from files, ignored by procedural ones).
  virtual FibreSample sample(const Eigen::Vector3d& p_part, const Eigen::Vector3d& n_part,
                             int face) const = 0;
  // The same, averaged over a pixel footprint of diameter footprint_m (m, ≥ 0; 0 = point sample)
  // centred on p_part. Texture and footprint_coverage are filtered; direction and coverage are
  // the point values. The default (fields without sub-face detail) is the point sample with
  // footprint_coverage = coverage.
  virtual FibreSample sample_area(const Eigen::Vector3d& p_part, const Eigen::Vector3d& n_part,
                                  int face, double footprint_m) const;
};

enum class FibreFieldType { kUnidirectional, kPlainWeave, kTwill };

struct MisalignmentPatch {
  double center_x_mm = 0, center_y_mm = 0;  // part frame
  double radius_mm = 0;                     // 0 disables the patch
  double delta_deg = 0;                     // in-plane rotation at the centre, smooth fall-off
};

struct FibreFieldConfig {
  FibreFieldType type = FibreFieldType::kUnidirectional;
  double angle_deg = 0;            // in-plane azimuth of the warp (UD: the fibres), from part +X
  double tow_width_mm = 3.0;       // weaves: tow width (2–5 mm)
  double crimp_deg = 4.0;          // weaves: crimp amplitude θ_c (2–8°)
  double waviness_std_deg = 1.5;   // in-plane waviness, smooth random field (1–3°)
  double waviness_correlation_mm = 8.0;
  double gap_width_mm = 0.3;       // gap between tows (0.1–1 mm); 0: none
  double texture_contrast = 0.1;   // amplitude of filament striations in A
  MisalignmentPatch patch;
  std::uint64_t seed = 1;

  // Every violation (non-finite values, tow width ≤ 0, gap ≥ tow width, negative std, ...), one
  // message each; empty when valid.
  std::vector<std::string> validate() const;
};

// The procedural field (model and conventions: docs/fibre-field.md). Throws std::invalid_argument
// with all of config.validate()'s messages.
std::unique_ptr<FibreField> make_fibre_field(const FibreFieldConfig& config);

// Named presets for the command line: "ud0", "ud45", "ud90", "ud<angle>", "weave" (0/90 plain),
// "twill" (±45 2/2), optionally with "+patch" for a 5° misalignment patch at the origin.
// Throws std::invalid_argument listing the valid names.
FibreFieldConfig fibre_field_preset(const std::string& name);

// Per-face field file (docs/fibre-field.md): a PLY whose face element carries float properties
// fx fy fz (direction, part frame), optionally coverage and, for fabrics, wx wy wz (the other
// yarn family's axis; written when any face has one). Face order and count must match the
// mesh. Throws std::runtime_error naming the file and the problem.
std::unique_ptr<FibreField> load_fibre_field(const std::filesystem::path& path,
                                             const geometry::TriangleMesh& mesh);
void write_fibre_field(const std::filesystem::path& path, const geometry::TriangleMesh& mesh,
                       const FibreField& field);

}  // namespace cfrp::sim
