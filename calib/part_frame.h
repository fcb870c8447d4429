// Part frame T_base_part (the CAD frame in the robot base frame).
//
// From touched points: the technician touches points of the part with a calibrated tool tip
// (positions in the base frame) whose CAD coordinates are known — classically the origin, a
// point on the part's +X axis and a point in its XY plane (+Y side), but any ≥ 3 non-collinear
// points work. T_base_part is the least-squares rigid fit (Kabsch/Umeyama without scale) of
// p_base_i = T_base_part · p_part_i. The distances between touched points must match the CAD
// distances within tolerance_m (else a wrong point, a wrong unit or a loose tool), and the
// points must not be collinear.
//
// From a pattern on the part: T_base_part = T_base_pattern · T_pattern_part, T_pattern_part from
// the CAD (where the pattern sits on the part), T_base_pattern from the hand-eye calibration.
//
// Units: metres. Throws std::invalid_argument with the reason. Thread-compatible.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "geometry/pose.h"

namespace cfrp::calib {

struct PartFrameFit {
  geometry::Pose3 T_base_part = geometry::Pose3::Identity();
  double rms_m = 0;  // residual of the fit
  double max_m = 0;
};

PartFrameFit part_frame_from_points(const std::vector<Eigen::Vector3d>& p_base,
                                    const std::vector<Eigen::Vector3d>& p_part,
                                    double tolerance_m = 0.002);

geometry::Pose3 part_frame_from_pattern(const geometry::Pose3& T_base_pattern,
                                        const geometry::Pose3& T_pattern_part);

}  // namespace cfrp::calib
