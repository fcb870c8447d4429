#include "geometry/pose.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace cfrp::geometry {

Pose3 interpolate(const Pose3& a, const Pose3& b, double t) {
  const Eigen::Quaterniond qa(a.linear());
  Eigen::Quaterniond qb(b.linear());
  // Shortest arc: q and -q are the same rotation.
  if (qa.dot(qb) < 0.0) qb.coeffs() = -qb.coeffs();
  Eigen::Quaterniond q;
  if (t >= 0.0 && t <= 1.0) {
    q = qa.slerp(t, qb);
  } else {
    // Extrapolation: q = qa * (qa^-1 qb)^t through the angle-axis form.
    const Eigen::AngleAxisd d(qa.conjugate() * qb);
    q = qa * Eigen::Quaterniond(Eigen::AngleAxisd(d.angle() * t, d.axis()));
  }
  Pose3 out = Pose3::Identity();
  out.linear() = q.normalized().toRotationMatrix();
  out.translation() = (1.0 - t) * a.translation() + t * b.translation();
  return out;
}

bool is_valid_pose(const Pose3& T, double tol) {
  if (!T.matrix().allFinite()) return false;
  const Eigen::Matrix3d R = T.linear();
  if (((R.transpose() * R) - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > tol) {
    return false;
  }
  if (std::abs(R.determinant() - 1.0) > tol) return false;
  const Eigen::RowVector4d last = T.matrix().row(3);
  return last.isApprox(Eigen::RowVector4d(0, 0, 0, 1));
}

Pose3 from_translation_quaternion(const Eigen::Vector3d& t, const Eigen::Quaterniond& q) {
  Pose3 T = Pose3::Identity();
  const double n = q.norm();
  if (!(n > 0.0) || !std::isfinite(n)) {
    T.matrix().setConstant(std::numeric_limits<double>::quiet_NaN());
    return T;
  }
  T.linear() = Eigen::Quaterniond(q.coeffs() / n).toRotationMatrix();
  T.translation() = t;
  return T;
}

Pose3 from_xyz_wxyz(const std::array<double, 7>& v) {
  return from_translation_quaternion({v[0], v[1], v[2]},
                                     Eigen::Quaterniond(v[3], v[4], v[5], v[6]));
}

Pose3 from_xyz_xyzw(const std::array<double, 7>& v) {
  return from_translation_quaternion({v[0], v[1], v[2]},
                                     Eigen::Quaterniond(v[6], v[3], v[4], v[5]));
}

std::array<double, 7> to_xyz_wxyz(const Pose3& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d& t = T.translation();
  return {t.x(), t.y(), t.z(), q.w(), q.x(), q.y(), q.z()};
}

std::array<double, 7> to_xyz_xyzw(const Pose3& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d& t = T.translation();
  return {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
}

Pose3 from_kuka(const KukaXyzAbc& k) {
  Pose3 T = Pose3::Identity();
  T.linear() = (Eigen::AngleAxisd(deg_to_rad(k.a_deg), Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(deg_to_rad(k.b_deg), Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(deg_to_rad(k.c_deg), Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = Eigen::Vector3d(k.x_mm, k.y_mm, k.z_mm) * kMmToM;
  return T;
}

KukaXyzAbc to_kuka(const Pose3& T) {
  const Eigen::Matrix3d R = T.linear();
  KukaXyzAbc k;
  k.x_mm = T.translation().x() / kMmToM;
  k.y_mm = T.translation().y() / kMmToM;
  k.z_mm = T.translation().z() / kMmToM;
  // R = Rz(A) Ry(B) Rx(C): R(2,0) = -sin B, (R(2,1), R(2,2)) = cos B (sin C, cos C).
  const double sb = std::clamp(-R(2, 0), -1.0, 1.0);
  const double cb = std::hypot(R(0, 0), R(1, 0));
  const bool locked = !(cb > 1e-12);
  const double b = locked ? (sb > 0 ? kPi / 2 : -kPi / 2) : std::atan2(sb, cb);
  // C from the last row; near gimbal lock its error grows like eps / cos B, so A is not read
  // from the first column but solved from Rz(A) = R Rx(C)^T Ry(B)^T: the error of C then turns
  // into a rotation about Ry(B)·x ≈ ∓z that A absorbs, and the round trip R → ABC → R stays
  // accurate to ~1e-15 rad however close B is to ±90° (reading A from the first column lost
  // 1e-7 rad at 1e-7° from the lock). At the lock (cos B below 1e-12, snapping costs < 4e-12
  // rad) only A ∓ C is defined: C = 0 and the whole rotation about Z goes into A.
  const double c = locked ? 0.0 : std::atan2(R(2, 1), R(2, 2));
  const Eigen::Matrix3d Rz = R * Eigen::AngleAxisd(c, Eigen::Vector3d::UnitX()).inverse() *
                             Eigen::AngleAxisd(b, Eigen::Vector3d::UnitY()).inverse();
  const double a = std::atan2(Rz(1, 0), Rz(0, 0));
  k.a_deg = rad_to_deg(a);
  k.b_deg = locked ? (sb > 0 ? 90.0 : -90.0) : rad_to_deg(b);
  k.c_deg = rad_to_deg(c);
  if (k.a_deg <= -180.0) k.a_deg += 360.0;
  if (k.c_deg <= -180.0) k.c_deg += 360.0;
  return k;
}

double rotation_angle_between(const Pose3& a, const Pose3& b) {
  const Eigen::Matrix3d dR = a.linear().transpose() * b.linear();
  // Robust angle from the quaternion (acos of the trace loses precision near 0 and pi).
  const Eigen::Quaterniond q(dR);
  return 2.0 * std::atan2(q.vec().norm(), std::abs(q.w()));
}

double translation_distance(const Pose3& a, const Pose3& b) {
  return (a.translation() - b.translation()).norm();
}

Pose3 look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target,
              const Eigen::Vector3d& x_hint) {
  const Eigen::Vector3d z = (target - eye).normalized();
  Eigen::Vector3d x = x_hint - x_hint.dot(z) * z;
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Pose3 T = Pose3::Identity();
  T.linear().col(0) = x;
  T.linear().col(1) = y;
  T.linear().col(2) = z;
  T.translation() = eye;
  return T;
}

}  // namespace cfrp::geometry
