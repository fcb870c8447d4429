#include "calib/auto_procedure.h"

#include <gtest/gtest.h>

#include <random>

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
