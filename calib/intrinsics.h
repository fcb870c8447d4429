// Camera intrinsics from views of a calibration pattern (chessboard or asymmetric circle grid):
// OpenCV's calibrateCamera (Zhang's method + LM) on the detected points, the OpenCV "plumb bob"
// model of geometry/camera.h, with per-view reprojection errors and rejection of bad views
// (views whose RMS exceeds max(max_view_rms_px, outlier_factor × median) are dropped and the
// fit repeated, up to max_rejection_rounds times).
//
// Units: pixels; pattern geometry in metres (calib/pattern.h). Thread-compatible free functions.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <string>
#include <vector>

#include "calib/pattern.h"
#include "geometry/camera.h"
#include "geometry/pose.h"

namespace cfrp::calib {

struct IntrinsicsView {
  std::string id;                        // e.g. image file name
  std::vector<Eigen::Vector2d> corners;  // detected points (pattern order); empty = not found
};

struct IntrinsicsOptions {
  PatternSpec pattern;
  int width = 0, height = 0;     // image size, px
  bool fix_k3 = true;            // k3 = 0 (enough for most lenses; free it for wide angles)
  bool fix_tangential = false;   // p1 = p2 = 0
  double max_view_rms_px = 1.0;  // a view above this (and above the factor) is rejected
  double outlier_factor = 3.0;   // × median view RMS
  int max_rejection_rounds = 3;
  int min_views = 4;

  std::vector<std::string> validate() const;
};

struct IntrinsicsViewResult {
  std::string id;
  bool found = false;  // pattern detected
  bool used = false;   // in the final fit
  double rms_px = 0;   // reprojection RMS of this view with the final intrinsics
  geometry::Pose3 T_camera_pattern = geometry::Pose3::Identity();
  std::string note;  // why not used
};

struct IntrinsicsResult {
  geometry::CameraIntrinsics intrinsics;
  double rms_px = 0;  // over the used views
  int used_views = 0;
  std::vector<IntrinsicsViewResult> views;
};

// Throws std::invalid_argument (bad options) or std::runtime_error (too few usable views,
// failed fit), with the reason.
IntrinsicsResult calibrate_intrinsics(const std::vector<IntrinsicsView>& views,
                                      const IntrinsicsOptions& options);

}  // namespace cfrp::calib
