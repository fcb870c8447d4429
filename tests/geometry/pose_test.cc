// Property tests for geometry/pose.h with fixed seeds: composition, interpolation, the wire
// conversions (xyz + quaternion, KUKA A/B/C) and the pose comparison measures.
#include "geometry/pose.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

namespace cfrp::geometry {
namespace {

constexpr int kTrials = 2000;

class RandomPoses {
 public:
  explicit RandomPoses(unsigned seed) : rng_(seed) {}
  Eigen::Quaterniond rotation() {
    // Uniform on SO(3): normalised 4D Gaussian.
    Eigen::Quaterniond q(gauss_(rng_), gauss_(rng_), gauss_(rng_), gauss_(rng_));
    return q.normalized();
  }
  Pose3 pose() {
    Pose3 T = Pose3::Identity();
    T.linear() = rotation().toRotationMatrix();
    T.translation() = Eigen::Vector3d(gauss_(rng_), gauss_(rng_), gauss_(rng_));
    return T;
  }
  double uniform(double lo, double hi) {
    return std::uniform_real_distribution<double>(lo, hi)(rng_);
  }

 private:
  std::mt19937_64 rng_;
  std::normal_distribution<double> gauss_{0.0, 1.0};
};

Pose3 rot(double angle, const Eigen::Vector3d& axis,
          const Eigen::Vector3d& t = Eigen::Vector3d::Zero()) {
  Pose3 T = Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
  T.translation() = t;
  return T;
}

double pose_error(const Pose3& a, const Pose3& b) {
  return (a.matrix() - b.matrix()).cwiseAbs().maxCoeff();
}

TEST(PoseTest, ComposeAndInverseRoundTrip) {
  RandomPoses r(1);
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 T_a_b = r.pose(), T_b_c = r.pose();
    const Eigen::Vector3d p_c(r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-1, 1));
    ASSERT_LT(pose_error(T_a_b * T_a_b.inverse(), Pose3::Identity()), 1e-12);
    ASSERT_LT(pose_error(T_a_b.inverse() * T_a_b, Pose3::Identity()), 1e-12);
    ASSERT_LT(pose_error((T_a_b * T_b_c).inverse(), T_b_c.inverse() * T_a_b.inverse()), 1e-12);
    // p_a = T_a_b * p_b = T_a_c * p_c.
    ASSERT_LT(((T_a_b * T_b_c) * p_c - T_a_b * (T_b_c * p_c)).norm(), 1e-12);
    ASSERT_TRUE(is_valid_pose(T_a_b * T_b_c));
    ASSERT_NEAR(translation_distance(T_a_b, T_a_b * T_b_c),
                (T_a_b.linear() * T_b_c.translation()).norm(), 1e-12);
  }
}

TEST(PoseTest, InterpolateEndpoints) {
  RandomPoses r(2);
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 a = r.pose(), b = r.pose();
    ASSERT_LT(pose_error(interpolate(a, b, 0.0), a), 1e-12);
    ASSERT_LT(pose_error(interpolate(a, b, 1.0), b), 1e-12);
  }
}

TEST(PoseTest, InterpolateMidpointOfKnownRotation) {
  const Pose3 a = Pose3::Identity();
  const Pose3 b = rot(kPi / 2, Eigen::Vector3d::UnitZ(), Eigen::Vector3d(2, 4, -6));
  const Pose3 mid = interpolate(a, b, 0.5);
  EXPECT_LT(pose_error(mid, rot(kPi / 4, Eigen::Vector3d::UnitZ(), Eigen::Vector3d(1, 2, -3))),
            1e-12);
  const Pose3 q1 = interpolate(a, b, 0.25);
  EXPECT_LT(pose_error(q1, rot(kPi / 8, Eigen::Vector3d::UnitZ(), Eigen::Vector3d(0.5, 1, -1.5))),
            1e-12);
}

