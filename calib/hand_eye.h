// Hand-eye calibration of a camera on the robot flange, looking at a fixed pattern.
//
// Unknowns: X = T_flange_camera and Y = T_base_pattern. For every sample i (robot at
// T_base_flange_i, pattern seen as T_camera_pattern_i):
//   Y = T_base_flange_i · X · T_camera_pattern_i
// so for a pair (i, j):  A X = X B  with  A = T_base_flange_i⁻¹ T_base_flange_j,
//                                         B = T_camera_pattern_i T_camera_pattern_j⁻¹.
//
// calibrate_hand_eye() does the whole job on raw samples (robot pose + detected pattern corners,
// each with an explicit id):
//   1. input checks (clear HandEyeError, never a number): non-orthonormal or non-finite poses,
//      pattern not found / wrong corner count, duplicated samples, stale poses (same pose, other
//      image), too little rotation diversity (≥ 2 clearly non-parallel rotation axes among
//      relative motions of at least min_pair_rotation_deg);
//   2. per-image pattern pose (PnP), chessboard corner-ordering flips made consistent: a flip
//      is a 180° turn of the pattern frame, found because the rotation angle of A and B must be
//      equal (it is invariant to the unknown X and to the pose direction convention);
//   3. pose direction convention: T_base_flange as given or its inverse, picked by the
//      reprojection residual of the closed form; if neither fits, the residual with the
//      translations scaled by 1e±3 is tried to name a unit mistake, and it fails;
//   4. closed forms: our Tsai–Lenz and Park–Martin (Eigen) and all five of OpenCV's
//      cv::calibrateHandEye (Tsai, Park, Horaud, Andreff, Daniilidis);
//   5. joint refinement of X and Y (optionally the intrinsics) minimising the corner reprojection
//      error over all images with a robust loss (Huber or Cauchy, Levenberg–Marquardt), with
//      residuals per sample and a covariance-based 1σ uncertainty.
//
// Units: metres, radians inside; pixels for image residuals. Thread-compatible free functions.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "calib/pattern.h"
#include "geometry/camera.h"
#include "geometry/pose.h"

