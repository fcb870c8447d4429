#include "thermo/defects.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

namespace cfrp::thermo {

ViewGeometry compute_view_geometry(mapping::SurfaceProjector& projector,
                                   const geometry::PinholeCamera& camera,
                                   const geometry::Pose3& T_part_camera) {
  const auto& k = camera.intrinsics();
  const geometry::PinholeCamera pinhole = camera.undistorted();
  mapping::ProjectionBuffers centre, corner;
  auto st = projector.project(pinhole, T_part_camera, mapping::ProjectionMode::kSurface, centre);
  if (st != mapping::ProjectionStatus::kOk) {
    throw std::runtime_error(std::string("compute_view_geometry: projector: ") +
                             mapping::to_string(st));
  }
  geometry::CameraIntrinsics kc = pinhole.intrinsics();
  kc.width = k.width + 1;
  kc.height = k.height + 1;
  kc.cx = k.cx + 0.5;
  kc.cy = k.cy + 0.5;
  st = projector.project(geometry::PinholeCamera(kc), T_part_camera,
                         mapping::ProjectionMode::kSurface, corner);
  if (st != mapping::ProjectionStatus::kOk) {
    throw std::runtime_error(std::string("compute_view_geometry: projector (corners): ") +
                             mapping::to_string(st));
  }
  const int w = k.width, h = k.height, wc = w + 1;
  ViewGeometry g;
  g.foreground.create(h, w, CV_8UC1);
  g.footprint_m2.create(h, w, CV_32FC1);
  g.face.create(h, w, CV_32SC1);
  g.point.create(h, w, CV_32FC3);
  auto cp = [&](int i, int j, Eigen::Vector3f& p) {
    const std::size_t idx = static_cast<std::size_t>(j) * wc + i;
    if (corner.triangle_id[idx] < 0) return false;
    p = corner.point(idx);
    return true;
  };
  for (int v = 0; v < h; ++v) {
    auto* fg = g.foreground.ptr<std::uint8_t>(v);
    auto* fp = g.footprint_m2.ptr<float>(v);
    auto* fc = g.face.ptr<std::int32_t>(v);
    auto* pt = g.point.ptr<cv::Vec3f>(v);
    for (int u = 0; u < w; ++u) {
      const std::size_t idx = static_cast<std::size_t>(v) * w + u;
      const int id = centre.triangle_id[idx];
      fg[u] = id >= 0 ? 255 : 0;
      fc[u] = id;
      pt[u] = id >= 0 ? cv::Vec3f(centre.point_x[idx], centre.point_y[idx], centre.point_z[idx])
                      : cv::Vec3f(std::numeric_limits<float>::quiet_NaN(),
                                  std::numeric_limits<float>::quiet_NaN(),
                                  std::numeric_limits<float>::quiet_NaN());
      Eigen::Vector3f c00, c10, c01, c11;
      fp[u] = (cp(u, v, c00) && cp(u + 1, v, c10) && cp(u, v + 1, c01) && cp(u + 1, v + 1, c11))
                  ? 0.5f * (c11 - c00).cross(c01 - c10).norm()
                  : 0.f;
    }
  }
  return g;
}

cv::Mat grabcut_foreground(const cv::Mat& image8, const cv::Rect& box, int iterations) {
  if (image8.empty() || (image8.type() != CV_8UC1 && image8.type() != CV_8UC3)) {
    throw std::invalid_argument("grabcut_foreground: want a CV_8UC1 or CV_8UC3 image");
  }
  const cv::Rect r = box & cv::Rect(0, 0, image8.cols, image8.rows);
  if (r.area() <= 0 || r.area() == image8.cols * image8.rows) {
    throw std::invalid_argument(
        "grabcut_foreground: the box must lie inside the image and leave "
        "some background");
  }
  cv::Mat color;
  if (image8.channels() == 1) {
    cv::cvtColor(image8, color, cv::COLOR_GRAY2BGR);
  } else {
    color = image8;
  }
  cv::Mat mask(image8.size(), CV_8UC1, cv::Scalar(cv::GC_BGD)), bgd, fgd;
  cv::grabCut(color, mask, r, bgd, fgd, std::max(1, iterations), cv::GC_INIT_WITH_RECT);
  cv::Mat out = (mask == cv::GC_FGD) | (mask == cv::GC_PR_FGD);
  return out;
}

std::vector<DefectRegion> measure_regions(const cv::Mat& labels, int num_regions,
                                          const ViewGeometry& g) {
  if (labels.type() != CV_32SC1 || labels.size() != g.footprint_m2.size()) {
    throw std::invalid_argument("measure_regions: labels must be CV_32SC1 of the view's size");
  }
  std::vector<DefectRegion> out(num_regions);
  std::vector<Eigen::Vector3d> weighted(num_regions, Eigen::Vector3d::Zero());
  std::vector<std::vector<int>> faces(num_regions);
  std::vector<cv::Point> lo(num_regions, {labels.cols, labels.rows}), hi(num_regions, {-1, -1});
  for (int v = 0; v < labels.rows; ++v) {
    const int* l = labels.ptr<int>(v);
    const float* fp = g.footprint_m2.ptr<float>(v);
    const auto* pt = g.point.ptr<cv::Vec3f>(v);
    const auto* fc = g.face.ptr<std::int32_t>(v);
    for (int u = 0; u < labels.cols; ++u) {
      if (l[u] <= 0 || l[u] > num_regions) continue;
      const int i = l[u] - 1;
      DefectRegion& d = out[i];
      ++d.area_px;
      d.area_m2 += fp[u];
      if (fp[u] <= 0) ++d.pixels_without_area;
      if (fc[u] >= 0) {
        weighted[i] += fp[u] * Eigen::Vector3d(pt[u][0], pt[u][1], pt[u][2]);
        faces[i].push_back(fc[u]);
      }
      lo[i] = {std::min(lo[i].x, u), std::min(lo[i].y, v)};
      hi[i] = {std::max(hi[i].x, u), std::max(hi[i].y, v)};
    }
  }
  for (int i = 0; i < num_regions; ++i) {
    DefectRegion& d = out[i];
    d.label = i + 1;
    if (d.area_m2 > 0) d.centroid_part = weighted[i] / d.area_m2;
    std::sort(faces[i].begin(), faces[i].end());
    faces[i].erase(std::unique(faces[i].begin(), faces[i].end()), faces[i].end());
    d.faces = std::move(faces[i]);
    if (hi[i].x >= 0) d.bbox = cv::Rect(lo[i], hi[i] + cv::Point(1, 1));
  }
  return out;
}

double masked_area_m2(const cv::Mat& mask, const cv::Mat& footprint_m2) {
  double a = 0;
  for (int v = 0; v < mask.rows; ++v) {
    const std::uint8_t* m = mask.ptr<std::uint8_t>(v);
    const float* f = footprint_m2.ptr<float>(v);
    for (int u = 0; u < mask.cols; ++u) {
      if (m[u]) a += f[u];
    }
  }
  return a;
}

}  // namespace cfrp::thermo
