// The automatic two-phase hand-eye calibration (after the published procedure), as a resumable
// state machine over the robot (drivers::RobotMotion) and a camera that finds the pattern.
//
// Start: the robot at a pose from which the pattern is fully visible (the technician jogs it
// there). Stations are stop-and-go: move, wait for arrival (the controller's settle), capture,
// detect; the sample pose is the pose the robot reports on arrival.
//
//   phase 1  from the start pose S, steps of phase1_step_m along ±X, ±Y, ±Z of the base frame
//            until the pattern leaves the view (or phase1_max_steps, or the work envelope), then
//            rotations about the flange Z axis (phase1_roll_deg). The rotation of
//            X = T_flange_camera comes from the pure translations alone (R_A = I ⇒ t_A = R_X t_B,
//            hand_eye_rotation_from_translations), its translation from the rolls (minimum-norm
//            along the roll axis, which rolls cannot observe). The pattern is localised from the
//            last station: T_base_pattern = T_base_flange(N−1) · X · T_camera_pattern(N−1).
//   phase 2  the camera on planes parallel to the pattern (plane_distances_m), at several
//            orientations (tilts of phase2_tilt_deg towards four azimuths, rolls about the
//            optical axis), on a grid of positions (phase2_grid × phase2_step_m around the
//            pattern centre) kept where the phase-1 estimate predicts the pattern fully in view
//            with a margin; then a closed form on all samples (HandEyeOptions::method) and the
//            joint refinement (calib/hand_eye.h).
//
// step() performs one station or one solve; state() is everything needed to resume (samples
// so far, position in the plan): a new AutoCalibration with restore(state) continues where the
// old one stopped. Threading: thread-compatible (one control thread).
#pragma once

#include <Eigen/Geometry>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "calib/hand_eye.h"
#include "drivers/camera.h"
#include "drivers/robot_motion.h"
#include "geometry/time.h"

namespace cfrp::calib {

// The camera as the procedure needs it: one image at rest, pattern detected (corners in pattern
// order) or nullopt (not found / not completely in view).
class PatternCamera {
 public:
  virtual ~PatternCamera() = default;
  virtual std::optional<std::vector<Eigen::Vector2d>> capture() = 0;
};

// PatternCamera over a camera driver (drivers/camera.h): discards queued frames, triggers
// (software trigger mode) or waits for the next frame, converts Mono8/12/16 to 8 bits (scaled
// by the image maximum) and detects the pattern. A station with no complete frame within
// `timeout` (the driver drops incomplete ones) is triggered again, up to `attempts` times; then
// capture() throws std::runtime_error — a camera that delivers nothing is not "pattern out of
// view". After a retry it also waits (up to `timeout` each) for the late frames of the triggers
// that timed out, so that none is taken as the next station's image. Borrows the camera;
// thread-compatible.
class DriverPatternCamera final : public PatternCamera {
 public:
  DriverPatternCamera(drivers::Camera& camera, const PatternSpec& pattern, bool software_trigger,
                      geometry::Duration timeout, int attempts = 3);
  std::optional<std::vector<Eigen::Vector2d>> capture() override;
  int retries() const { return retries_; }  // frames triggered again so far

 private:
  drivers::Camera& camera_;
  PatternSpec pattern_;
  bool trigger_;
  geometry::Duration timeout_;
  int attempts_;
  int retries_ = 0;
};

struct AutoCalibrationConfig {
  HandEyeOptions hand_eye;                // pattern, closed form, refinement
  geometry::CameraIntrinsics intrinsics;  // calibrated beforehand (calib intrinsics)
  double phase1_step_m = 0.02;
  int phase1_max_steps = 8;
  std::vector<double> phase1_roll_deg = {-30, -15, 15, 30};
  std::vector<double> plane_distances_m = {0.40, 0.45, 0.50};
  std::vector<double> phase2_roll_deg = {-30, 0, 30};  // at zero tilt
  double phase2_tilt_deg = 20;                         // towards 0°, 90°, 180°, 270°
  int phase2_grid = 1;                                 // positions −n…n per axis
  double phase2_step_m = 0.03;
  double visibility_margin_px = 15;
  // A detection whose own pattern pose (PnP with the intrinsics) leaves a reprojection RMS above
  // this is a wrong detection (a corner on an edge of the view, a reflection): it is counted
  // (AutoState::bad_detections) and treated like "pattern not seen", never a sample. A correct
  // detection fits to ~0.1–0.3 px.
  double max_view_rms_px = 1.0;
  Eigen::AlignedBox3d envelope{Eigen::Vector3d::Constant(-3.0), Eigen::Vector3d::Constant(3.0)};
  geometry::Duration move_timeout = std::chrono::seconds(60);

  std::vector<std::string> validate() const;  // every violation
};

enum class AutoPhase { kPhase1Translate, kPhase1Roll, kPhase1Solve, kPhase2, kPhase2Solve, kDone };
const char* to_string(AutoPhase p);

struct AutoState {
  AutoPhase phase = AutoPhase::kPhase1Translate;
  bool started = false;
  geometry::Pose3 T_base_flange_start = geometry::Pose3::Identity();
  int direction = 0, step = 0;  // phase 1 translate: direction 0…5 (±X, ±Y, ±Z), step count
  std::size_t next = 0;         // phase 1 roll / phase 2: index into the plan
  std::vector<geometry::Pose3> plan;  // phase 2 flange targets
  std::vector<HandEyeSample> samples;
  std::size_t phase1_samples = 0;
  geometry::Pose3 phase1_T_flange_camera = geometry::Pose3::Identity();
  geometry::Pose3 phase1_T_base_pattern = geometry::Pose3::Identity();
  int stations = 0, not_seen = 0, move_failures = 0, outside_envelope = 0;
  int bad_detections = 0;  // of not_seen: detected, but rejected by max_view_rms_px
};

struct AutoResult {
  geometry::Pose3 phase1_T_flange_camera, phase1_T_base_pattern;
  geometry::Pose3 closed_T_flange_camera, closed_T_base_pattern;  // phase 2 closed form
  HandEyeResult refined;                                          // phase 2 refined
  int stations = 0, samples = 0, phase1_samples = 0, not_seen = 0, move_failures = 0;
  int bad_detections = 0;
};

class AutoCalibration {
 public:
  // Throws std::invalid_argument listing every config violation. Borrows robot and camera.
  AutoCalibration(const AutoCalibrationConfig& config, drivers::RobotMotion& robot,
                  PatternCamera& camera);

  void restore(const AutoState& state) { state_ = state; }
  const AutoState& state() const { return state_; }
  bool done() const { return state_.phase == AutoPhase::kDone; }

  // One station or one solve. Throws HandEyeError when a phase cannot be solved (pattern not
  // visible at the start, too few samples) and std::runtime_error when the robot cannot reach
  // the start pose.
  void step();
  // step() until done; `progress` after every step.
  AutoResult run(const std::function<void(const AutoState&)>& progress = {});
  AutoResult result() const;  // valid when done()

 private:
  bool visit(const geometry::Pose3& target, const std::string& id);
  void solve_phase1();
  void plan_phase2();
  AutoCalibrationConfig config_;
  drivers::RobotMotion& robot_;
  PatternCamera& camera_;
  AutoState state_;
  std::optional<AutoResult> result_;
};

}  // namespace cfrp::calib
