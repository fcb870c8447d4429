#include "calib/part_frame.h"

#include <Eigen/Dense>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace cfrp::calib {

PartFrameFit part_frame_from_points(const std::vector<Eigen::Vector3d>& pb,
                                    const std::vector<Eigen::Vector3d>& pp, double tol) {
  if (pb.size() != pp.size()) {
    throw std::invalid_argument("part frame: " + std::to_string(pb.size()) +
                                " touched points but " + std::to_string(pp.size()) + " CAD points");
  }
  if (pb.size() < 3)
    throw std::invalid_argument("part frame: need at least 3 points (origin, +X, XY plane)");
  for (std::size_t i = 0; i < pb.size(); ++i) {
    if (!pb[i].allFinite() || !pp[i].allFinite())
      throw std::invalid_argument("part frame: point " + std::to_string(i + 1) + " is not finite");
  }
  // Collinearity (of the CAD points and of the touched ones).
  auto spread = [](const std::vector<Eigen::Vector3d>& p) {
    double best = 0;
    for (std::size_t i = 1; i < p.size(); ++i)
      for (std::size_t j = i + 1; j < p.size(); ++j) {
        const Eigen::Vector3d a = p[i] - p[0], b = p[j] - p[0];
        if (a.norm() > 0 && b.norm() > 0)
          best = std::max(best, a.normalized().cross(b.normalized()).norm());
      }
    return best;
  };
  if (spread(pp) < std::sin(geometry::deg_to_rad(5)) ||
      spread(pb) < std::sin(geometry::deg_to_rad(5))) {
    throw std::invalid_argument(
        "part frame: the points are (nearly) collinear; the third point must "
        "lie clearly off the line of the first two (≥ 5°)");
  }
  std::ostringstream bad;
  bad.precision(4);
  for (std::size_t i = 0; i < pb.size(); ++i)
    for (std::size_t j = i + 1; j < pb.size(); ++j) {
      const double db = (pb[i] - pb[j]).norm(), dp = (pp[i] - pp[j]).norm();
      if (std::abs(db - dp) > tol) {
        bad << "\n  points " << i + 1 << "–" << j + 1 << ": touched " << db * 1e3
            << " mm apart, CAD " << dp * 1e3 << " mm";
      }
    }
  if (!bad.str().empty()) {
    throw std::invalid_argument(
        "part frame: the touched points do not match the CAD points (tolerance " +
        std::to_string(tol * 1e3) + " mm; wrong point order, unit or tool?):" + bad.str());
  }
  Eigen::Vector3d cb = Eigen::Vector3d::Zero(), cp = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < pb.size(); ++i) {
    cb += pb[i];
    cp += pp[i];
  }
  cb /= static_cast<double>(pb.size());
  cp /= static_cast<double>(pp.size());
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < pb.size(); ++i) H += (pp[i] - cp) * (pb[i] - cb).transpose();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1 : 1;
  const Eigen::Matrix3d R = svd.matrixV() * D * svd.matrixU().transpose();
  PartFrameFit f;
  f.T_base_part.linear() = R;
  f.T_base_part.translation() = cb - R * cp;
  double s = 0;
  for (std::size_t i = 0; i < pb.size(); ++i) {
    const double e = (f.T_base_part * pp[i] - pb[i]).norm();
    s += e * e;
    f.max_m = std::max(f.max_m, e);
  }
  f.rms_m = std::sqrt(s / static_cast<double>(pb.size()));
  return f;
}

geometry::Pose3 part_frame_from_pattern(const geometry::Pose3& T_base_pattern,
                                        const geometry::Pose3& T_pattern_part) {
  return T_base_pattern * T_pattern_part;
}

}  // namespace cfrp::calib
