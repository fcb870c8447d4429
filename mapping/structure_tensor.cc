#include "mapping/structure_tensor.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "geometry/validation.h"
#include "mapping/fibre_estimator.h"

namespace cfrp::mapping {

std::vector<std::string> StructureTensorConfig::validate() const {
  std::vector<std::string> e;
  if (!(window_sigma_px >= 0.5 && window_sigma_px <= 20)) e.push_back("window_sigma_px must be in [0.5, 20]");
  if (!(min_coherence >= 0 && min_coherence < 1)) e.push_back("min_coherence must be in [0, 1)");
  if (!(min_mean_dn >= 0)) e.push_back("min_mean_dn must be >= 0");
  return e;
}

void estimate_fibres_structure_tensor(const RegisteredSet& set,
                                      const geometry::PinholeCamera& pinhole,
                                      const StructureTensorConfig& cfg,
                                      const SurfaceFilterConfig& filter, FibreMeasurements& out) {
  geometry::throw_if_invalid(cfg.validate(), "structure tensor config");
  const int w = set.width, h = set.height, n = set.n;
  if (pinhole.width() != w || pinhole.height() != h) {
    throw std::invalid_argument("structure tensor: camera size differs from the set's grid");
  }
  if (n < 1) throw std::invalid_argument("structure tensor: empty set");
  const std::size_t np = static_cast<std::size_t>(w) * h;
  out.begin(w, h, set.num_valid);

  // The reference image (invalid pixels: the mean of the valid ones, and masked out below).
  const int ref = n / 2;
  cv::Mat img(h, w, CV_32F), mask(h, w, CV_32F);
  double sum = 0;
  std::size_t cnt = 0;
  for (std::size_t p = 0; p < np; ++p) {
    if (set.valid[p]) sum += set.value(p, ref), ++cnt;
  }
  const float fill = cnt ? static_cast<float>(sum / static_cast<double>(cnt)) : 0.0f;
  for (int v = 0; v < h; ++v) {
    auto* ip = img.ptr<float>(v);
    auto* mp = mask.ptr<float>(v);
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      ip[u] = set.valid[p] ? set.value(p, ref) : fill;
      mp[u] = set.valid[p] ? 1.0f : 0.0f;
    }
  }
  cv::Mat gx, gy;
  cv::Sobel(img, gx, CV_32F, 1, 0, 3);
  cv::Sobel(img, gy, CV_32F, 0, 1, 3);
  cv::Mat jxx = gx.mul(gx), jyy = gy.mul(gy), jxy = gx.mul(gy);
  const int ks = 2 * static_cast<int>(std::ceil(3 * cfg.window_sigma_px)) + 1;
  const cv::Size ksize(ks, ks);
  cv::GaussianBlur(jxx, jxx, ksize, cfg.window_sigma_px, cfg.window_sigma_px, cv::BORDER_REPLICATE);
  cv::GaussianBlur(jyy, jyy, ksize, cfg.window_sigma_px, cfg.window_sigma_px, cv::BORDER_REPLICATE);
  cv::GaussianBlur(jxy, jxy, ksize, cfg.window_sigma_px, cfg.window_sigma_px, cv::BORDER_REPLICATE);
  // Fraction of valid pixels in the window (gradient support + Gaussian): must be all.
  cv::Mat support;
  cv::erode(mask, support, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(3, 3)));
  cv::GaussianBlur(support, support, ksize, cfg.window_sigma_px, cfg.window_sigma_px,
                   cv::BORDER_CONSTANT);

  const geometry::Pose3& T = set.T_part_camera[ref];
  const Eigen::Matrix3d R_camera_part = T.linear().transpose();
  const Eigen::Vector3d centre = T.translation();
  const Eigen::Vector3d axis = T.linear().col(2);
  const auto& K = pinhole.intrinsics();
  const double max_incl = filter.max_inclination_deg * std::numbers::pi / 180.0;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (!set.valid[p] || set.normal[p].squaredNorm() < 1e-12) continue;
      if (img.at<float>(v, u) < cfg.min_mean_dn) {
        ++out.rejected_dark;
        continue;
      }
      const Eigen::Vector3d X = set.point[p].cast<double>();
      const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
      const double incl = std::acos(std::clamp(-axis.dot(nrm), -1.0, 1.0));
      if (incl > max_incl) {
        ++out.rejected_inclination;
        continue;
      }
      const double dist = (X - centre).norm();
      if (dist < filter.min_distance_m || dist > filter.max_distance_m) {
        ++out.rejected_distance;
        continue;
      }
      const double a11 = jxx.at<float>(v, u), a22 = jyy.at<float>(v, u), a12 = jxy.at<float>(v, u);
      const double tr = a11 + a22;
      const double coh = tr > 0 ? std::sqrt((a11 - a22) * (a11 - a22) + 4 * a12 * a12) / tr : 0.0;
      if (support.at<float>(v, u) < 0.999f || coh < cfg.min_coherence) {
        ++out.rejected_low_modulation;
        continue;
      }
      // Fibre direction in the image: perpendicular to the dominant gradient.
      const double alpha = 0.5 * std::atan2(2 * a12, a11 - a22) + 0.5 * std::numbers::pi;
      const Eigen::Vector2d d(std::cos(alpha), std::sin(alpha));
      // Image Jacobian of the tangent directions: d(uv)/dX = [fx/z, 0, −fx x/z²; 0, fy/z, −fy y/z²].
      Eigen::Vector3d t1, t2;
      tangent_basis(nrm, t1, t2);
      const Eigen::Vector3d Xc = R_camera_part * (X - centre);
      Eigen::Matrix<double, 2, 3> P;
      P << K.fx / Xc.z(), 0, -K.fx * Xc.x() / (Xc.z() * Xc.z()),
           0, K.fy / Xc.z(), -K.fy * Xc.y() / (Xc.z() * Xc.z());
      Eigen::Matrix2d J;
      J.col(0) = P * (R_camera_part * t1);
      J.col(1) = P * (R_camera_part * t2);
      if (std::abs(J.determinant()) < 1e-12) {
        ++out.rejected_ill_conditioned;
        continue;
      }
      const Eigen::Vector2d ab = J.inverse() * d;
      double psi = std::atan2(ab.y(), ab.x());
      psi = std::fmod(psi + 2 * std::numbers::pi, std::numbers::pi);
      out.valid[p] = 1;
      out.angle_rad[p] = static_cast<float>(psi);
      out.direction[p] = (std::cos(psi) * t1 + std::sin(psi) * t2).normalized().cast<float>();
      out.modulation[p] = static_cast<float>(coh);
      out.inclination_rad[p] = static_cast<float>(incl);
      out.distance_m[p] = static_cast<float>(dist);
      ++out.accepted;
    }
  }
}

}  // namespace cfrp::mapping
