#include "mapping/registration.h"

#include <gtest/gtest.h>

#include "mapping/fibre_mapping.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "tests/mapping/test_meshes.h"

namespace cfrp::mapping {
namespace {

// Mean distance between where the registration sampled the reference pixels in every image and
// where the true surface point projects, for a sensor gliding over a plate at constant speed and
// reported poses with white noise (the robot's, MODELS.md F: 0.05 mm, 0.01° — scaled up here).
// `configured_noise` scales the pose noise the registration is told about (1: the injected one).
// `frames` frames are fed (the set is the last 8) with a pose window of `window`; with `jump`
// the frames before the set were taken 10 mm to the side (the window then spans a path that is
// no polynomial of degree 2); frames skip … skip + skipped − 1 are taken but never reach the
// registration (dropped upstream: their ids are missing).
struct RegistrationError {
  double mean_px = 0;
  bool smoothed = false;
};
RegistrationError registration_error(int pose_smoothing_degree, double configured_noise = 1.0,
                                     int frames = 8, int window = 8, bool jump = false,
                                     int skip = -1, int skipped = 0) {
  const auto mesh = testing::make_grid(0.1, 8);
  const auto camera = testing::make_camera(160, 120, 200.0);
  RegistrationConfig rc;
  rc.set_size = 8;
  rc.pose_smoothing_degree = pose_smoothing_degree;
  rc.pose_smoothing_window = window;
  rc.pose_noise_m = 0.0005 * configured_noise;
  rc.pose_noise_rad = 0.001 * configured_noise;
  // Each frame's depth buffer is rendered at its reported pose and sampled at the smoothed one:
  // with this test's 10× noise the two differ by up to ~2 mm in depth (the plate occludes
  // nothing, so the occlusion test only needs to let that through).
  rc.occlusion_tolerance_m = 0.005;
  Registration reg(mesh, camera, rc);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> g(0.0, 1.0);
  const cv::Mat image(120, 160, CV_32FC1, cv::Scalar(100.0f));
  std::vector<geometry::Pose3> truth;
  for (int i = 0; i < frames; ++i) {
    const int k = i - (frames - 8);  // the set's frames are k = 0…7
    Eigen::Vector3d eye(-0.004 + 0.001 * k, 0.0005 * k, 0.15);
    if (jump && k < 0) eye.x() += 0.01;
    const geometry::Pose3 T = testing::look_at(eye, eye - Eigen::Vector3d(0, 0, 0.15));
    truth.push_back(T);
    geometry::Pose3 reported = T;
    reported.translation() += 0.0005 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    const Eigen::Vector3d w = 0.001 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    reported.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix() * T.linear();
    if (i >= skip && i < skip + skipped) continue;
    EXPECT_EQ(reg.add_frame({image, reported, i % 8, static_cast<std::uint64_t>(i)}), SetStatus::kOk);
  }
  truth.erase(truth.begin(), truth.end() - 8);
  RegisteredSet set;
  SampleLocations where;
  EXPECT_EQ(reg.register_latest(set, &where), SetStatus::kOk);
  // The true point behind each reference pixel: intersect the true reference ray with the plate
  // (the grid's bumps are ±2 mm: use the registered point's height, good to first order).
  const geometry::PinholeCamera pinhole = camera.undistorted();
  double sum = 0;
  int count = 0;
  for (int v = 10; v < 110; v += 7) {
    for (int u = 10; u < 150; u += 7) {
      const std::size_t p = static_cast<std::size_t>(v) * 160 + u;
      if (!set.valid[p]) continue;
      const geometry::Pose3& Tr = truth[4];
      const Eigen::Vector3d ray = Tr.linear() * pinhole.unproject({u, v}).value();
      const double z = set.point[p].z();
      const Eigen::Vector3d X = Tr.translation() + ray * ((z - Tr.translation().z()) / ray.z());
      for (int i = 0; i < 8; ++i) {
        const auto uv = camera.project(truth[static_cast<std::size_t>(i)].inverse() * X);
        if (!uv) continue;
        sum += (where.uv[p * 8 + i].cast<double>() - *uv).norm();
        ++count;
      }
    }
  }
  EXPECT_GT(count, 1000);
  return {sum / count, set.poses_smoothed};
}

TEST(RegistrationTest, SmoothingTheReportedPosesOfASetCutsTheRegistrationError) {
  const RegistrationError raw = registration_error(-1);
  const RegistrationError smoothed = registration_error(2);
  EXPECT_FALSE(raw.smoothed);
  EXPECT_TRUE(smoothed.smoothed);
  EXPECT_GT(raw.mean_px, 0.5);  // 0.5 mm at 0.75 mm/px, 0.06° at 200 px focal length
  EXPECT_LT(smoothed.mean_px, 0.75 * raw.mean_px) << "raw " << raw.mean_px << " smoothed " << smoothed.mean_px;
}

// The poses of the frames before the set determine the set's relative poses better: 16 frames
// of the same straight glide, the polynomial over the last 12 against the set's 8 alone. With
// noise the fit cannot explain (the registration told the robot is 10× quieter) the window is
// refused like the set, and the reported poses are kept.
TEST(RegistrationTest, APoseWindowLongerThanTheSetCutsTheRegistrationErrorFurther) {
  const RegistrationError set_only = registration_error(2, 1.0, 16, 8);
  const RegistrationError window = registration_error(2, 1.0, 16, 12);
  EXPECT_TRUE(set_only.smoothed);
  EXPECT_TRUE(window.smoothed);
  EXPECT_LT(window.mean_px, 0.85 * set_only.mean_px)
      << "set only " << set_only.mean_px << " window " << window.mean_px;
  const RegistrationError raw = registration_error(-1, 1.0, 16, 12);
  const RegistrationError refused = registration_error(2, 0.1, 16, 12);
  EXPECT_FALSE(refused.smoothed);
  EXPECT_DOUBLE_EQ(refused.mean_px, raw.mean_px);
}

// Frames dropped before the set leave a gap in the frame ids, which are the window's time axis:
// the window still fits (much better than the set alone), where counting frames would put the
// poses before the gap three frames (3 mm) off.
TEST(RegistrationTest, FramesDroppedInTheWindowLeaveAGapNotAnError) {
  const RegistrationError set_only = registration_error(2, 1.0, 24, 8, false, 8, 3);
  const RegistrationError window = registration_error(2, 1.0, 24, 20, false, 8, 3);
  EXPECT_TRUE(window.smoothed);
  // (Counted in frames, the window passes the noise test here but is biased: 0.59× the set's
  // error; on frame ids 0.13×.)
  EXPECT_LT(window.mean_px, 0.4 * set_only.mean_px)
      << "set only " << set_only.mean_px << " window " << window.mean_px;
}

// A window whose earlier frames do not continue the set's path is not a polynomial of degree 2:
// its fit is refused and the set's own poses are fitted, exactly as with no window.
TEST(RegistrationTest, AWindowTheMotionDoesNotFitFallsBackToTheSet) {
  // Without the jump these 12 frames are fitted as one window (a different result)...
  EXPECT_NE(registration_error(2, 1.0, 12, 12).mean_px, registration_error(2, 1.0, 12, 8).mean_px);
  // ...with it, the window is refused.
  const RegistrationError set_only = registration_error(2, 1.0, 12, 8, /*jump=*/true);
  const RegistrationError window = registration_error(2, 1.0, 12, 12, /*jump=*/true);
  EXPECT_TRUE(window.smoothed);
  EXPECT_DOUBLE_EQ(window.mean_px, set_only.mean_px);
}

TEST(RegistrationTest, ASetWhoseResidualsThePoseNoiseDoesNotExplainIsNotSmoothed) {
  // The same poses, but the registration is told the robot is 10× quieter: the residuals around
  // the polynomial are then evidence that the motion is not polynomial, and smoothing is skipped.
  const RegistrationError raw = registration_error(-1);
  const RegistrationError refused = registration_error(2, 0.1);
  EXPECT_FALSE(refused.smoothed);
  EXPECT_DOUBLE_EQ(refused.mean_px, raw.mean_px);
  // Twice the injected noise is still consistent with it: smoothed.
  EXPECT_TRUE(registration_error(2, 2.0).smoothed);
}

TEST(RegistrationTest, RejectsASmoothingDegreeTheSetCannotDetermine) {
  RegistrationConfig rc;
  rc.set_size = 5;
  rc.pose_smoothing_degree = 4;
  EXPECT_FALSE(rc.validate().empty());
  rc.pose_smoothing_degree = 2;
  EXPECT_TRUE(rc.validate().empty());
}

// Invalid inputs on the real-time path: each refused frame is counted with its reason, nothing
// throws, and the next N good frames give a good set again.
// A grid step k: set pixel p stands for reference pixel reference_pixel(p), with that pixel's
// surface point, and every image is prefiltered by the centred k-pixel box before it is
// sampled. The image is a ramp plus stripes whose period the box averages out exactly (period k
// for odd k; period 2 for even k, whose k + 1 taps have half-weight ends), so each sample must
// equal the ramp at its position plus the stripes' mean; on the full grid (k = 1) the stripes
// are still there.
TEST(RegistrationTest, AGridStepSamplesTheBoxAverageAtTheCellsReferencePixel) {
  const auto mesh = testing::make_grid(0.1, 8);
  const auto camera = testing::make_camera(160, 120, 200.0);
  const auto pose = [](int k) {
    const Eigen::Vector3d eye(-0.004 + 0.0008 * k, 0.0003 * k, 0.15);
    return testing::look_at(eye, eye - Eigen::Vector3d(0, 0, 0.15));
  };
  RegisteredSet full;
  for (const int step : {1, 2, 3, 4}) {
    SCOPED_TRACE(step);
    const int period = step % 2 == 1 ? std::max(step, 2) : 2;
    cv::Mat image(120, 160, CV_32FC1);
    for (int v = 0; v < 120; ++v) {
      for (int u = 0; u < 160; ++u) {
        image.at<float>(v, u) = 500.0f + 2.0f * u + 3.0f * v + (u % period == 0 ? 60.0f : 0.0f) +
                                (v % period == 0 ? 30.0f : 0.0f);
      }
    }
    const double stripes_mean = 90.0 / period;
    RegistrationConfig rc;
    rc.grid_step_px = step;
    Registration reg(mesh, camera, rc);
    for (int k = 0; k < 8; ++k) {
      ASSERT_EQ(reg.add_frame({image, pose(k), k, static_cast<std::uint64_t>(k)}), SetStatus::kOk);
    }
    RegisteredSet set;
    SampleLocations where;
    ASSERT_EQ(reg.register_latest(set, &where), SetStatus::kOk);
    ASSERT_EQ(set.step, step);
    ASSERT_EQ(set.width, 160 / step);
    ASSERT_EQ(set.height, 120 / step);
    if (step == 1) full = set;
    int checked = 0;
    double max_deviation = 0;  // |sample − ramp − stripes' mean|
    for (std::size_t p = 0; p < set.valid.size(); ++p) {
      if (!set.valid[p]) continue;
      const Eigen::Vector2i q = set.reference_pixel(p);
      ASSERT_LT(q.x(), 160);
      ASSERT_LT(q.y(), 120);
      const std::size_t pf = static_cast<std::size_t>(q.y()) * 160 + static_cast<std::size_t>(q.x());
      ASSERT_TRUE(full.valid[pf]);  // the same point on the full grid
      EXPECT_LT((set.point[p] - full.point[pf]).norm(), 1e-6f);
      for (int i = 0; i < 8; ++i) {
        const Eigen::Vector2f uv = where.uv[p * 8 + static_cast<std::size_t>(i)];
        // Away from the borders the box sees no repeated edge pixel.
        if (uv.x() < 3 || uv.y() < 3 || uv.x() > 156 || uv.y() > 116) continue;
        const double ramp = 500.0 + 2.0 * uv.x() + 3.0 * uv.y();
        const double got = set.value(p, i);
        max_deviation = std::max(max_deviation, std::abs(got - ramp - stripes_mean));
        ++checked;
      }
    }
    EXPECT_GT(checked, 1000 / (step * step));
    if (step == 1) {
      EXPECT_GT(max_deviation, 10.0);  // unfiltered: the stripes show
    } else {
      EXPECT_LT(max_deviation, 0.02);
    }
  }
}

TEST(RegistrationTest, TheGridStepForAVoxelIsTheCoarsestCellNoWiderThanIt) {
  // 0.15 m stand-off, fx 1000: 0.15 mm pixels.
  EXPECT_EQ(grid_step_for_voxel(0.5e-3, 0.15, 1000), 3);
  EXPECT_EQ(grid_step_for_voxel(0.45e-3, 0.15, 1000), 3);
  EXPECT_EQ(grid_step_for_voxel(0.44e-3, 0.15, 1000), 2);
  EXPECT_EQ(grid_step_for_voxel(0.5e-3, 0.15, 500), 1);   // 0.3 mm pixels
  EXPECT_EQ(grid_step_for_voxel(5e-3, 0.15, 1000), 4);    // at most 4
  EXPECT_EQ(grid_step_for_voxel(0.1e-3, 0.15, 1000), 1);  // pixels wider than the voxel
  EXPECT_EQ(grid_step_for_voxel(0, 0.15, 1000), 1);
  RegistrationConfig rc;
  rc.grid_step_px = 5;
  EXPECT_FALSE(rc.validate().empty());
  rc.grid_step_px = 0;
  EXPECT_FALSE(rc.validate().empty());
}

class RejectionTest : public ::testing::Test {
 protected:
  static constexpr int kN = 8;
  RejectionTest()
      : mesh_(testing::make_grid(0.1, 8)), camera_(testing::make_camera(160, 120, 200.0)),
        reg_(mesh_, camera_, RegistrationConfig{}), good_(120, 160, CV_16UC1, cv::Scalar(500)) {}

