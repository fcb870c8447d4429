#include "thermo/defect_report.h"

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <unordered_set>

namespace cfrp::thermo {

std::vector<std::filesystem::path> write_defect_report(
    const std::filesystem::path& dir, const std::string& scan_id, const std::string& part,
    const geometry::TriangleMesh& mesh, mapping::SurfaceProjector& projector,
    std::span<const ReportedDefect> defects, int width_px) {
  std::filesystem::create_directories(dir);
  std::vector<std::filesystem::path> written;

  // The list.
  nlohmann::json list = nlohmann::json::array();
  double total_mm2 = 0;
  for (const ReportedDefect& d : defects) {
    const auto& r = d.region;
    total_mm2 += r.area_m2 * 1e6;
    list.push_back(
        {{"viewpoint", d.viewpoint},
         {"index", d.index},
         {"kind", d.kind},
         {"area_mm2", r.area_m2 * 1e6},
         {"area_px", r.area_px},
         {"centroid_part_m", {r.centroid_part.x(), r.centroid_part.y(), r.centroid_part.z()}},
         {"faces", r.faces}});
  }
  const nlohmann::json doc = {
      {"scan_id", scan_id}, {"part", part}, {"defects", list}, {"total_area_mm2", total_mm2}};
  const std::filesystem::path json_path = dir / "defects.json";
  {
    std::ofstream out(json_path);
    out << doc.dump(2) << "\n";
    if (!out) throw std::runtime_error("cannot write " + json_path.string());
  }
  written.push_back(json_path);

  // The picture: a pinhole camera far above the part's centre looking down (−Z), so the view is
  // close to orthographic; every pixel shaded by its face's normal, defect faces in red.
  const auto& box = mesh.bounds();
  const Eigen::Vector3d lo = box.min, hi = box.max;
  const Eigen::Vector3d centre = 0.5 * (lo + hi);
  const double ex = std::max(hi.x() - lo.x(), 1e-3), ey = std::max(hi.y() - lo.y(), 1e-3);
  const int w = std::max(width_px, 64);
  const int h = std::max(64, static_cast<int>(w * ey / ex * 1.0) + 80);
  const double distance = 10 * std::max(ex, ey);
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 0.92 * w * distance / ex;
  k.cx = 0.5 * (w - 1);
  k.cy = 0.5 * (h - 1) + 20;  // room for the title
  const geometry::PinholeCamera camera(k);
  geometry::Pose3 T = geometry::Pose3::Identity();
  Eigen::Matrix3d R;
  R.col(0) = Eigen::Vector3d::UnitX();
  R.col(1) = -Eigen::Vector3d::UnitY();
  R.col(2) = -Eigen::Vector3d::UnitZ();
  T.linear() = R;
  T.translation() = centre + Eigen::Vector3d(0, 0, distance + (hi.z() - centre.z()));
  const ViewGeometry geo = compute_view_geometry(projector, camera, T);

  std::unordered_set<int> defect_faces;
  for (const ReportedDefect& d : defects)
    defect_faces.insert(d.region.faces.begin(), d.region.faces.end());
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  const auto& normals = mesh.face_normals();
  for (int v = 0; v < h; ++v) {
    const int* f = geo.face.ptr<int>(v);
    auto* px = img.ptr<cv::Vec3b>(v);
    for (int u = 0; u < w; ++u) {
      if (f[u] < 0) continue;
      const double shade = 0.35 + 0.65 * std::abs(normals[f[u]].z());
      if (defect_faces.count(f[u])) {
        px[u] = cv::Vec3b(static_cast<uchar>(40 * shade), static_cast<uchar>(40 * shade),
                          static_cast<uchar>(235 * shade));
      } else {
        const auto g = static_cast<uchar>(200 * shade);
        px[u] = cv::Vec3b(g, g, g);
      }
    }
  }
  const Eigen::Isometry3d T_camera_part = T.inverse();
  for (const ReportedDefect& d : defects) {
    const auto uv = camera.project(T_camera_part * d.region.centroid_part);
    if (!uv) continue;
    char label[96];
    std::snprintf(label, sizeof label, "v%u#%d %s %.0f mm2", d.viewpoint, d.index, d.kind.c_str(),
                  d.region.area_m2 * 1e6);
    const cv::Point p(static_cast<int>(uv->x()), static_cast<int>(uv->y()));
    cv::circle(img, p, 4, cv::Scalar(0, 0, 160), 1, cv::LINE_AA);
    int baseline = 0;
    const cv::Size ts = cv::getTextSize(label, cv::FONT_HERSHEY_SIMPLEX, 0.45, 1, &baseline);
    const cv::Point at =
        p.x + 6 + ts.width < w ? p + cv::Point(6, -6) : p + cv::Point(-6 - ts.width, -6);
    cv::putText(img, label, at, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 120), 1,
                cv::LINE_AA);
  }
  char title[256];
  std::snprintf(title, sizeof title, "%s %s: %zu defect(s), %.0f mm2 (top view, defects red)",
                part.c_str(), scan_id.c_str(), defects.size(), total_mm2);
  cv::putText(img, title, cv::Point(10, 24), cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  const std::filesystem::path png = dir / "defects_top.png";
  if (!cv::imwrite(png.string(), img)) throw std::runtime_error("cannot write " + png.string());
  written.push_back(png);
  return written;
}

}  // namespace cfrp::thermo
