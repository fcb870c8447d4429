// Robot paths of the simulated work-cell: the sensor's true motion over the part.
//
// A Trajectory is T_part_camera(t) sampled densely on the simulator's true clock and interpolated
// (lerp + slerp) in between. Coverage paths are boustrophedon strips over the part's largest
// face side, the optical axis along the inward surface normal (smoothed over the footprint) at the
// stand-off distance; strip spacing follows from the footprint width and the wanted overlap.
//
// Thread-compatible value types; planners are pure functions.
#pragma once

#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "geometry/time.h"

namespace cfrp::sim {

struct Trajectory {
  geometry::Duration dt{std::chrono::milliseconds(1)};  // sample spacing
  std::vector<geometry::Pose3> T_part_camera;           // sample k at time k * dt

  geometry::Duration duration() const;
  // Pose at time t (clamped to [0, duration]); lerp + slerp between samples.
  geometry::Pose3 at(geometry::Duration t) const;
};

enum class PathKind {
  kCoverage,  // boustrophedon strips, sensor perpendicular to the surface
  kRotate,    // hold over one spot and rotate about the optical axis
  kSixDof,    // the coverage path plus smooth 6-DoF motion: tilt ±8°, yaw ±15°, stand-off ±1 cm
};

struct ScanPathConfig {
  PathKind kind = PathKind::kCoverage;
  double standoff_m = 0.15;
  double speed_mps = 0.1;                // along the strips
  double overlap = 0.3;                  // fraction of the footprint width shared by neighbours
  double margin_m = 0.0;                 // strips start/end this far outside the part's outline
  double rotation_rate_deg_s = 45.0;     // kRotate: about the optical axis
  double rotate_seconds = 8.0;           // kRotate: duration
  double sample_dt_s = 0.001;            // trajectory sample spacing
  // The robot controller's blending (a zone / blend radius): the camera pose at each sample is
  // the average of the poses within ±blend_m of path length, so the velocity changes smoothly
  // instead of at every 2 mm waypoint of the planned polyline, and strip turns are rounded. It
  // shortens the corners by up to about blend_m / 3. 0: the polyline at constant speed (the
  // default), [0, 0.05] m.
  double blend_m = 0;
  double max_seconds = 0;                // 0: the whole path; else truncate
  // Which side of the part's thinnest axis to scan: +1 or -1 (the side the outward normals of
  // the large faces point to; +1 = +Z for the procedural parts).
  int side = +1;
};

// Plans a path over `mesh` (part frame) for a camera with the given intrinsics (the footprint
// sets the strip spacing). The thinnest bounding-box axis is taken as the scan direction (a plate
// lying with Y thin is scanned from ±Y). Throws std::invalid_argument for invalid config.
Trajectory plan_path(const geometry::TriangleMesh& mesh, const geometry::CameraIntrinsics& camera,
                     const ScanPathConfig& config);

PathKind parse_path_kind(const std::string& name);  // "coverage" | "rotate" | "6dof"

}  // namespace cfrp::sim
