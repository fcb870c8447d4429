#include "calib/hand_eye.h"

#include <gtest/gtest.h>

#include <random>

#include "geometry/pose.h"

namespace cfrp::calib {
namespace {

using Eigen::Vector3d;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

geometry::CameraIntrinsics test_intrinsics() {
  return {1280, 960, 1400.0, 1395.0, 641.0, 478.5, {-0.12, 0.05, 0.0004, -0.0002, 0.0}};
}

PatternSpec test_pattern() { return {PatternKind::kChessboard, 9, 6, 0.025}; }

Pose3 true_X() {
  return geometry::from_translation_quaternion(
      {0.031, -0.052, 0.087},
      Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Vector3d(1, 2, 3).normalized())));
}
Pose3 true_Y() {
  return geometry::from_translation_quaternion(
      {0.8, 0.15, 0.05}, Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Vector3d(0, 0, 1))));
}

struct Synthetic {
  std::vector<HandEyeSample> samples;
  std::vector<Pose3> T_camera_pattern;
};

// Camera around the pattern at 0.35–0.55 m, tilted up to ~25°, rolled at random; corners by
// geometry::PinholeCamera (an implementation independent of the refinement's).
Synthetic make_samples(int n, std::uint64_t seed, double corner_noise_px = 0,
                       bool single_axis = false) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> g(0, 1);
  const geometry::PinholeCamera cam(test_intrinsics());
  const auto pts = test_pattern().points();
  const Pose3 Y = true_Y(), X = true_X();
  const Vector3d centre = Y * Vector3d(0.1, 0.0625, 0);
  Synthetic s;
  for (int i = 0; s.samples.size() < static_cast<std::size_t>(n) && i < 100 * n; ++i) {
    Pose3 T_base_camera;
    if (single_axis) {
      // Rotations about the camera's optical axis only (plus translations).
      const Vector3d eye = centre + Y.linear() * Vector3d(0.05 * u(rng), 0.05 * u(rng), -0.45);
      T_base_camera =
          geometry::look_at(eye, eye + Y.linear() * Vector3d(0, 0, 1),
                            Y.linear() * Vector3d(std::cos(u(rng)), std::sin(u(rng)), 0));
    } else {
      const double dist = 0.45 + 0.1 * u(rng);
      const Vector3d dir = Vector3d(0.45 * u(rng), 0.45 * u(rng), -1).normalized();
      const Vector3d eye = centre + Y.linear() * (dist * dir);
      const double roll = 1.2 * u(rng);
      T_base_camera =
          geometry::look_at(eye, centre + Y.linear() * Vector3d(0.02 * u(rng), 0.02 * u(rng), 0),
                            Y.linear() * Vector3d(std::cos(roll), std::sin(roll), 0));
    }
    const Pose3 Tcp = T_base_camera.inverse() * Y;
    HandEyeSample smp;
    bool ok = true;
    for (const auto& p : pts) {
      auto uv = cam.project(Tcp * p);
      if (!uv || uv->x() < 0 || uv->y() < 0 || uv->x() > 1279 || uv->y() > 959) {
        ok = false;
        break;
      }
      smp.corners.push_back(*uv + corner_noise_px * Eigen::Vector2d(g(rng), g(rng)));
    }
    if (!ok) continue;
    smp.id = "s" + std::to_string(s.samples.size());
    smp.T_base_flange = T_base_camera * X.inverse();
    s.samples.push_back(smp);
    s.T_camera_pattern.push_back(Tcp);
  }
  return s;
}

std::vector<Pose3> flanges(const Synthetic& s) {
  std::vector<Pose3> v;
  for (const auto& x : s.samples) v.push_back(x.T_base_flange);
  return v;
}

double dt(const Pose3& a, const Pose3& b) { return geometry::translation_distance(a, b); }
double dq(const Pose3& a, const Pose3& b) { return geometry::rotation_angle_between(a, b); }

HandEyeOptions options() {
  HandEyeOptions o;
  o.pattern = test_pattern();
  return o;
}

