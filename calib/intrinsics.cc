#include "calib/intrinsics.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <stdexcept>

namespace cfrp::calib {

std::vector<std::string> IntrinsicsOptions::validate() const {
  std::vector<std::string> e = pattern.validate();
  if (width <= 0 || height <= 0) e.push_back("image size must be positive");
  if (!(max_view_rms_px > 0)) e.push_back("max_view_rms_px must be > 0");
  if (!(outlier_factor >= 1)) e.push_back("outlier_factor must be ≥ 1");
  if (min_views < 3) e.push_back("min_views must be ≥ 3");
  return e;
}

namespace {

struct Fit {
  cv::Mat K, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  double rms = 0;
};

}  // namespace

IntrinsicsResult calibrate_intrinsics(const std::vector<IntrinsicsView>& views,
                                      const IntrinsicsOptions& o) {
  if (auto e = o.validate(); !e.empty()) {
    std::string m = "intrinsics: invalid options:";
    for (const auto& s : e) m += "\n  " + s;
    throw std::invalid_argument(m);
  }
  const auto pts = o.pattern.points();
  std::vector<cv::Point3f> obj;
  for (const auto& p : pts) obj.emplace_back(float(p.x()), float(p.y()), float(p.z()));
  IntrinsicsResult res;
  std::vector<std::size_t> active;
  for (std::size_t i = 0; i < views.size(); ++i) {
    IntrinsicsViewResult v;
    v.id = views[i].id;
    v.found = views[i].corners.size() == pts.size();
    if (!v.found) v.note = views[i].corners.empty() ? "pattern not found" : "wrong point count";
    if (v.found) active.push_back(i);
    res.views.push_back(v);
  }
  int flags = 0;
  if (o.fix_k3) flags |= cv::CALIB_FIX_K3;
  if (o.fix_tangential) flags |= cv::CALIB_ZERO_TANGENT_DIST;
  const cv::Size size(o.width, o.height);
  Fit fit;
  auto view_rms = [&](std::size_t i, const cv::Mat& r, const cv::Mat& t) {
    std::vector<cv::Point2f> proj;
    cv::projectPoints(obj, r, t, fit.K, fit.dist, proj);
    double s = 0;
    for (std::size_t k = 0; k < proj.size(); ++k) {
      const double dx = proj[k].x - views[i].corners[k].x(),
                   dy = proj[k].y - views[i].corners[k].y();
      s += dx * dx + dy * dy;
    }
    return std::sqrt(s / static_cast<double>(proj.size()));
  };
  for (int round = 0;; ++round) {
    if (static_cast<int>(active.size()) < o.min_views) {
      throw std::runtime_error(
          "intrinsics: only " + std::to_string(active.size()) + " usable views (need ≥ " +
          std::to_string(o.min_views) +
          "); take more views of the whole pattern, tilted and in the corners");
    }
    std::vector<std::vector<cv::Point3f>> objs(active.size(), obj);
    std::vector<std::vector<cv::Point2f>> imgs;
    for (auto i : active) {
      std::vector<cv::Point2f> v;
      for (const auto& c : views[i].corners) v.emplace_back(float(c.x()), float(c.y()));
      imgs.push_back(v);
    }
    fit.rms = cv::calibrateCamera(
        objs, imgs, size, fit.K, fit.dist, fit.rvecs, fit.tvecs, flags,
        cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 100, 1e-12));
    std::vector<double> rms(active.size());
    for (std::size_t a = 0; a < active.size(); ++a)
      rms[a] = view_rms(active[a], fit.rvecs[a], fit.tvecs[a]);
    std::vector<double> sorted = rms;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double limit = std::max(o.max_view_rms_px, o.outlier_factor * sorted[sorted.size() / 2]);
    std::vector<std::size_t> keep;
    for (std::size_t a = 0; a < active.size(); ++a) {
      if (rms[a] <= limit) {
        keep.push_back(active[a]);
      } else {
        res.views[active[a]].note = "rejected: view RMS " + std::to_string(rms[a]) + " px > " +
                                    std::to_string(limit) + " px";
      }
    }
    if (keep.size() == active.size() || round >= o.max_rejection_rounds) {
      for (std::size_t a = 0; a < active.size(); ++a) {
        auto& v = res.views[active[a]];
        v.used = true;
        v.note.clear();
        v.rms_px = rms[a];
        cv::Mat R;
        cv::Rodrigues(fit.rvecs[a], R);
        Eigen::Matrix3d Re;
        Eigen::Vector3d te;
        cv::cv2eigen(R, Re);
        cv::cv2eigen(fit.tvecs[a], te);
        v.T_camera_pattern.linear() = Re;
        v.T_camera_pattern.translation() = te;
      }
      break;
    }
    active = keep;
  }
  auto& K = res.intrinsics;
  K.width = o.width;
  K.height = o.height;
  K.fx = fit.K.at<double>(0, 0);
  K.fy = fit.K.at<double>(1, 1);
  K.cx = fit.K.at<double>(0, 2);
  K.cy = fit.K.at<double>(1, 2);
  const auto d = [&](int i) {
    return i < static_cast<int>(fit.dist.total()) ? fit.dist.at<double>(i) : 0.0;
  };
  K.distortion = {d(0), d(1), d(2), d(3), d(4)};
  res.rms_px = fit.rms;
  res.used_views = static_cast<int>(active.size());
  // For every detected but unused view, its error under the final model (PnP) is informative.
  for (std::size_t i = 0; i < views.size(); ++i) {
    auto& v = res.views[i];
    if (!v.found || v.used) continue;
    std::vector<cv::Point2f> img;
    for (const auto& c : views[i].corners) img.emplace_back(float(c.x()), float(c.y()));
    cv::Mat r, t;
    if (cv::solvePnP(obj, img, fit.K, fit.dist, r, t)) v.rms_px = view_rms(i, r, t);
  }
  return res;
}

}  // namespace cfrp::calib