TEST(PoseTest, InterpolateFollowsTheGeodesic) {
  RandomPoses r(3);
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 a = r.pose(), b = r.pose();
    const double theta = rotation_angle_between(a, b);
    for (double t : {0.1, 0.3, 0.5, 0.9}) {
      const Pose3 m = interpolate(a, b, t);
      ASSERT_TRUE(is_valid_pose(m, 1e-9));
      // On the shortest arc, the angle splits as t·θ and (1 − t)·θ.
      ASSERT_NEAR(rotation_angle_between(a, m), t * theta, 1e-9) << i << " t " << t;
      ASSERT_NEAR(rotation_angle_between(m, b), (1 - t) * theta, 1e-9) << i << " t " << t;
      ASSERT_LT((m.translation() - ((1 - t) * a.translation() + t * b.translation())).norm(),
                1e-12);
    }
  }
}

TEST(PoseTest, InterpolateTakesTheShortestArcWhateverTheQuaternionSign) {
  // 170° and −170° about Z are 20° apart across ±180°: the midpoint is 180°, not 0°.
  const Pose3 a = rot(deg_to_rad(170), Eigen::Vector3d::UnitZ());
  const Pose3 b = rot(deg_to_rad(-170), Eigen::Vector3d::UnitZ());
  const Pose3 mid = interpolate(a, b, 0.5);
  EXPECT_LT(rotation_angle_between(mid, rot(kPi, Eigen::Vector3d::UnitZ())), 1e-12);
  EXPECT_NEAR(rotation_angle_between(a, mid), deg_to_rad(10), 1e-12);

  // The same end poses built from q and from −q interpolate identically.
  RandomPoses r(4);
  for (int i = 0; i < kTrials; ++i) {
    const Eigen::Quaterniond qa = r.rotation(), qb = r.rotation();
    const Eigen::Vector3d ta(1, 2, 3), tb(-1, 0, 2);
    const Pose3 a1 = from_translation_quaternion(ta, qa);
    const Pose3 a2 = from_translation_quaternion(ta, Eigen::Quaterniond(-qa.coeffs()));
    const Pose3 b1 = from_translation_quaternion(tb, qb);
    const Pose3 b2 = from_translation_quaternion(tb, Eigen::Quaterniond(-qb.coeffs()));
    ASSERT_LT(pose_error(a1, a2), 1e-15);
    const double t = r.uniform(0, 1);
    const Pose3 m = interpolate(a1, b1, t);
    ASSERT_LT(pose_error(m, interpolate(a2, b1, t)), 1e-12);
    ASSERT_LT(pose_error(m, interpolate(a1, b2, t)), 1e-12);
    ASSERT_LT(pose_error(m, interpolate(a2, b2, t)), 1e-12);
    ASSERT_LE(rotation_angle_between(a1, m), rotation_angle_between(a1, b1) + 1e-12);
  }
}

TEST(PoseTest, InterpolateExtrapolates) {
  const Pose3 a = rot(0.2, Eigen::Vector3d::UnitX(), Eigen::Vector3d(0, 0, 0));
  const Pose3 b = rot(0.5, Eigen::Vector3d::UnitX(), Eigen::Vector3d(1, 0, 0));
  EXPECT_LT(pose_error(interpolate(a, b, 1.5), rot(0.65, Eigen::Vector3d::UnitX(), {1.5, 0, 0})),
            1e-12);
  EXPECT_LT(pose_error(interpolate(a, b, -0.5), rot(0.05, Eigen::Vector3d::UnitX(), {-0.5, 0, 0})),
            1e-12);
  // Identical rotations: extrapolation must not produce NaN from a zero-angle axis.
  const Pose3 c = rot(0.2, Eigen::Vector3d::UnitX(), Eigen::Vector3d(1, 1, 1));
  EXPECT_TRUE(is_valid_pose(interpolate(a, c, 2.0)));
  EXPECT_LT(rotation_angle_between(interpolate(a, c, 2.0), a), 1e-12);
}

TEST(PoseTest, QuaternionConventionIsHamiltonWxyz) {
  // +90° about Z maps +X to +Y.
  const double s = std::sqrt(0.5);
  const Pose3 T = from_xyz_wxyz({0.1, 0.2, 0.3, s, 0, 0, s});
  EXPECT_LT((T.linear() * Eigen::Vector3d::UnitX() - Eigen::Vector3d::UnitY()).norm(), 1e-15);
  EXPECT_LT((T.translation() - Eigen::Vector3d(0.1, 0.2, 0.3)).norm(), 1e-15);
  const Pose3 U = from_xyz_xyzw({0.1, 0.2, 0.3, 0, 0, s, s});
  EXPECT_LT(pose_error(T, U), 1e-15);
}

