#include "calib/auto_procedure.h"

#include <gtest/gtest.h>

#include <deque>
#include <opencv2/imgproc.hpp>
#include <random>

#include "drivers/camera.h"
#include "sim/pattern_cell.h"
#include "sim/sensor.h"

namespace cfrp::calib {
namespace {

using Eigen::Vector3d;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

// True corners + noise at the simulated robot's true pose (the renderer has its own tests).
class ProjectedCamera final : public PatternCamera {
 public:
  ProjectedCamera(sim::PatternCell& cell, const sim::SimulatedRobot& robot)
      : cell_(cell), robot_(robot) {}
  std::optional<std::vector<Eigen::Vector2d>> capture() override {
    return cell_.corners(robot_.true_pose());
  }

 private:
  sim::PatternCell& cell_;
  const sim::SimulatedRobot& robot_;
};

struct Scene {
  sim::PatternCellConfig cell;
  Pose3 start;
  PatternSpec spec{PatternKind::kChessboard, 8, 5, 0.015};
};

Scene make_scene(const std::string& placement, std::uint64_t seed, double corner_noise_px) {
  Scene s;
  s.cell.camera = sim::SensorConfig{}.camera;
  s.cell.target.cols = 8;
  s.cell.target.rows = 5;
  s.cell.target.spacing_m = 0.015;
  s.cell.corner_noise_px = corner_noise_px;
  s.cell.seed = seed;
  s.cell.T_flange_camera = geometry::from_translation_quaternion(
      {0.03, -0.02, 0.11},
      Eigen::Quaterniond(Eigen::AngleAxisd(6 * kDeg, Vector3d(1, -2, 0.5).normalized())));
  s.cell.T_base_pattern = sim::pattern_placement(placement, {0.9, 0.02, 0.3}, s.cell.target);
  std::mt19937_64 rng(seed);
  s.start = sim::random_start_pose(s.cell, rng);
  return s;
}

AutoCalibrationConfig config_for(const Scene& s) {
  AutoCalibrationConfig c;
  c.intrinsics = s.cell.camera;
  c.hand_eye.pattern = s.spec;
  c.hand_eye.convention = PoseConvention::kAsGiven;
  return c;
}

// A driver camera whose answer to the first software trigger is late (a loaded host): it misses
// the timeout, arrives during the retry, and the retry's own frame is still on its way when the
// robot reaches the next station (invisible to a zero-timeout drain, there for a waiting call).
class LateFirstFrameCamera final : public drivers::Camera {
 public:
  LateFirstFrameCamera() : frames_(kW, kH, drivers::PixelFormat::kMono8) { frames_.start(); }
  void start() override {}
  void stop() override {}
  void software_trigger() override {
    frames_.push(image_, geometry::CameraTime{}, geometry::HostTime{});
    queue_.push_back(std::move(*frames_.next_frame(geometry::Duration::zero())));
  }
  std::optional<drivers::Frame> next_frame(geometry::Duration timeout) override {
    if (timeout == geometry::Duration::zero() || queue_.empty()) return std::nullopt;
    if (waits_++ == 0) return std::nullopt;  // the first trigger's frame misses its timeout
    drivers::Frame f = std::move(queue_.front());
    queue_.pop_front();
    return f;
  }
  drivers::CameraStats stats() const override { return {}; }
  // The scene: a chessboard of 9 × 7 squares of 24 px with its first inner corner at (x0, y0).
  void show_board_at(int x0, int y0) {
    cv::Mat img(kH, kW, CV_8UC1, cv::Scalar(255));
    for (int r = 0; r < 7; ++r)
      for (int c = 0; c < 9; ++c)
        if ((r + c) % 2 == 0)
          cv::rectangle(img, cv::Rect(x0 - 24 + 24 * c, y0 - 24 + 24 * r, 24, 24), cv::Scalar(0),
                        cv::FILLED);
    image_.assign(img.data, img.data + img.total());
  }
  static constexpr int kW = 400, kH = 300;