  static geometry::Pose3 pose(int k) {
    const Eigen::Vector3d eye(-0.004 + 0.0008 * k, 0.0, 0.15);
    return testing::look_at(eye, eye - Eigen::Vector3d(0, 0, 0.15));
  }
  PosedImage frame(int k) const {
    return {good_, pose(k), k % kN, static_cast<std::uint64_t>(k)};
  }
  // N good frames after a refusal: the set is registered with valid pixels.
  void expect_recovers(int& k) {
    RegisteredSet set;
    EXPECT_EQ(reg_.register_latest(set), SetStatus::kNotEnoughFrames);
    for (int j = 0; j < kN; ++j, ++k) ASSERT_EQ(reg_.add_frame(frame(k)), SetStatus::kOk);
    ASSERT_EQ(reg_.register_latest(set), SetStatus::kOk);
    EXPECT_GT(set.num_valid, 1000u);
  }

  geometry::TriangleMesh mesh_;
  geometry::PinholeCamera camera_;
  Registration reg_;
  cv::Mat good_;
};

TEST_F(RejectionTest, ImagesOfTheWrongSizeOrType) {
  int k = 0;
  for (; k < kN; ++k) ASSERT_EQ(reg_.add_frame(frame(k)), SetStatus::kOk);
  PosedImage f = frame(k++);
  f.image = cv::Mat(120, 161, CV_16UC1, cv::Scalar(500));
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadImage);
  EXPECT_EQ(reg_.counters().reasons.wrong_size, 1u);
  expect_recovers(k);
  f = frame(k++);
  f.image = cv::Mat(120, 160, CV_8UC1, cv::Scalar(5));
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadImage);
  f.image = cv::Mat();
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadImage);
  EXPECT_EQ(reg_.counters().reasons.wrong_type, 2u);
  EXPECT_EQ(reg_.counters().rejected_bad_image, 3u);
  expect_recovers(k);
}