TEST(HandEyeClosedForm, OursMatchOpenCvAndTruthNoiseFree) {
  const auto s = make_samples(15, 1);
  ASSERT_EQ(s.samples.size(), 15u);
  const auto A = flanges(s);
  const Pose3 tsai = hand_eye_tsai(A, s.T_camera_pattern);
  const Pose3 park = hand_eye_park(A, s.T_camera_pattern);
  const Pose3 cv_tsai = hand_eye_opencv(A, s.T_camera_pattern, HandEyeMethod::kTsai);
  const Pose3 cv_park = hand_eye_opencv(A, s.T_camera_pattern, HandEyeMethod::kPark);
  EXPECT_LT((tsai.matrix() - cv_tsai.matrix()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((park.matrix() - cv_park.matrix()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((tsai.matrix() - true_X().matrix()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((park.matrix() - true_X().matrix()).cwiseAbs().maxCoeff(), 1e-9);
  for (auto m : {HandEyeMethod::kHoraud, HandEyeMethod::kAndreff, HandEyeMethod::kDaniilidis}) {
    const Pose3 X = hand_eye_opencv(A, s.T_camera_pattern, m);
    EXPECT_LT(dt(X, true_X()), 1e-6) << to_string(m);
    EXPECT_LT(dq(X, true_X()), 1e-6) << to_string(m);
  }
  const Pose3 Y = average_base_pattern(A, s.T_camera_pattern, park);
  EXPECT_LT(dt(Y, true_Y()), 1e-9);
}

TEST(HandEyeClosedForm, RotationFromPureTranslations) {
  std::vector<Pose3> A, B;
  const Pose3 X = true_X(), Y = true_Y();
  const Pose3 T0 = geometry::look_at({0.8, 0.1, 0.6}, {0.8, 0.15, 0.05}, {1, 0, 0}) * X.inverse();
  for (const Vector3d& d : {Vector3d(0, 0, 0), Vector3d(0.05, 0, 0), Vector3d(0, 0.05, 0),
                            Vector3d(0, 0, 0.05), Vector3d(-0.04, 0.02, 0)}) {
    Pose3 T = T0;
    T.translation() += d;
    A.push_back(T);
    B.push_back((T * X).inverse() * Y);
  }
  const Eigen::Matrix3d R = hand_eye_rotation_from_translations(A, B);
  EXPECT_LT((R - X.linear()).cwiseAbs().maxCoeff(), 1e-12);
  // One direction only: refused.
  std::vector<Pose3> A1, B1;
  for (double k : {0.0, 0.02, 0.04}) {
    Pose3 T = T0;
    T.translation().x() += k;
    A1.push_back(T);
    B1.push_back((T * X).inverse() * Y);
  }
  EXPECT_THROW(hand_eye_rotation_from_translations(A1, B1), HandEyeError);
}

TEST(HandEyeRefine, RecoversTruthNoiseFreeFromPerturbedStart) {
  const auto s = make_samples(12, 2);
  RefineInput in;
  in.T_base_flange = flanges(s);
  for (const auto& x : s.samples) in.corners.push_back(x.corners);
  in.pattern_points = test_pattern().points();
  Pose3 X0 = true_X(), Y0 = true_Y();
  X0.translation() += Vector3d(0.01, -0.008, 0.012);
  X0.linear() =
      X0.linear() * Eigen::AngleAxisd(2 * kDeg, Vector3d(1, 1, 0).normalized()).toRotationMatrix();
  Y0.translation() += Vector3d(-0.01, 0.02, 0.005);
  Y0.linear() = Y0.linear() *
                Eigen::AngleAxisd(1.5 * kDeg, Vector3d(0, 1, 1).normalized()).toRotationMatrix();
  RefineOptions o;
  const RefineResult r = refine_hand_eye(in, test_intrinsics(), X0, Y0, o);
  EXPECT_TRUE(r.converged);
  EXPECT_LT(dt(r.T_flange_camera, true_X()), 1e-6);
  EXPECT_LT(dq(r.T_flange_camera, true_X()), 1e-6);
  EXPECT_LT(dt(r.T_base_pattern, true_Y()), 1e-6);
  EXPECT_LT(dq(r.T_base_pattern, true_Y()), 1e-6);
  EXPECT_LT(r.rms_px, 1e-6);
  // With the intrinsics free too, from a wrong focal length.
  auto K0 = test_intrinsics();
  K0.fx += 15;
  K0.fy -= 10;
  K0.distortion.k1 = -0.1;
  o.refine_intrinsics = true;
  o.max_iterations = 200;
  const RefineResult rk = refine_hand_eye(in, K0, X0, Y0, o);
  EXPECT_LT(dt(rk.T_flange_camera, true_X()), 1e-6);
  EXPECT_LT(dq(rk.T_flange_camera, true_X()), 1e-6);
  EXPECT_NEAR(rk.intrinsics.fx, test_intrinsics().fx, 1e-4);
}

TEST(HandEyeCalibrate, NoisyCornersAccurateWithUncertainty) {
  const auto s = make_samples(25, 3, 0.2);
  const HandEyeResult r =
      calibrate_hand_eye(s.samples, geometry::PinholeCamera(test_intrinsics()), options());
  EXPECT_FALSE(r.poses_inverted);
  EXPECT_EQ(r.flipped_samples, 0);
  EXPECT_EQ(r.closed_forms.size(), 7u);
  EXPECT_LT(dt(r.T_flange_camera, true_X()), 1e-3);
  EXPECT_LT(dq(r.T_flange_camera, true_X()), 0.05 * kDeg);
  EXPECT_LT(dt(r.T_base_pattern, true_Y()), 1e-3);
  EXPECT_NEAR(r.rms_px, 0.2 * std::sqrt(2.0), 0.05);
  EXPECT_LE(r.rms_px, r.closed_form_rms_px + 1e-12);
  // The 1σ estimate is the right order of magnitude: the error is within 5σ per axis.
  const Vector3d err_mm = (r.T_flange_camera.translation() - true_X().translation()) * 1e3;
  for (int a = 0; a < 3; ++a) {
    EXPECT_GT(r.sigma_flange_camera.translation_mm[a], 0.0);
    EXPECT_LT(std::abs(err_mm[a]), 5 * r.sigma_flange_camera.translation_mm[a] + 0.05);
  }
  EXPECT_EQ(r.residuals.size(), s.samples.size());
  EXPECT_EQ(r.residuals[3].id, "s3");
}

TEST(HandEyeCalibrate, ReportsInliersAndOutlierViewsWithoutDroppingThem) {
  // Gaussian corner noise σ = 0.2 px per coordinate: σ̂ from the median norm is σ, so the inlier
  // threshold is ≈ 0.6 px and P(‖e‖ > 3σ) = e^−4.5 ≈ 1.1 % of the corners fall outside; no view
  // stands out.
  auto s = make_samples(25, 5, 0.2);
  const geometry::PinholeCamera cam(test_intrinsics());
  const int np = test_pattern().point_count();
  const HandEyeResult clean = calibrate_hand_eye(s.samples, cam, options());
  EXPECT_NEAR(clean.inlier_threshold_px, 0.6, 0.06);
  EXPECT_GT(clean.inlier_corners, static_cast<int>(0.97 * 25 * np));
  EXPECT_LT(clean.inlier_corners, clean.corners_used);
  EXPECT_NEAR(clean.rms_inliers_px, clean.rms_px, 0.03);
  EXPECT_EQ(clean.outlier_views, 0);
  // One view's corners displaced by (3, −2) px (a bent pattern, a detection off by a blur): that
  // view is flagged by median + 3·1.4826·MAD, and nothing is dropped from rms_px.
  for (auto& c : s.samples[7].corners) c += Eigen::Vector2d(3.0, -2.0);
  const HandEyeResult r = calibrate_hand_eye(s.samples, cam, options());
  EXPECT_EQ(r.outlier_views, 1);
  EXPECT_TRUE(r.residuals[7].outlier_view);
  EXPECT_GT(r.residuals[7].rms_px, r.outlier_view_threshold_px);
  EXPECT_EQ(r.corners_used, 25 * np);
  EXPECT_LT(r.rms_inliers_px, r.rms_px);
  EXPECT_LE(r.inlier_corners, r.corners_used - np / 2);
}

TEST(HandEyeCalibrate, DetectsInvertedPoseConvention) {
  auto s = make_samples(15, 4);
  for (auto& x : s.samples) x.T_base_flange = x.T_base_flange.inverse();
  const HandEyeResult r =
      calibrate_hand_eye(s.samples, geometry::PinholeCamera(test_intrinsics()), options());
  EXPECT_TRUE(r.poses_inverted);
  EXPECT_LT(r.rms_inverted_px, 1e-6);
  EXPECT_GT(r.rms_as_given_px, 10.0);
  EXPECT_LT(dt(r.T_flange_camera, true_X()), 1e-6);
}

TEST(HandEyeCalibrate, MakesCornerOrderFlipsConsistent) {
  auto s = make_samples(16, 5);
  for (std::size_t i : {2u, 5u, 6u, 11u}) {
    std::reverse(s.samples[i].corners.begin(), s.samples[i].corners.end());
  }
  const HandEyeResult r =
      calibrate_hand_eye(s.samples, geometry::PinholeCamera(test_intrinsics()), options());
  EXPECT_EQ(r.flipped_samples, 4);
  EXPECT_TRUE(r.residuals[5].flipped);
  EXPECT_FALSE(r.residuals[4].flipped);
  EXPECT_LT(r.rms_px, 1e-6);
  EXPECT_LT(dt(r.T_flange_camera, true_X()), 1e-6);
}

void expect_error(const std::vector<HandEyeSample>& samples, const std::string& needle) {
  try {
    calibrate_hand_eye(samples, geometry::PinholeCamera(test_intrinsics()), options());
    ADD_FAILURE() << "no error; expected one containing '" << needle << "'";
  } catch (const HandEyeError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(HandEyeBadInput, TooLittleRotationDiversity) {
  const auto s = make_samples(12, 6, 0, /*single_axis=*/true);
  ASSERT_GE(s.samples.size(), 10u);
  expect_error(s.samples, "too little rotation diversity");
}

TEST(HandEyeBadInput, DuplicatedSample) {
  auto s = make_samples(10, 7);
  auto dup = s.samples[3];
  dup.id = "copy-of-s3";
  s.samples.push_back(dup);
  expect_error(s.samples, "have the same robot pose");
}

TEST(HandEyeBadInput, StalePose) {
  auto s = make_samples(10, 8);
  s.samples[6].T_base_flange = s.samples[5].T_base_flange;  // pose not refreshed after the move
  expect_error(s.samples, "stale");
}

TEST(HandEyeBadInput, DuplicateId) {
  auto s = make_samples(10, 8);
  s.samples[6].id = s.samples[2].id;
  expect_error(s.samples, "appears twice");
}

TEST(HandEyeBadInput, NonOrthonormalRotation) {
  auto s = make_samples(10, 9);
  s.samples[4].T_base_flange.linear() *= 1.001;
  expect_error(s.samples, "not orthonormal");
  s = make_samples(10, 9);
  s.samples[4].T_base_flange.matrix()(0, 3) = std::nan("");
  expect_error(s.samples, "non-finite");
}

TEST(HandEyeBadInput, MillimetresGivenAsMetres) {
  auto s = make_samples(12, 10);
  for (auto& x : s.samples) x.T_base_flange.translation() *= 1e3;
  expect_error(s.samples, "millimetres");
}

TEST(HandEyeBadInput, PatternNotFound) {
  auto s = make_samples(10, 11);
  s.samples[7].corners.clear();
  expect_error(s.samples, "'s7': pattern not found");
  s = make_samples(10, 11);
  s.samples[2].corners.pop_back();
  expect_error(s.samples, "53 corners");
}

TEST(HandEyeBadInput, TooFewSamples) {
  auto s = make_samples(2, 12);
  expect_error(s.samples, "at least 3");
}

TEST(HandEyeBadInput, WrongIntrinsicsOrPatternSizeFailByResidual) {
  auto s = make_samples(12, 13);
  auto o = options();
  o.pattern.spacing_m = 0.25;  // a tenfold wrong square size
  EXPECT_THROW(calibrate_hand_eye(s.samples, geometry::PinholeCamera(test_intrinsics()), o),
               HandEyeError);
}

}  // namespace
}  // namespace cfrp::calib
