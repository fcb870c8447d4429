#include "config/pose_keys.h"

#include <array>
#include <cmath>

namespace cfrp::config {

void read_pose(const Table& t, geometry::Pose3& T) {
  auto v = geometry::to_xyz_wxyz(T);
  std::array<double, 3> xyz{v[0], v[1], v[2]};
  std::array<double, 4> q{v[3], v[4], v[5], v[6]};
  t.get_length(t.has("xyz_m") ? "xyz_m" : "xyz_mm", xyz);
  t.get("q_wxyz", q, Range::between(-1, 1));
  const double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  t.check(std::abs(norm - 1.0) < 1e-6, "q_wxyz", "must be a unit quaternion (w, x, y, z)");
  T = geometry::from_xyz_wxyz({xyz[0], xyz[1], xyz[2], q[0], q[1], q[2], q[3]});
}

}  // namespace cfrp::config