TEST(PoseTest, XyzQuaternionRoundTrips) {
  RandomPoses r(5);
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 T = r.pose();
    const auto wxyz = to_xyz_wxyz(T);
    const auto xyzw = to_xyz_xyzw(T);
    ASSERT_LT(pose_error(from_xyz_wxyz(wxyz), T), 1e-12);
    ASSERT_LT(pose_error(from_xyz_xyzw(xyzw), T), 1e-12);
    // Same numbers, different order.
    ASSERT_EQ(wxyz[3], xyzw[6]);
    for (int k = 0; k < 3; ++k) {
      ASSERT_EQ(wxyz[k], xyzw[k]);
      ASSERT_EQ(wxyz[4 + k], xyzw[3 + k]);
    }
    ASSERT_NEAR(Eigen::Vector4d(wxyz[3], wxyz[4], wxyz[5], wxyz[6]).norm(), 1.0, 1e-12);

    // Numbers → pose → numbers gives the same quaternion up to its sign (q ≡ −q).
    const Eigen::Quaterniond q = r.rotation();
    const std::array<double, 7> in{0.5, -0.25, 2.0, q.w(), q.x(), q.y(), q.z()};
    const auto out = to_xyz_wxyz(from_xyz_wxyz(in));
    const double sign =
        (out[3] * in[3] + out[4] * in[4] + out[5] * in[5] + out[6] * in[6]) < 0 ? -1 : 1;
    for (int k = 0; k < 7; ++k) ASSERT_NEAR(out[k], (k < 3 ? 1 : sign) * in[k], 1e-12) << k;
  }
}

TEST(PoseTest, QuaternionIsNormalisedAndZeroIsInvalid) {
  const Pose3 T = from_xyz_wxyz({0, 0, 0, 2, 0, 0, 2});  // not unit: normalised
  EXPECT_TRUE(is_valid_pose(T));
  EXPECT_LT(rotation_angle_between(T, rot(kPi / 2, Eigen::Vector3d::UnitZ())), 1e-12);
  EXPECT_FALSE(is_valid_pose(from_xyz_wxyz({0, 0, 0, 0, 0, 0, 0})));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(is_valid_pose(from_xyz_wxyz({0, 0, 0, nan, 0, 0, 1})));
  EXPECT_FALSE(
      is_valid_pose(from_xyz_xyzw({0, 0, 0, 0, 0, 0, std::numeric_limits<double>::infinity()})));
}

TEST(PoseTest, KukaKnownValues) {
  // A = 90°: X → Y. B = 90°: X → −Z. C = 90°: Y → Z. Translation in mm.
  Pose3 T = from_kuka({1000, -500, 250, 90, 0, 0});
  EXPECT_LT((T.linear() * Eigen::Vector3d::UnitX() - Eigen::Vector3d::UnitY()).norm(), 1e-15);
  EXPECT_LT((T.translation() - Eigen::Vector3d(1.0, -0.5, 0.25)).norm(), 1e-15);
  T = from_kuka({0, 0, 0, 0, 90, 0});
  EXPECT_LT((T.linear() * Eigen::Vector3d::UnitX() + Eigen::Vector3d::UnitZ()).norm(), 1e-15);
  T = from_kuka({0, 0, 0, 0, 0, 90});
  EXPECT_LT((T.linear() * Eigen::Vector3d::UnitY() - Eigen::Vector3d::UnitZ()).norm(), 1e-15);
  // Intrinsic Z-Y'-X'': R = Rz(A) Ry(B) Rx(C).
  T = from_kuka({0, 0, 0, 30, 20, 10});
  const Eigen::Matrix3d R = (rot(deg_to_rad(30), Eigen::Vector3d::UnitZ()) *
                             rot(deg_to_rad(20), Eigen::Vector3d::UnitY()) *
                             rot(deg_to_rad(10), Eigen::Vector3d::UnitX()))
                                .linear();
  EXPECT_LT((T.linear() - R).cwiseAbs().maxCoeff(), 1e-15);
}