namespace cfrp::calib {

// Bad input: the message says which sample and what would be valid.
class HandEyeError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct HandEyeSample {
  std::string id;                        // unique, e.g. the image file name
  geometry::Pose3 T_base_flange;         // as reported by the robot (see PoseConvention)
  std::vector<Eigen::Vector2d> corners;  // px, pattern point order; empty = pattern not found
};

enum class HandEyeMethod { kTsai, kPark, kHoraud, kAndreff, kDaniilidis };
const char* to_string(HandEyeMethod m);
HandEyeMethod parse_hand_eye_method(const std::string& name);  // "tsai" … ; throws

// How the sample poses are to be read: T_base_flange as given, or the inverse (T_flange_base),
// or detected from the residuals.
enum class PoseConvention { kAuto, kAsGiven, kInverted };

struct HandEyeChecks {
  double min_pair_rotation_deg = 5.0;     // a relative motion counts as a rotation above this
  double min_axis_angle_deg = 15.0;       // two rotation axes are "non-parallel" above this
  double duplicate_translation_m = 1e-6;  // two robot poses closer than this (and …)
  double duplicate_rotation_deg = 1e-4;   // … this are the same pose
  double stale_image_px = 2.0;            // same pose, corners moved more: the pose is stale
  double orthonormal_tol = 1e-4;  // |RᵀR − I|, |det R − 1| (within: re-orthonormalised;
                                  // 6-digit text files are off by ~1e-6)
  double max_closed_form_rms_px = 25.0;  // worse: wrong units or conventions
  int min_samples = 3;
};

enum class RobustLoss { kNone, kHuber, kCauchy };

struct RefineOptions {
  RobustLoss loss = RobustLoss::kHuber;
  double loss_scale_px = 1.0;
  bool refine_intrinsics = false;  // fx fy cx cy k1 k2 p1 p2 k3 as well
  // The pattern's scale s as well (points s · p about the pattern origin): a printed pattern is
  // rarely exactly the nominal size (printers scale by up to ~1 %), and the metric robot
  // translations observe it. The camera intrinsics are scale-free; the hand-eye is not.
  bool refine_pattern_scale = false;
  int max_iterations = 100;
};

struct HandEyeOptions {
  PatternSpec pattern;
  HandEyeMethod method = HandEyeMethod::kPark;  // closed form that seeds the refinement
  PoseConvention convention = PoseConvention::kAuto;
  bool fix_corner_order = true;  // chessboard: make 180° ordering flips consistent
  bool refine = true;
  HandEyeChecks checks;
  RefineOptions refinement;
};

struct SampleResidual {
  std::string id;
  double rms_px = 0, max_px = 0;
  bool flipped = false;       // corner order reversed to match the others
  bool outlier_view = false;  // see HandEyeResult::outlier_view_threshold_px (reported only)
};

// 1σ per axis: rotation (deg, about the axes of the pose's own frame), translation (mm).
struct PoseSigma {
  Eigen::Vector3d rotation_deg = Eigen::Vector3d::Zero();
  Eigen::Vector3d translation_mm = Eigen::Vector3d::Zero();
};

struct ClosedForm {
  std::string name;  // "tsai", "park" (ours), "opencv-tsai" … "opencv-daniilidis"
  geometry::Pose3 T_flange_camera = geometry::Pose3::Identity();
  double rms_px = 0;  // reprojection RMS with Y averaged over the samples
};

struct HandEyeResult {
  geometry::Pose3 T_flange_camera = geometry::Pose3::Identity();
  geometry::Pose3 T_base_pattern = geometry::Pose3::Identity();
  geometry::CameraIntrinsics intrinsics;            // refined if asked, else as given
  bool poses_inverted = false;                      // the sample poses were read as T_flange_base
  double rms_as_given_px = 0, rms_inverted_px = 0;  // closed-form residual of both readings
  std::vector<ClosedForm> closed_forms;
  double closed_form_rms_px = 0;  // of the seeding method
  // After refinement, over every corner of every sample. Two conventions are in use:
  //   rms_px                 sqrt(Σ‖e‖² / N), N corners — per corner, as OpenCV's
  //                          calibrateCamera reports it (the project's figure everywhere);
  //   rms_per_coordinate_px  sqrt(Σ‖e‖² / (2N − p)), p refined parameters — per image
  //                          coordinate with the degrees of freedom removed, as Ceres-based tools
  //                          (e.g. Caliban: sqrt(2·cost / (n_residuals − p))) report it;
  //                          ≈ rms_px / √2.
  double rms_px = 0;
  double rms_per_coordinate_px = 0;
  double pattern_scale = 1.0, sigma_pattern_scale = 0.0;  // RefineOptions::refine_pattern_scale
  int corners_used = 0;          // every corner of every sample enters rms_px
  int downweighted_corners = 0;  // of those, residual above the robust loss scale
  // Reported, never used to drop anything (rms_px stays over every corner):
  //   inliers: corners with ‖e‖ ≤ 3σ̂, σ̂ = median ‖e‖ / √(2 ln 2) (the median norm of a 2-D
  //            Gaussian error is σ√(2 ln 2)); rms_inliers_px is their RMS per corner;
  //   outlier views: view RMS > median + 3 · 1.4826 · MAD over the views' RMS values.
  double inlier_threshold_px = 0, rms_inliers_px = 0;
  int inlier_corners = 0;
  double outlier_view_threshold_px = 0;
  int outlier_views = 0;
  std::vector<SampleResidual> residuals;
  PoseSigma sigma_flange_camera, sigma_base_pattern;
  int iterations = 0;
  bool converged = false;
  int flipped_samples = 0;
  // The inputs as used: poses in the chosen reading (T_base_flange), pattern poses (PnP, after the
  // ordering repair) and the corners in pattern order.
  std::vector<geometry::Pose3> T_base_flange, T_camera_pattern;
  std::vector<std::vector<Eigen::Vector2d>> corners;
};

// Full calibration (steps 1–5 above). Throws HandEyeError on bad input.
HandEyeResult calibrate_hand_eye(const std::vector<HandEyeSample>& samples,
                                 const geometry::PinholeCamera& camera,
                                 const HandEyeOptions& options);

// Step 1 for poses alone (ids name the samples in messages). Throws HandEyeError.
void check_pose_samples(const std::vector<std::string>& ids,
                        const std::vector<geometry::Pose3>& T_base_flange,
                        const HandEyeChecks& checks);

// Closed forms on pose lists of equal length (all pairs i < j). Ours:
geometry::Pose3 hand_eye_tsai(const std::vector<geometry::Pose3>& T_base_flange,
                              const std::vector<geometry::Pose3>& T_camera_pattern);
geometry::Pose3 hand_eye_park(const std::vector<geometry::Pose3>& T_base_flange,
                              const std::vector<geometry::Pose3>& T_camera_pattern);
// OpenCV's cv::calibrateHandEye with the given method.
geometry::Pose3 hand_eye_opencv(const std::vector<geometry::Pose3>& T_base_flange,
                                const std::vector<geometry::Pose3>& T_camera_pattern,
                                HandEyeMethod method);

// OpenCV's robot-world/hand-eye solver (cv::calibrateRobotWorldHandEye, Shah's method) on the
// same pose pairs: returns {T_flange_camera, T_base_pattern}.
std::pair<geometry::Pose3, geometry::Pose3> robot_world_hand_eye_opencv(
    const std::vector<geometry::Pose3>& T_base_flange,
    const std::vector<geometry::Pose3>& T_camera_pattern);

// Rotation of X from pure flange translations (R_A = I ⇒ t_A = R_X t_B): Kabsch on the
// translation pairs. Needs ≥ 2 non-parallel translations; throws HandEyeError otherwise.
Eigen::Matrix3d hand_eye_rotation_from_translations(
    const std::vector<geometry::Pose3>& T_base_flange,
    const std::vector<geometry::Pose3>& T_camera_pattern);
// Translation of X given its rotation (least squares over all pairs; minimum-norm along
// directions the motions do not constrain).
Eigen::Vector3d hand_eye_translation(const std::vector<geometry::Pose3>& T_base_flange,
                                     const std::vector<geometry::Pose3>& T_camera_pattern,
                                     const Eigen::Matrix3d& R_flange_camera);

// Y = T_base_flange_i X T_camera_pattern_i averaged over the samples (chordal rotation mean).
geometry::Pose3 average_base_pattern(const std::vector<geometry::Pose3>& T_base_flange,
                                     const std::vector<geometry::Pose3>& T_camera_pattern,
                                     const geometry::Pose3& T_flange_camera);

// Step 5 on its own: observations of the pattern points `pattern_points` (pattern frame) in
// each sample; starts from X0, Y0.
struct RefineInput {
  std::vector<geometry::Pose3> T_base_flange;
  std::vector<std::vector<Eigen::Vector2d>> corners;
  std::vector<Eigen::Vector3d> pattern_points;
};
struct RefineResult {
  geometry::Pose3 T_flange_camera, T_base_pattern;
  geometry::CameraIntrinsics intrinsics;
  double rms_px = 0;                 // over every corner of every sample (none is left out)
  double rms_per_coordinate_px = 0;  // see HandEyeResult
  std::vector<double> sample_rms_px, sample_max_px;
  PoseSigma sigma_flange_camera, sigma_base_pattern;
  double pattern_scale = 1.0, sigma_pattern_scale = 0.0;  // 1 when not refined
  int downweighted_corners = 0;  // residual above the loss scale (robust loss only)
  double inlier_threshold_px = 0, rms_inliers_px = 0;  // see HandEyeResult
  int inlier_corners = 0;
  double outlier_view_threshold_px = 0;
  std::vector<bool> outlier_view;  // per sample
  int iterations = 0;
  bool converged = false;
};
RefineResult refine_hand_eye(const RefineInput& input, const geometry::CameraIntrinsics& K,
                             const geometry::Pose3& X0, const geometry::Pose3& Y0,
                             const RefineOptions& options);

// Pattern pose in one image (PnP, iterative LM from the homography start). nullopt if it fails.
std::optional<geometry::Pose3> pattern_pose(const std::vector<Eigen::Vector2d>& corners,
                                            const std::vector<Eigen::Vector3d>& pattern_points,
                                            const geometry::CameraIntrinsics& K);

}  // namespace cfrp::calib
