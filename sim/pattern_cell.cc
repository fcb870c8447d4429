#include "sim/pattern_cell.h"

#include <cmath>
#include <stdexcept>

namespace cfrp::sim {

using Eigen::Vector3d;
using geometry::Pose3;

SimulatedRobot::SimulatedRobot(const Pose3& initial, double noise_m, double noise_deg,
                               std::uint64_t seed)
    : true_(initial), noise_m_(noise_m), noise_deg_(noise_deg), rng_(seed) {}

Pose3 SimulatedRobot::reported(const Pose3& T) {
  std::normal_distribution<double> g(0.0, 1.0);
  Pose3 r = T;
  r.translation() += noise_m_ * Vector3d(g(rng_), g(rng_), g(rng_));
  const Vector3d w = geometry::deg_to_rad(noise_deg_) * Vector3d(g(rng_), g(rng_), g(rng_));
  if (w.norm() > 0)
    r.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix() * T.linear();
  return r;
}

drivers::MoveResult SimulatedRobot::move_to(const Pose3& target, geometry::Duration) {
  ++stats_.moves;
  drivers::MoveResult m;
  if (!geometry::is_valid_pose(target, 1e-6)) {
    ++stats_.errors;
    m.error = "invalid target";
    return m;
  }
  true_ = target;
  m.arrived = true;
  m.T_base_flange = reported(true_);
  ++stats_.arrivals;
  return m;
}

std::optional<Pose3> SimulatedRobot::current_pose(geometry::Duration) { return reported(true_); }

PatternCell::PatternCell(const PatternCellConfig& config)
    : config_(config), camera_(config.camera), renderer_(camera_), rng_(config.seed) {}

Pose3 PatternCell::T_camera_pattern(const Pose3& T_base_flange_true) const {
  return (T_base_flange_true * config_.T_flange_camera).inverse() * config_.T_base_pattern;
}

cv::Mat PatternCell::image(const Pose3& T_base_flange_true) {
  return renderer_.render(T_camera_pattern(T_base_flange_true), config_.target, config_.render,
                          config_.seed * 1000003ULL + frames_++);
}

std::optional<std::vector<Eigen::Vector2d>> PatternCell::corners(const Pose3& T_base_flange_true) {
  const auto uv = renderer_.project_points(T_camera_pattern(T_base_flange_true), config_.target);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<Eigen::Vector2d> out;
  const double m = config_.margin_px;
  for (const auto& p : uv) {
    if (!p || p->x() < m || p->y() < m || p->x() > camera_.width() - 1 - m ||
        p->y() > camera_.height() - 1 - m)
      return std::nullopt;
    out.push_back(*p + config_.corner_noise_px * Eigen::Vector2d(g(rng_), g(rng_)));
  }
  return out;
}

Pose3 pattern_placement(const std::string& placement, const Vector3d& centre,
                        const PatternTarget& target) {
  // Pattern +Z points away from the viewer (into the board).
  Eigen::Matrix3d R;
  if (placement == "horizontal") {
    R = Eigen::AngleAxisd(geometry::kPi, Vector3d::UnitX()).toRotationMatrix();  // +Z down
  } else if (placement == "vertical") {
    // +Z along base +X (a wall ahead), pattern +X along base −Y, +Y down.
    R.col(0) = Vector3d(0, -1, 0);
    R.col(1) = Vector3d(0, 0, -1);
    R.col(2) = Vector3d(1, 0, 0);
  } else if (placement == "inclined") {
    const double a = geometry::kPi / 4;
    R.col(0) = Vector3d(0, -1, 0);
    R.col(2) = Vector3d(std::sin(a), 0, -std::cos(a));
    R.col(1) = R.col(2).cross(R.col(0));
  } else {
    throw std::invalid_argument("unknown pattern placement '" + placement +
                                "' (valid: vertical, horizontal, inclined)");
  }
  const auto pts = target.points();
  Vector3d c = Vector3d::Zero();
  for (const auto& p : pts) c += p;
  c /= static_cast<double>(pts.size());
  Pose3 T = Pose3::Identity();
  T.linear() = R;
  T.translation() = centre - R * c;
  return T;
}

Pose3 random_start_pose(const PatternCellConfig& cell, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1, 1);
  const geometry::PinholeCamera cam(cell.camera);
  const PatternRenderer probe(cam);
  const auto pts = cell.target.points();
  Vector3d c = Vector3d::Zero();
  for (const auto& p : pts) c += p;
  c /= static_cast<double>(pts.size());
  for (int attempt = 0; attempt < 1000; ++attempt) {
    const double dist = 0.45 + 0.05 * u(rng);
    const Vector3d view = Vector3d(0.17 * u(rng), 0.17 * u(rng), 1).normalized();  // ≤ ~10°
    const Vector3d target = c + Vector3d(0.01 * u(rng), 0.01 * u(rng), 0);
    const Vector3d eye = target - dist * view;
    const double roll = geometry::deg_to_rad(25) * u(rng);
    const Pose3 T_pattern_camera =
        geometry::look_at(eye, target, Vector3d(std::cos(roll), std::sin(roll), 0));
    bool ok = true;
    for (const auto& p : pts) {
      auto uv = cam.project(T_pattern_camera.inverse() * p);
      if (!uv || uv->x() < 20 || uv->y() < 20 || uv->x() > cam.width() - 21 ||
          uv->y() > cam.height() - 21) {
        ok = false;
        break;
      }
    }
    if (ok) return cell.T_base_pattern * T_pattern_camera * cell.T_flange_camera.inverse();
  }
  throw std::runtime_error("random_start_pose: no start keeps the pattern in view");
}

}  // namespace cfrp::sim