void expect_kuka_round_trip(const KukaXyzAbc& k, double tol_rad, bool angles_equal) {
  const Pose3 T = from_kuka(k);
  const KukaXyzAbc back = to_kuka(T);
  EXPECT_GT(back.a_deg, -180.0);
  EXPECT_LE(back.a_deg, 180.0);
  EXPECT_GT(back.c_deg, -180.0);
  EXPECT_LE(back.c_deg, 180.0);
  EXPECT_GE(back.b_deg, -90.0);
  EXPECT_LE(back.b_deg, 90.0);
  const Pose3 T2 = from_kuka(back);
  EXPECT_LT(rotation_angle_between(T, T2), tol_rad)
      << "A " << k.a_deg << " B " << k.b_deg << " C " << k.c_deg << " -> A " << back.a_deg << " B "
      << back.b_deg << " C " << back.c_deg;
  EXPECT_LT(translation_distance(T, T2), 1e-12);
  EXPECT_NEAR(back.x_mm, k.x_mm, 1e-9);
  EXPECT_NEAR(back.y_mm, k.y_mm, 1e-9);
  EXPECT_NEAR(back.z_mm, k.z_mm, 1e-9);
  if (angles_equal) {
    EXPECT_NEAR(back.a_deg, k.a_deg, 1e-9);
    EXPECT_NEAR(back.b_deg, k.b_deg, 1e-9);
    EXPECT_NEAR(back.c_deg, k.c_deg, 1e-9);
  }
}

TEST(PoseTest, KukaRoundTripsAwayFromGimbalLock) {
  RandomPoses r(6);
  for (int i = 0; i < kTrials; ++i) {
    const KukaXyzAbc k{r.uniform(-2000, 2000), r.uniform(-2000, 2000), r.uniform(-2000, 2000),
                       r.uniform(-179.9, 180), r.uniform(-89, 89),     r.uniform(-179.9, 180)};
    expect_kuka_round_trip(k, 1e-12, true);
    if (::testing::Test::HasFailure()) return;
  }
  // And from random rotations (whatever their A/B/C).
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 T = r.pose();
    ASSERT_LT(rotation_angle_between(from_kuka(to_kuka(T)), T), 1e-12) << i;
  }
}

TEST(PoseTest, KukaRoundTripsNearGimbalLock) {
  // A and C are ill-conditioned near B = ±90° but the rotation they describe must survive the
  // round trip. Below cos B = 1e-12 to_kuka snaps B to ±90°, which costs at most ~4e-12 rad.
  RandomPoses r(7);
  for (double b : {90.0, -90.0}) {
    for (double eps : {0.0, 1e-13, 1e-11, 1e-9, 1e-7, 1e-5, 1e-3, 1e-1}) {
      for (int i = 0; i < 50; ++i) {
        const double bb = b > 0 ? b - eps : b + eps;
        expect_kuka_round_trip({1, 2, 3, r.uniform(-179, 179), bb, r.uniform(-179, 179)}, 1e-11,
                               false);
        if (::testing::Test::HasFailure()) return;
      }
    }
  }
  // Exactly at the lock the convention is C = 0 with the whole Z rotation in A.
  const KukaXyzAbc up = to_kuka(from_kuka({0, 0, 0, 40, 90, 15}));
  EXPECT_NEAR(up.b_deg, 90, 1e-9);
  EXPECT_NEAR(up.c_deg, 0, 1e-9);
  EXPECT_NEAR(up.a_deg, 25, 1e-6);  // B = +90: only A − C is defined
  const KukaXyzAbc down = to_kuka(from_kuka({0, 0, 0, 40, -90, 15}));
  EXPECT_NEAR(down.b_deg, -90, 1e-9);
  EXPECT_NEAR(down.c_deg, 0, 1e-9);
  EXPECT_NEAR(down.a_deg, 55, 1e-6);  // B = −90: only A + C is defined
}

