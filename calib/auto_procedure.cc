#include "calib/auto_procedure.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <stdexcept>

namespace cfrp::calib {
namespace {

using Eigen::Vector3d;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

Vector3d axis_of(int direction) {
  Vector3d a = Vector3d::Zero();
  a[direction / 2] = direction % 2 == 0 ? 1.0 : -1.0;
  return a;
}

const char* kDirectionNames[] = {"+x", "-x", "+y", "-y", "+z", "-z"};

}  // namespace

DriverPatternCamera::DriverPatternCamera(drivers::Camera& camera, const PatternSpec& pattern,
                                         bool software_trigger, geometry::Duration timeout,
                                         int attempts)
    : camera_(camera),
      pattern_(pattern),
      trigger_(software_trigger),
      timeout_(timeout),
      attempts_(std::max(1, attempts)) {}

std::optional<std::vector<Eigen::Vector2d>> DriverPatternCamera::capture() {
  std::optional<drivers::Frame> f;
  int unanswered = 0;  // triggers whose frame did not come within the timeout
  for (int attempt = 0; attempt < attempts_ && !f; ++attempt) {
    if (attempt > 0) ++retries_;
    while (camera_.next_frame(geometry::Duration::zero())) {
    }  // frames exposed while the robot moved
    if (trigger_) camera_.software_trigger();
    f = camera_.next_frame(timeout_);
    if (!f) ++unanswered;
    if (f && f->pixels.empty()) f.reset();
  }
  // A trigger that timed out may still be answered late (a loaded host): then one frame more is
  // on its way, and it would be taken as the next station's image although it shows this one
  // (seen under load: a 36 px sample 20 mm off). Wait for it here, while the robot is still at
  // this station; a frame that is really lost costs one timeout.
  if (f && trigger_) {
    for (int k = 0; k < unanswered; ++k) {
      if (!camera_.next_frame(timeout_)) break;
    }
  }
  if (!f) {
    throw std::runtime_error("camera: no complete frame in " + std::to_string(attempts_) +
                             " attempts of " +
                             std::to_string(std::chrono::duration<double>(timeout_).count()) +
                             " s (check the camera link, trigger mode and packet size)");
  }
  cv::Mat gray;
  if (f->format == drivers::PixelFormat::kMono8) {
    gray = cv::Mat(f->height, f->width, CV_8UC1, f->pixels.data()).clone();
  } else {
    cv::Mat m16(f->height, f->width, CV_16UC1, f->pixels.data());
    double mx = 0;
    cv::minMaxLoc(m16, nullptr, &mx);
    m16.convertTo(gray, CV_8UC1, mx > 0 ? 255.0 / mx : 1.0);
  }
  return detect_pattern(gray, pattern_);
}

const char* to_string(AutoPhase p) {
  switch (p) {
    case AutoPhase::kPhase1Translate:
      return "phase 1 (translations)";
    case AutoPhase::kPhase1Roll:
      return "phase 1 (rotations about the flange axis)";
    case AutoPhase::kPhase1Solve:
      return "phase 1 solve";
    case AutoPhase::kPhase2:
      return "phase 2 (planes parallel to the pattern)";
    case AutoPhase::kPhase2Solve:
      return "phase 2 solve";
    case AutoPhase::kDone:
      return "done";
  }
  return "?";
}

std::vector<std::string> AutoCalibrationConfig::validate() const {
  std::vector<std::string> e = hand_eye.pattern.validate();
  if (!(phase1_step_m > 0 && phase1_step_m < 0.5))
    e.push_back("phase1_step_m must be in (0, 0.5) m");
  if (phase1_max_steps < 1) e.push_back("phase1_max_steps must be ≥ 1");
  if (plane_distances_m.empty()) e.push_back("plane_distances_m: give at least one plane");
  for (double d : plane_distances_m)
    if (!(d > 0.05 && d < 5))
      e.push_back("plane distance " + std::to_string(d) + " m outside (0.05, 5) m");
  if (!(phase2_tilt_deg >= 0 && phase2_tilt_deg < 60))
    e.push_back("phase2_tilt_deg must be in [0, 60)");
  if (phase2_grid < 0 || phase2_grid > 10) e.push_back("phase2_grid must be in 0…10");
  if (!(phase2_step_m > 0)) e.push_back("phase2_step_m must be > 0");
  if (!(max_view_rms_px > 0)) e.push_back("max_view_rms_px must be > 0");
  if (intrinsics.width <= 0 || intrinsics.fx <= 0) e.push_back("intrinsics missing");
  if (envelope.isEmpty()) e.push_back("work envelope is empty");
  return e;
}

AutoCalibration::AutoCalibration(const AutoCalibrationConfig& config, drivers::RobotMotion& robot,
                                 PatternCamera& camera)
    : config_(config), robot_(robot), camera_(camera) {
  if (auto e = config.validate(); !e.empty()) {
    std::string m = "auto calibration: invalid config:";
    for (const auto& s : e) m += "\n  " + s;
    throw std::invalid_argument(m);
  }
  geometry::PinholeCamera check(config.intrinsics);  // throws on bad intrinsics
  (void)check;
}

bool AutoCalibration::visit(const Pose3& target, const std::string& id) {
  if (!config_.envelope.contains(target.translation())) {
    ++state_.outside_envelope;
    return false;
  }
  const drivers::MoveResult m = robot_.move_to(target, config_.move_timeout);
  ++state_.stations;
  if (!m.arrived) {
    ++state_.move_failures;
    return false;
  }
  auto corners = camera_.capture();
  if (!corners) {
    ++state_.not_seen;
    return false;
  }
  // The detection must fit a view of the planar pattern (its own PnP reprojection RMS).
  const auto pts = config_.hand_eye.pattern.points();
  const geometry::PinholeCamera cam(config_.intrinsics);
  double sum = 0;
  bool fits = corners->size() == pts.size();
  if (fits) {
    const auto T = pattern_pose(*corners, pts, config_.intrinsics);
    fits = T.has_value();
    for (std::size_t i = 0; fits && i < pts.size(); ++i) {
      const auto uv = cam.project(*T * pts[i]);
      fits = uv.has_value();
      if (fits) sum += (*uv - (*corners)[i]).squaredNorm();
    }
  }
  if (!fits || std::sqrt(sum / static_cast<double>(pts.size())) > config_.max_view_rms_px) {
    ++state_.not_seen;
    ++state_.bad_detections;
    return false;
  }
  state_.samples.push_back({id, m.T_base_flange, std::move(*corners)});
  return true;
}

void AutoCalibration::solve_phase1() {
  const auto pts = config_.hand_eye.pattern.points();
  const auto& K = config_.intrinsics;
  std::vector<Pose3> Tbf_t, Tcp_t, Tbf, Tcp;
  const Pose3& S = state_.T_base_flange_start;
  for (std::size_t i = 0; i < state_.phase1_samples; ++i) {
    const auto& s = state_.samples[i];
    auto p = pattern_pose(s.corners, pts, K);
    if (!p) continue;
    Tbf.push_back(s.T_base_flange);
    Tcp.push_back(*p);
    if (geometry::rotation_angle_between(s.T_base_flange, S) < 0.5 * kDeg) {
      Tbf_t.push_back(s.T_base_flange);
      Tcp_t.push_back(*p);
    }
  }
  if (Tbf_t.size() < 3) {
    throw HandEyeError("auto calibration, phase 1: the pattern stayed in view for only " +
                       std::to_string(Tbf_t.size()) +
                       " translated stations; start closer to the pattern's centre or use a "
                       "smaller phase1_step_m");
  }
  const Eigen::Matrix3d R = hand_eye_rotation_from_translations(Tbf_t, Tcp_t);
  Pose3 X = Pose3::Identity();
  X.linear() = R;
  X.translation() =
      Tbf.size() > Tbf_t.size() ? hand_eye_translation(Tbf, Tcp, R) : Vector3d::Zero();
  state_.phase1_T_flange_camera = X;
  state_.phase1_T_base_pattern = Tbf.back() * X * Tcp.back();
}

void AutoCalibration::plan_phase2() {
  const Pose3 X = state_.phase1_T_flange_camera, Y = state_.phase1_T_base_pattern;
  const geometry::PinholeCamera cam(config_.intrinsics);
  const auto pts = config_.hand_eye.pattern.points();
  Vector3d c = Vector3d::Zero();
  for (const auto& p : pts) c += p;
  c /= static_cast<double>(pts.size());
  // Orientations in the pattern frame: camera Z along pattern +Z (looking at the board).
  std::vector<Eigen::Matrix3d> orient;
  for (double r : config_.phase2_roll_deg)
    orient.push_back(Eigen::AngleAxisd(r * kDeg, Vector3d::UnitZ()).toRotationMatrix());
  if (config_.phase2_tilt_deg > 0) {
    for (int k = 0; k < 4; ++k) {
      const double az = k * geometry::kPi / 2;
      const Vector3d axis(std::cos(az), std::sin(az), 0);
      orient.push_back(Eigen::AngleAxisd(config_.phase2_tilt_deg * kDeg, axis).toRotationMatrix());
    }
  }
  const double m = config_.visibility_margin_px;
  state_.plan.clear();
  for (double d : config_.plane_distances_m) {
    for (const auto& R : orient) {
      const Vector3d z = R.col(2);
      for (int i = -config_.phase2_grid; i <= config_.phase2_grid; ++i) {
        for (int j = -config_.phase2_grid; j <= config_.phase2_grid; ++j) {
          const Vector3d q = c + config_.phase2_step_m * Vector3d(i, j, 0);
          const Vector3d p = q - (d / z.z()) * z;  // on the plane Z = −d, axis through q
          Pose3 T_pattern_camera = Pose3::Identity();
          T_pattern_camera.linear() = R;
          T_pattern_camera.translation() = p;
          const Pose3 T_camera_pattern = T_pattern_camera.inverse();
          bool visible = true;
          for (const auto& pt : pts) {
            auto uv = cam.project(T_camera_pattern * pt);
            if (!uv || uv->x() < m || uv->y() < m || uv->x() > cam.width() - 1 - m ||
                uv->y() > cam.height() - 1 - m) {
              visible = false;
              break;
            }
          }
          if (visible) state_.plan.push_back(Y * T_pattern_camera * X.inverse());
        }
      }
    }
  }
}

void AutoCalibration::step() {
  auto& s = state_;
  switch (s.phase) {
    case AutoPhase::kPhase1Translate: {
      if (!s.started) {
        auto pose = robot_.current_pose(config_.move_timeout);
        if (!pose) throw std::runtime_error("auto calibration: the robot does not report its pose");
        s.T_base_flange_start = *pose;
        s.started = true;
        if (!visit(*pose, "p1-start")) {
          throw HandEyeError(
              "auto calibration: the pattern is not (completely) visible from the "
              "start pose; jog the robot so the whole pattern is in view");
        }
        return;
      }
      Pose3 target = s.T_base_flange_start;
      target.translation() += (s.step + 1) * config_.phase1_step_m * axis_of(s.direction);
      const bool seen = visit(target, std::string("p1-") + kDirectionNames[s.direction] + "-" +
                                          std::to_string(s.step + 1));
      if (seen && s.step + 1 < config_.phase1_max_steps) {
        ++s.step;
      } else {
        s.step = 0;
        if (++s.direction == 6) {
          s.phase = AutoPhase::kPhase1Roll;
          s.next = 0;
        }
      }
      return;
    }
    case AutoPhase::kPhase1Roll: {
      if (s.next < config_.phase1_roll_deg.size()) {
        const double r = config_.phase1_roll_deg[s.next];
        Pose3 target = s.T_base_flange_start;
        target.linear() =
            target.linear() * Eigen::AngleAxisd(r * kDeg, Vector3d::UnitZ()).toRotationMatrix();
        visit(target, "p1-roll" + std::to_string(static_cast<int>(std::lround(r))));
        ++s.next;
      } else {
        s.phase = AutoPhase::kPhase1Solve;
      }
      return;
    }
    case AutoPhase::kPhase1Solve:
      s.phase1_samples = s.samples.size();
      solve_phase1();
      plan_phase2();
      if (s.plan.empty()) {
        throw HandEyeError(
            "auto calibration: no phase-2 station keeps the pattern in view "
            "(plane distances too small or large for this camera and pattern?)");
      }
      s.phase = AutoPhase::kPhase2;
      s.next = 0;
      return;
    case AutoPhase::kPhase2:
      if (s.next < s.plan.size()) {
        visit(s.plan[s.next], "p2-" + std::to_string(s.next));
        ++s.next;
      } else {
        s.phase = AutoPhase::kPhase2Solve;
      }
      return;
    case AutoPhase::kPhase2Solve: {
      AutoResult r;
      r.phase1_T_flange_camera = s.phase1_T_flange_camera;
      r.phase1_T_base_pattern = s.phase1_T_base_pattern;
      r.refined = calibrate_hand_eye(s.samples, geometry::PinholeCamera(config_.intrinsics),
                                     config_.hand_eye);
      const auto& T = r.refined.T_base_flange;
      const auto& C = r.refined.T_camera_pattern;
      switch (config_.hand_eye.method) {
        case HandEyeMethod::kTsai:
          r.closed_T_flange_camera = hand_eye_tsai(T, C);
          break;
        case HandEyeMethod::kPark:
          r.closed_T_flange_camera = hand_eye_park(T, C);
          break;
        default:
          r.closed_T_flange_camera = hand_eye_opencv(T, C, config_.hand_eye.method);
      }
      r.closed_T_base_pattern = average_base_pattern(T, C, r.closed_T_flange_camera);
      r.stations = s.stations;
      r.samples = static_cast<int>(s.samples.size());
      r.phase1_samples = static_cast<int>(s.phase1_samples);
      r.not_seen = s.not_seen;
      r.bad_detections = s.bad_detections;
      r.move_failures = s.move_failures;
      result_ = r;
      s.phase = AutoPhase::kDone;
      return;
    }
    case AutoPhase::kDone:
      return;
  }
}

AutoResult AutoCalibration::run(const std::function<void(const AutoState&)>& progress) {
  while (!done()) {
    step();
    if (progress) progress(state_);
  }
  return result();
}

AutoResult AutoCalibration::result() const {
  if (!result_) throw std::logic_error("auto calibration: result() before done()");
  return *result_;
}

}  // namespace cfrp::calib