TEST_F(RejectionTest, NanOrInfiniteIntensities) {
  int k = 0;
  cv::Mat bad(120, 160, CV_32FC1, cv::Scalar(500.0f));
  bad.at<float>(77, 3) = std::numeric_limits<float>::quiet_NaN();
  PosedImage f = frame(k++);
  f.image = bad;
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadImage);
  bad.at<float>(77, 3) = 1.0f;
  bad.at<float>(119, 159) = std::numeric_limits<float>::infinity();
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadImage);
  EXPECT_EQ(reg_.counters().reasons.non_finite_intensity, 2u);
  bad.at<float>(119, 159) = 2.0f;  // a good float image is accepted
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kOk);
  expect_recovers(k);
}

TEST_F(RejectionTest, MissingNonFiniteOrNonRigidPoses) {
  int k = 0;
  PosedImage f = frame(k++);
  f.has_pose = false;
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadPose);
  f = frame(k++);
  f.T_part_camera.translation().x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadPose);
  f = frame(k++);
  f.T_part_camera.linear() *= 1.01;  // scaled: not orthonormal
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadPose);
  f = frame(k++);
  f.T_part_camera.linear().col(0) *= -1.0;  // a reflection: det = −1
  EXPECT_EQ(reg_.add_frame(f), SetStatus::kBadPose);
  const RejectionReasons& why = reg_.counters().reasons;
  EXPECT_EQ(why.missing_pose, 1u);
  EXPECT_EQ(why.non_finite_pose, 1u);
  EXPECT_EQ(why.non_rigid_pose, 2u);
  EXPECT_EQ(reg_.counters().rejected_bad_pose, 4u);
  expect_recovers(k);
}

