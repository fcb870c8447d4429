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

namespace {

// A side of the part's bounding box to look at: the image axes x (right) and y (down) and the
// viewing direction, a right-handed frame (look = x × y) in the part frame.
struct ReportSide {
  const char* name;
  Eigen::Vector3d x, y;
};
const ReportSide kReportSides[] = {
    {"top", Eigen::Vector3d::UnitX(), -Eigen::Vector3d::UnitY()},      // looking down (−Z)
    {"bottom", Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitY()},    // looking up (+Z)
    {"front", Eigen::Vector3d::UnitX(), -Eigen::Vector3d::UnitZ()},    // from −Y
    {"back", -Eigen::Vector3d::UnitX(), -Eigen::Vector3d::UnitZ()},    // from +Y
    {"left", -Eigen::Vector3d::UnitY(), -Eigen::Vector3d::UnitZ()},    // from −X
    {"right", Eigen::Vector3d::UnitY(), -Eigen::Vector3d::UnitZ()},    // from +X
};

// The part seen from `side` by a pinhole camera far away (close to orthographic), every pixel
// shaded by its face's normal, defect faces in red and the defects seen labelled with their
// viewpoint, index, kind and area. False when no defect face is seen from there.
bool render_side(const geometry::TriangleMesh& mesh, mapping::SurfaceProjector& projector,
                 std::span<const ReportedDefect> defects, const ReportSide& side, int width_px,
                 const std::string& scan_id, const std::string& part, double total_mm2,
                 cv::Mat& img) {
  const Eigen::Vector3d look = side.x.cross(side.y);
  const auto& box = mesh.bounds();
  const Eigen::Vector3d lo = box.min, hi = box.max;
  const Eigen::Vector3d centre = 0.5 * (lo + hi), size = hi - lo;
  const double ex = std::max(std::abs(side.x.dot(size)), 1e-3);
  const double ey = std::max(std::abs(side.y.dot(size)), 1e-3);
  const double ez = std::abs(look.dot(size));
  const int w = std::max(width_px, 64);
  const int h = std::max(64, static_cast<int>(w * ey / ex) + 80);
  const double distance = 10 * std::max(ex, ey);
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 0.92 * w * distance / ex;
  k.cx = 0.5 * (w - 1);
  k.cy = 0.5 * (h - 1) + 20;  // room for the title
  const geometry::PinholeCamera camera(k);
  geometry::Pose3 T_part_camera = geometry::Pose3::Identity();
  T_part_camera.linear().col(0) = side.x;
  T_part_camera.linear().col(1) = side.y;
  T_part_camera.linear().col(2) = look;
  T_part_camera.translation() = centre - look * (distance + 0.5 * ez);
  const ViewGeometry geo = compute_view_geometry(projector, camera, T_part_camera);

  std::unordered_set<int> defect_faces, seen_faces;
  for (const ReportedDefect& d : defects)
    defect_faces.insert(d.region.faces.begin(), d.region.faces.end());
  img.create(h, w, CV_8UC3);
  img.setTo(cv::Scalar(255, 255, 255));
  const auto& normals = mesh.face_normals();
  for (int v = 0; v < h; ++v) {
    const int* f = geo.face.ptr<int>(v);
    auto* px = img.ptr<cv::Vec3b>(v);
    for (int u = 0; u < w; ++u) {
      if (f[u] < 0) continue;
      const double shade = 0.35 + 0.65 * std::abs(normals[f[u]].cast<double>().dot(look));
      if (defect_faces.count(f[u])) {
        seen_faces.insert(f[u]);
        px[u] = cv::Vec3b(static_cast<uchar>(40 * shade), static_cast<uchar>(40 * shade),
                          static_cast<uchar>(235 * shade));
      } else {
        const auto g = static_cast<uchar>(200 * shade);
        px[u] = cv::Vec3b(g, g, g);
      }
    }
  }
  const Eigen::Isometry3d T_camera_part = T_part_camera.inverse();
  for (const ReportedDefect& d : defects) {
    const auto& faces = d.region.faces;
    if (std::none_of(faces.begin(), faces.end(), [&](int f) { return seen_faces.count(f) > 0; }))
      continue;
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
  std::snprintf(title, sizeof title, "%s %s: %zu defect(s), %.0f mm2 (%s view, defects red)",
                part.c_str(), scan_id.c_str(), defects.size(), total_mm2, side.name);
  cv::putText(img, title, cv::Point(10, 24), cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  return !seen_faces.empty();
}

}  // namespace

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

  // The pictures: the top view always, and every other side from which a defect face is seen.
  for (const ReportSide& side : kReportSides) {
    cv::Mat img;
    if (!render_side(mesh, projector, defects, side, width_px, scan_id, part, total_mm2, img) &&
        std::string(side.name) != "top") {
      continue;
    }
    const std::filesystem::path png = dir / ("defects_" + std::string(side.name) + ".png");
    if (!cv::imwrite(png.string(), img)) throw std::runtime_error("cannot write " + png.string());
    written.push_back(png);
  }
  return written;
}

}  // namespace cfrp::thermo
