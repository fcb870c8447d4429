// A rigid transform in a config table, the one way every file writes it:
//   [cell.T_base_part]
//   xyz_mm = [800.0, 0.0, 0.0]        # translation (also xyz_m)
//   q_wxyz = [1.0, 0.0, 0.0, 0.0]     # Hamilton unit quaternion (w, x, y, z)
// Absent keys keep the corresponding part of `T`; a quaternion that is not unit is reported.
#pragma once

#include "config/table.h"
#include "geometry/pose.h"

namespace cfrp::config {

void read_pose(const Table& t, geometry::Pose3& T);

}  // namespace cfrp::config