TEST_F(RejectionTest, EstimationRefusesAnInconsistentSetAndTheNextGoodOneWorks) {
  int k = 0;
  for (; k < kN; ++k) ASSERT_EQ(reg_.add_frame(frame(k)), SetStatus::kOk);
  RegisteredSet set;
  ASSERT_EQ(reg_.register_latest(set), SetStatus::kOk);
  FibreEstimationConfig ec;
  for (int i = 0; i < kN; ++i) {
    const double a = 2 * 3.14159265358979323846 * i / kN;
    ec.led_positions_camera.emplace_back(0.0866 * std::cos(a), 0.0866 * std::sin(a), 0.0);
  }
  FibreMeasurements meas;
  RegisteredSet bad = set;
  bad.led[3] = 9;  // an LED the sensor model does not have
  EXPECT_EQ(estimate_fibres(bad, ec, SurfaceFilterConfig{}, meas), EstimateStatus::kBadSet);
  bad = set;
  bad.T_part_camera[2](0, 3) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(estimate_fibres(bad, ec, SurfaceFilterConfig{}, meas), EstimateStatus::kBadSet);
  bad = set;
  bad.values.resize(10);
  EXPECT_EQ(estimate_fibres(bad, ec, SurfaceFilterConfig{}, meas), EstimateStatus::kBadSet);
  EXPECT_EQ(meas.rejected_sets, 3u);
  EXPECT_EQ(meas.accepted, 0u);
  EXPECT_EQ(estimate_fibres(set, ec, SurfaceFilterConfig{}, meas), EstimateStatus::kOk);
  EXPECT_EQ(meas.registered, set.num_valid);
  EXPECT_EQ(meas.rejected_sets, 3u);
}

}  // namespace
}  // namespace cfrp::mapping