 private:
  drivers::FakeCamera frames_;  // makes the pooled frames
  std::vector<std::uint8_t> image_;
  std::deque<drivers::Frame> queue_;
  int waits_ = 0;
};

TEST(DriverPatternCamera, LateFrameOfARetryIsNotTheNextStationsImage) {
  LateFirstFrameCamera camera;
  const PatternSpec spec{PatternKind::kChessboard, 8, 6, 0.02};
  DriverPatternCamera cam(camera, spec, true, std::chrono::milliseconds(10));
  auto near = [](const std::vector<Eigen::Vector2d>& c, double x, double y) {
    for (const auto& p : c)  // the corner order may start at either end of the board
      if ((p - Eigen::Vector2d(x, y)).norm() < 2.0) return true;
    return false;
  };
  camera.show_board_at(60, 50);  // station 1
  const auto first = cam.capture();
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ(cam.retries(), 1);
  EXPECT_TRUE(near(*first, 60 - 0.5, 50 - 0.5) || near(*first, 60, 50));
  camera.show_board_at(150, 110);  // the robot moved: station 2
  const auto second = cam.capture();
  ASSERT_TRUE(second.has_value());
  EXPECT_EQ(cam.retries(), 1);
  EXPECT_FALSE(near(*second, 60 - 0.5, 50 - 0.5) || near(*second, 60, 50))
      << "station 2 got station 1's image";
}

TEST(AutoCalibration, MeetsAccuracyWithNoiseForEveryPlacement) {
  for (const char* placement : {"vertical", "horizontal", "inclined"}) {
    const Scene s = make_scene(placement, 7, 0.2);
    sim::PatternCell cell(s.cell);
    sim::SimulatedRobot robot(s.start, 0.05e-3, 0.01, 11);
    ProjectedCamera cam(cell, robot);
    auto config = config_for(s);
    config.plane_distances_m = {0.40, 0.50};  // lighter than the default three planes
    AutoCalibration proc(config, robot, cam);
    const AutoResult r = proc.run();
    const auto& X = r.refined.T_flange_camera;
    const auto& Y = r.refined.T_base_pattern;
    EXPECT_LT(geometry::translation_distance(X, s.cell.T_flange_camera), 1.0e-3) << placement;
    EXPECT_LT(geometry::rotation_angle_between(X, s.cell.T_flange_camera), 0.1 * kDeg) << placement;
    EXPECT_LT(geometry::translation_distance(Y, s.cell.T_base_pattern), 1.5e-3) << placement;
    // Phase 1 is rough; phase 2 closed form better; refinement best.
    EXPECT_LT(geometry::rotation_angle_between(r.phase1_T_flange_camera, s.cell.T_flange_camera),
              2 * kDeg);
    EXPECT_GT(r.samples, 50) << placement;
    EXPECT_GT(r.phase1_samples, 10) << placement;
  }
}

TEST(AutoCalibration, NoiseFreeRecoversTruth) {
  const Scene s = make_scene("inclined", 3, 0.0);
  sim::PatternCell cell(s.cell);
  sim::SimulatedRobot robot(s.start, 0, 0, 1);
  ProjectedCamera cam(cell, robot);
  AutoCalibration proc(config_for(s), robot, cam);
  const AutoResult r = proc.run();
  EXPECT_LT(geometry::translation_distance(r.refined.T_flange_camera, s.cell.T_flange_camera),
            1e-6);
  EXPECT_LT(geometry::rotation_angle_between(r.refined.T_flange_camera, s.cell.T_flange_camera),
            1e-6);
  EXPECT_LT(geometry::translation_distance(r.closed_T_flange_camera, s.cell.T_flange_camera), 1e-6);
  // Phase 1 alone: rotation from translations exact.
  EXPECT_LT(geometry::rotation_angle_between(r.phase1_T_flange_camera, s.cell.T_flange_camera),
            1e-6);
}

TEST(AutoCalibration, ResumesFromSavedState) {
  const Scene s = make_scene("vertical", 5, 0.0);
  AutoResult whole;
  {
    sim::PatternCell cell(s.cell);
    sim::SimulatedRobot robot(s.start, 0, 0, 1);
    ProjectedCamera cam(cell, robot);
    AutoCalibration proc(config_for(s), robot, cam);
    whole = proc.run();
  }
  sim::PatternCell cell(s.cell);
  sim::SimulatedRobot robot(s.start, 0, 0, 1);
  ProjectedCamera cam(cell, robot);
  AutoState saved;
  {
    AutoCalibration proc(config_for(s), robot, cam);
    while (!(proc.state().phase == AutoPhase::kPhase2 && proc.state().next >= 10)) proc.step();
    saved = proc.state();  // in the middle of phase 2
  }
  EXPECT_EQ(saved.phase, AutoPhase::kPhase2);
  AutoCalibration resumed(config_for(s), robot, cam);
  resumed.restore(saved);
  const AutoResult r = resumed.run();
  EXPECT_EQ(r.samples, whole.samples);
  EXPECT_LT(
      geometry::translation_distance(r.refined.T_flange_camera, whole.refined.T_flange_camera),
      1e-9);
}

TEST(AutoCalibration, PatternNotVisibleAtStartIsAnError) {
  Scene s = make_scene("vertical", 5, 0.0);
  s.start.translation() += Vector3d(0, 0.5, 0);  // looking past the pattern
  sim::PatternCell cell(s.cell);
  sim::SimulatedRobot robot(s.start, 0, 0, 1);
  ProjectedCamera cam(cell, robot);
  AutoCalibration proc(config_for(s), robot, cam);
  try {
    proc.run();
    FAIL() << "no error";
  } catch (const HandEyeError& e) {
    EXPECT_NE(std::string(e.what()).find("not (completely) visible from the start pose"),
              std::string::npos)
        << e.what();
  }
}

TEST(AutoCalibration, InvalidConfigIsAnError) {
  const Scene s = make_scene("vertical", 5, 0.0);
  sim::PatternCell cell(s.cell);
  sim::SimulatedRobot robot(s.start, 0, 0, 1);
  ProjectedCamera cam(cell, robot);
  auto c = config_for(s);
  c.plane_distances_m.clear();
  c.phase1_step_m = -1;
  try {
    AutoCalibration proc(c, robot, cam);
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("plane_distances_m"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("phase1_step_m"), std::string::npos);
  }
}

}  // namespace
}  // namespace cfrp::calib