TEST(PoseTest, KukaRoundTripsNearPi) {
  // Angles at and next to ±180°: A and C come back in (−180, 180].
  for (double a : {180.0, -180.0, 179.999999, -179.999999}) {
    for (double c : {180.0, -180.0, 179.999999, -179.999999, 0.0}) {
      for (double b : {0.0, 45.0, -89.9}) expect_kuka_round_trip({0, 0, 0, a, b, c}, 1e-12, false);
    }
  }
  const KukaXyzAbc k = to_kuka(from_kuka({0, 0, 0, -180, 0, -180}));
  EXPECT_NEAR(std::abs(k.a_deg), 180.0, 1e-9);
  EXPECT_GT(k.a_deg, 0);
  // Rotations by almost π about random axes.
  RandomPoses r(8);
  for (int i = 0; i < kTrials; ++i) {
    const Eigen::Vector3d axis = r.rotation() * Eigen::Vector3d::UnitX();
    const Pose3 T = rot(kPi - std::pow(10.0, -r.uniform(0, 12)), axis);
    ASSERT_LT(rotation_angle_between(from_kuka(to_kuka(T)), T), 1e-9) << i;
  }
}

TEST(PoseTest, RotationAngleBetweenNearZeroAndPi) {
  RandomPoses r(9);
  for (int i = 0; i < kTrials; ++i) {
    const Pose3 a = r.pose();
    const Eigen::Vector3d axis = r.rotation() * Eigen::Vector3d::UnitZ();
    for (double angle : {0.0, 1e-12, 1e-9, 1e-6, 0.3, 2.0, kPi - 1e-6, kPi - 1e-9, kPi}) {
      const Pose3 b = a * rot(angle, axis);
      const double got = rotation_angle_between(a, b);
      ASSERT_GE(got, 0.0);
      ASSERT_LE(got, kPi);
      // Absolute accuracy of a few ulps of a rotation matrix; relative accuracy near 0.
      ASSERT_NEAR(got, angle, angle < 1e-3 ? 1e-15 + 1e-6 * angle : 1e-8) << i << " " << angle;
      ASSERT_NEAR(rotation_angle_between(b, a), got, 1e-12);
    }
  }
  EXPECT_EQ(rotation_angle_between(Pose3::Identity(), Pose3::Identity()), 0.0);
  // 1.5π about Z is 0.5π the other way.
  EXPECT_NEAR(rotation_angle_between(Pose3::Identity(), rot(1.5 * kPi, Eigen::Vector3d::UnitZ())),
              0.5 * kPi, 1e-12);
}

TEST(PoseTest, IsValidPoseRejectsNanAndNonOrthonormal) {
  RandomPoses r(10);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (int i = 0; i < 200; ++i) {
    const Pose3 T = r.pose();
    ASSERT_TRUE(is_valid_pose(T));
    Pose3 bad = T;
    bad.translation().y() = nan;
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.linear()(1, 2) = nan;
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.translation().x() = std::numeric_limits<double>::infinity();
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.linear() *= 1.001;  // scaled
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.linear().col(0) += 1e-4 * bad.linear().col(1);  // sheared
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.linear().col(2) = -bad.linear().col(2);  // reflection: orthonormal, det −1
    ASSERT_FALSE(is_valid_pose(bad));
    bad = T;
    bad.linear().col(0) += 1e-9 * bad.linear().col(1);  // within the tolerance
    ASSERT_TRUE(is_valid_pose(bad));
    ASSERT_FALSE(is_valid_pose(bad, 1e-12));
  }
  Pose3 projective = Pose3::Identity();
  projective.matrix()(3, 0) = 0.5;
  EXPECT_FALSE(is_valid_pose(projective));
}

TEST(PoseTest, LookAt) {
  const Eigen::Vector3d eye(1, 2, 3), target(1, 2, 0);
  const Pose3 T_world_camera = look_at(eye, target, Eigen::Vector3d::UnitX());
  EXPECT_TRUE(is_valid_pose(T_world_camera));
  EXPECT_LT((T_world_camera.linear().col(2) - Eigen::Vector3d(0, 0, -1)).norm(), 1e-15);
  EXPECT_LT((T_world_camera.linear().col(0) - Eigen::Vector3d(1, 0, 0)).norm(), 1e-15);
  // The target lies on the optical axis in front of the camera.
  const Eigen::Vector3d p_camera = T_world_camera.inverse() * target;
  EXPECT_LT(p_camera.head<2>().norm(), 1e-15);
  EXPECT_NEAR(p_camera.z(), 3.0, 1e-15);
}

}  // namespace
}  // namespace cfrp::geometry
