// Rigid transforms with the T_a_b convention: T_a_b maps points from frame b to frame a,
// p_a = T_a_b * p_b, and T_a_c = T_a_b * T_b_c. Frames used across the project: base (robot
// base = world), flange, camera, part (CAD frame), pattern (calibration target).
//
// Units: metres and radians inside. Quaternions are Hamilton; "wxyz" and "xyzw" name the order of
// the four numbers on the wire or in a file. The converters below are the only place where robot
// conventions (mm, degrees, KUKA A/B/C) meet the internal representation.
//
// Thread-compatible free functions.
#pragma once

#include <Eigen/Geometry>
#include <array>

namespace cfrp::geometry {

using Pose3 = Eigen::Isometry3d;

// Interpolates between a (t = 0) and b (t = 1): lerp of the translation, slerp of the rotation
// (shortest arc). t outside [0, 1] extrapolates the translation and the rotation alike.
Pose3 interpolate(const Pose3& a, const Pose3& b, double t);

// True when every entry is finite and the rotation block is orthonormal with det +1 to `tol`.
bool is_valid_pose(const Pose3& T, double tol = 1e-6);

// Builds from a translation and a unit quaternion; the quaternion is normalised (and must not be
// zero: a zero or non-finite quaternion yields a pose for which is_valid_pose is false).
Pose3 from_translation_quaternion(const Eigen::Vector3d& t, const Eigen::Quaterniond& q);

// Pose from x y z (m) and a quaternion given as (w, x, y, z) / (x, y, z, w).
Pose3 from_xyz_wxyz(const std::array<double, 7>& xyz_wxyz);
Pose3 from_xyz_xyzw(const std::array<double, 7>& xyz_xyzw);
std::array<double, 7> to_xyz_wxyz(const Pose3& T);
std::array<double, 7> to_xyz_xyzw(const Pose3& T);

// KUKA convention: X Y Z in mm, A B C in degrees, rotation R = Rz(A) * Ry(B) * Rx(C)
// (intrinsic Z-Y'-X''). to_kuka returns A, C in (-180, 180] and B in [-90, 90]; at B = ±90° (gimbal
// lock) it returns C = 0 and puts the whole rotation about Z into A.
struct KukaXyzAbc {
  double x_mm = 0, y_mm = 0, z_mm = 0;
  double a_deg = 0, b_deg = 0, c_deg = 0;
};
Pose3 from_kuka(const KukaXyzAbc& k);
KukaXyzAbc to_kuka(const Pose3& T);

// Angle of the relative rotation between two poses (rad, in [0, pi]) and distance between their
// origins (m): the two numbers every pose comparison reports.
double rotation_angle_between(const Pose3& a, const Pose3& b);
double translation_distance(const Pose3& a, const Pose3& b);

constexpr double kMmToM = 1e-3;
constexpr double kPi = 3.14159265358979323846;
constexpr double deg_to_rad(double d) { return d * kPi / 180.0; }
constexpr double rad_to_deg(double r) { return r * 180.0 / kPi; }

// Look-at: camera frame with +Z (optical axis) pointing from `eye` to `target`, +X as close as
// possible to `x_hint` (must not be parallel to the optical axis). Returns T_world_camera.
Pose3 look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target,
              const Eigen::Vector3d& x_hint);

}  // namespace cfrp::geometry
