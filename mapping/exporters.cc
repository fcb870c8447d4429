#include "mapping/exporters.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <unordered_map>

#include "geometry/camera.h"
#include "geometry/pose.h"
#include "mapping/surface_projector.h"

namespace cfrp::mapping {

static_assert(std::endian::native == std::endian::little, "the PLY writer assumes little endian");

namespace {

// ---- PLY --------------------------------------------------------------------------------------

constexpr const char* kPlyProperties[] = {"x",  "y",  "z",  "nx", "ny", "nz",
                                          "dx", "dy", "dz", "azimuth_deg",
                                          "inclination_deg", "confidence", "deviation_deg"};
static_assert(std::size(kPlyProperties) * 4 == kPlyRecordBytes);

// ---- nearest voxel ------------------------------------------------------------------------------

// Uniform hash grid over the points with cell = search radius: the ball around a query point
// meets at most two cells per axis (its own and the nearer neighbour), so 8 cells are searched.
class PointGrid {
 public:
  PointGrid(std::span<const ExportPoint> points, double cell_m)
      : points_(points), inv_cell_(1.0 / cell_m) {
    std::vector<std::pair<std::int64_t, std::uint32_t>> keyed;
    keyed.reserve(points.size());
    for (std::size_t i = 0; i < points.size(); ++i) {
      if (!points[i].point.allFinite()) continue;
      keyed.emplace_back(key_of(cell_of(points[i].point)), static_cast<std::uint32_t>(i));
    }
    std::sort(keyed.begin(), keyed.end());
    order_.reserve(keyed.size());
    cells_.reserve(keyed.size() / 4 + 1);
    for (std::size_t i = 0; i < keyed.size();) {
      std::size_t j = i;
      while (j < keyed.size() && keyed[j].first == keyed[i].first) order_.push_back(keyed[j++].second);
      cells_.emplace(keyed[i].first, std::make_pair(static_cast<std::uint32_t>(i),
                                                    static_cast<std::uint32_t>(j)));
      i = j;
    }
  }

  // Index of the nearest point within max_m of p, or -1.
  std::int32_t nearest(const Eigen::Vector3f& p, float max_m) const {
    const Eigen::Vector3d s = p.cast<double>() * inv_cell_;
    const Eigen::Vector3i c(static_cast<int>(std::floor(s.x())), static_cast<int>(std::floor(s.y())),
                            static_cast<int>(std::floor(s.z())));
    Eigen::Vector3i o;
    for (int a = 0; a < 3; ++a) o[a] = s[a] - c[a] < 0.5 ? -1 : 1;
    float best = max_m * max_m;
    std::int32_t best_i = -1;
    for (int m = 0; m < 8; ++m) {
      const Eigen::Vector3i q(c.x() + ((m & 1) ? o.x() : 0), c.y() + ((m & 2) ? o.y() : 0),
                              c.z() + ((m & 4) ? o.z() : 0));
      const auto it = cells_.find(key_of(q));
      if (it == cells_.end()) continue;
      for (std::uint32_t k = it->second.first; k < it->second.second; ++k) {
        const std::uint32_t i = order_[k];
        const float d2 = (points_[i].point - p).squaredNorm();
        const auto ii = static_cast<std::int32_t>(i);
        if (d2 < best || (d2 == best && (best_i < 0 || ii < best_i))) {  // ties: lower index
          best = d2;
          best_i = ii;
        }
      }
    }
    return best_i;
  }

 private:
  Eigen::Vector3i cell_of(const Eigen::Vector3f& p) const {
    const Eigen::Vector3d s = p.cast<double>() * inv_cell_;
    return {static_cast<int>(std::floor(s.x())), static_cast<int>(std::floor(s.y())),
            static_cast<int>(std::floor(s.z()))};
  }
  static std::int64_t key_of(const Eigen::Vector3i& c) {
    constexpr std::int64_t kBias = std::int64_t{1} << 20;
    constexpr std::int64_t kMask = (std::int64_t{1} << 21) - 1;
    return ((c.x() + kBias) & kMask) | (((c.y() + kBias) & kMask) << 21) |
           (((c.z() + kBias) & kMask) << 42);
  }

  std::span<const ExportPoint> points_;
  double inv_cell_;
  std::unordered_map<std::int64_t, std::pair<std::uint32_t, std::uint32_t>> cells_;
  std::vector<std::uint32_t> order_;
};

// ---- colours ------------------------------------------------------------------------------------

std::vector<cv::Vec3b> colormap_lut(int map) {
  cv::Mat ramp(1, 256, CV_8UC1);
  for (int i = 0; i < 256; ++i) ramp.at<std::uint8_t>(0, i) = static_cast<std::uint8_t>(i);
  cv::Mat out;
  cv::applyColorMap(ramp, out, map);
  std::vector<cv::Vec3b> lut(256);
  for (int i = 0; i < 256; ++i) lut[i] = out.at<cv::Vec3b>(0, i);
  return lut;
}

cv::Vec3b coverage_colour(float t) {
  t = std::clamp(t, 0.f, 1.f);
  // BGR: red (0) → yellow (0.5) → green (1).
  const cv::Vec3f red(40, 40, 215), yellow(40, 215, 235), green(60, 170, 40);
  const cv::Vec3f c = t < 0.5f ? red + (yellow - red) * (2 * t) : yellow + (green - yellow) * (2 * t - 1);
  return {static_cast<std::uint8_t>(c[0]), static_cast<std::uint8_t>(c[1]),
          static_cast<std::uint8_t>(c[2])};
}

const cv::Vec3b kNoData(185, 185, 185);
const cv::Scalar kInk(30, 30, 30);

// ---- one view -----------------------------------------------------------------------------------

struct ViewRender {
  int width = 0, height = 0;          // render area at supersampled resolution
  std::vector<std::int32_t> face;     // per pixel, -1 background
  std::vector<std::int32_t> nearest;  // per pixel, index into points or -1
  std::vector<float> shade;           // per pixel
  double px_per_m = 0;                // at the final resolution, at the centre's depth
};

struct Layout {
  int legend_w, title_h, render_w, render_h;
  double font;
};

Layout layout_of(const PictureConfig& c) {
  Layout l{};
  l.font = std::clamp(c.height_px / 800.0 * 0.6, 0.33, 0.9);
  l.legend_w = std::clamp(static_cast<int>(c.width_px * 0.16), 96, 220);
  l.title_h = static_cast<int>(std::lround(l.font * 50));
  l.render_w = c.width_px - l.legend_w;
  l.render_h = c.height_px - l.title_h;
  return l;
}

ViewRender render_view(const PictureInput& in, const PictureView& view, const PictureConfig& cfg,
                       const PointGrid& grid, SurfaceProjector& projector) {
  const geometry::TriangleMesh& mesh = *in.mesh;
  const Layout l = layout_of(cfg);
  ViewRender r;
  r.width = l.render_w * cfg.supersample;
  r.height = l.render_h * cfg.supersample;
  const Eigen::Vector3d centre = mesh.bounds().center();
  const double radius = std::max(0.5 * mesh.bounds().size().norm(), 1e-3);
  const double distance = 10 * radius;  // 2·asin(0.1) ≈ 11.5° across the bounding sphere
  const Eigen::Vector3d towards = view.towards_camera.normalized();
  const Eigen::Vector3d forward = -towards;
  Eigen::Vector3d x_hint = forward.cross(Eigen::Vector3d::UnitZ());
  x_hint = x_hint.norm() > 1e-3 ? x_hint.normalized() : Eigen::Vector3d::UnitX();
  const geometry::Pose3 T_part_camera = geometry::look_at(centre + distance * towards, centre, x_hint);
  // Fit the projected vertices into the render area (normalised coordinates scale linearly).
  const geometry::Pose3 T_camera_part = T_part_camera.inverse();
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
  for (const Eigen::Vector3f& v : mesh.vertices()) {
    const Eigen::Vector3d p = T_camera_part * v.cast<double>();
    const Eigen::Vector2d xy(p.x() / p.z(), p.y() / p.z());
    lo = lo.cwiseMin(xy);
    hi = hi.cwiseMax(xy);
  }
  const Eigen::Vector2d span = (hi - lo).cwiseMax(1e-9);
  const double f = 0.90 * std::min(r.width / span.x(), r.height / span.y());
  const Eigen::Vector2d mid = 0.5 * (lo + hi);
  geometry::CameraIntrinsics k;
  k.width = r.width;
  k.height = r.height;
  k.fx = k.fy = f;
  k.cx = 0.5 * (r.width - 1) - f * mid.x();
  k.cy = 0.5 * (r.height - 1) - f * mid.y();
  const geometry::PinholeCamera camera(k);
  ProjectionBuffers buf;
  const ProjectionStatus status =
      projector.project(camera, T_part_camera, ProjectionMode::kSurfaceWithNormals, buf);
  if (status != ProjectionStatus::kOk) {
    throw std::runtime_error(std::string("render_picture: projection failed: ") + to_string(status));
  }
  r.px_per_m = f / cfg.supersample / distance;
  const std::size_t n = buf.num_pixels();
  r.face.assign(buf.triangle_id.begin(), buf.triangle_id.end());
  r.nearest.assign(n, -1);
  r.shade.assign(n, 0.f);
  const Eigen::Vector3f v = towards.cast<float>();
  const float reach = static_cast<float>(cfg.match_distance_m);
  for (std::size_t i = 0; i < n; ++i) {
    if (r.face[i] < 0) continue;
    Eigen::Vector3f nrm = buf.normal(i);
    if (!nrm.allFinite()) nrm = mesh.face_normals()[r.face[i]];
    r.shade[i] = 0.3f + 0.7f * std::min(1.f, std::abs(nrm.dot(v)));
    if (!in.points.empty()) r.nearest[i] = grid.nearest(buf.point(i), reach);
  }
  return r;
}

void put_text(cv::Mat& img, const std::string& s, cv::Point at, double font, int thick = 1) {
  cv::putText(img, s, at, cv::FONT_HERSHEY_SIMPLEX, font, kInk, thick, cv::LINE_AA);
}

std::string fmt(double v, int decimals = 0) {
  char b[32];
  std::snprintf(b, sizeof b, "%.*f", decimals, v);
  return b;
}

void draw_legend(cv::Mat& img, PictureLayer layer, const PictureConfig& cfg, const Layout& l,
                 const std::vector<cv::Vec3b>& twilight, const std::vector<cv::Vec3b>& viridis) {
  const int x0 = cfg.width_px - l.legend_w + static_cast<int>(14 * l.font / 0.6);
  const int bar_w = std::max(12, static_cast<int>(22 * l.font / 0.6));
  const int top = l.title_h + static_cast<int>(58 * l.font / 0.6);
  const int bar_h = static_cast<int>((cfg.height_px - top) * 0.6);
  const char* heading = layer == PictureLayer::kAzimuth     ? "azimuth"
                        : layer == PictureLayer::kDeviation ? "deviation"
                                                            : "coverage";
  put_text(img, heading, {x0, top - static_cast<int>(36 * l.font / 0.6)}, l.font * 0.9);
  put_text(img, layer == PictureLayer::kCoverage ? "(%)" : "(deg)",
           {x0, top - static_cast<int>(16 * l.font / 0.6)}, l.font * 0.8);
  for (int y = 0; y < bar_h; ++y) {
    const double t = 1.0 - (y + 0.5) / bar_h;  // top = maximum
    cv::Vec3b c;
    if (layer == PictureLayer::kAzimuth) {
      c = twilight[std::min(255, static_cast<int>(t * 256))];
    } else if (layer == PictureLayer::kDeviation) {
      c = viridis[std::min(255, static_cast<int>(t * 256))];
    } else {
      c = coverage_colour(static_cast<float>(t));
    }
    cv::line(img, {x0, top + y}, {x0 + bar_w - 1, top + y}, cv::Scalar(c[0], c[1], c[2]));
  }
  cv::rectangle(img, {x0 - 1, top - 1}, {x0 + bar_w, top + bar_h}, kInk, 1);
  auto tick = [&](double t, const std::string& label) {
    const int y = top + static_cast<int>(std::lround((1 - t) * (bar_h - 1)));
    cv::line(img, {x0 + bar_w, y}, {x0 + bar_w + 5, y}, kInk, 1);
    put_text(img, label, {x0 + bar_w + 8, y + static_cast<int>(5 * l.font / 0.6)}, l.font * 0.8);
  };
  if (layer == PictureLayer::kAzimuth) {
    for (int a = 0; a <= 180; a += 45) tick(a / 180.0, std::to_string(a));
  } else if (layer == PictureLayer::kDeviation) {
    const double m = cfg.deviation_max_deg;
    tick(0, "0");
    tick(0.5, fmt(m / 2, m / 2 == std::floor(m / 2) ? 0 : 1));
    tick(1, ">=" + fmt(m, m == std::floor(m) ? 0 : 1));
    const double tt = std::clamp(cfg.deviation_tolerance_deg / m, 0.0, 1.0);
    const int y = top + static_cast<int>(std::lround((1 - tt) * (bar_h - 1)));
    cv::line(img, {x0 - 4, y}, {x0 + bar_w + 3, y}, cv::Scalar(0, 0, 230), 2);
    put_text(img, "tol", {x0 + bar_w + 8, y + static_cast<int>(5 * l.font / 0.6)}, l.font * 0.7);
  } else {
    for (int p = 0; p <= 100; p += 50) tick(p / 100.0, std::to_string(p));
  }
  // "no data" swatch.
  const int sy = top + bar_h + static_cast<int>(18 * l.font / 0.6);
  cv::rectangle(img, {x0, sy}, {x0 + bar_w - 1, sy + bar_w / 2},
                cv::Scalar(kNoData[0], kNoData[1], kNoData[2]), cv::FILLED);
  cv::rectangle(img, {x0 - 1, sy - 1}, {x0 + bar_w, sy + bar_w / 2 + 1}, kInk, 1);
  put_text(img, "no data", {x0 + bar_w + 8, sy + bar_w / 2}, l.font * 0.7);
}

void draw_scale_bar(cv::Mat& img, double px_per_m, const Layout& l, int height) {
  if (!(px_per_m > 0)) return;
  const double target_m = 0.22 * l.render_w / px_per_m;
  const double p10 = std::pow(10.0, std::floor(std::log10(target_m)));
  double len_m = p10;
  for (const double m : {2.0, 5.0, 10.0}) {
    if (m * p10 <= target_m) len_m = m * p10;
  }
  const int len_px = static_cast<int>(std::lround(len_m * px_per_m));
  const int x0 = static_cast<int>(16 * l.font / 0.6);
  const int y0 = height - static_cast<int>(16 * l.font / 0.6);
  const int th = std::max(3, static_cast<int>(6 * l.font / 0.6));
  cv::rectangle(img, {x0, y0 - th}, {x0 + len_px, y0}, kInk, cv::FILLED);
  cv::rectangle(img, {x0 + len_px / 2, y0 - th + 1}, {x0 + len_px - 1, y0 - 1},
                cv::Scalar(255, 255, 255), cv::FILLED);
  const double mm = len_m * 1e3;
  put_text(img, fmt(mm, mm < 1 ? 1 : 0) + " mm", {x0, y0 - th - static_cast<int>(6 * l.font / 0.6)},
           l.font * 0.8);
}

std::string layer_title(PictureLayer layer) {
  switch (layer) {
    case PictureLayer::kAzimuth:
      return "fibre azimuth";
    case PictureLayer::kDeviation:
      return "deviation from nominal";
    case PictureLayer::kCoverage:
      return "coverage";
  }
  return "";
}

cv::Mat compose(const PictureInput& in, const ViewRender& r, PictureLayer layer,
                const PictureView& view, const PictureConfig& cfg,
                const std::vector<cv::Vec3b>& twilight, const std::vector<cv::Vec3b>& viridis) {
  const Layout l = layout_of(cfg);
  cv::Mat big(r.height, r.width, CV_8UC3, cv::Scalar(255, 255, 255));
  for (int y = 0; y < r.height; ++y) {
    auto* row = big.ptr<cv::Vec3b>(y);
    for (int x = 0; x < r.width; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * r.width + x;
      const std::int32_t face = r.face[i];
      if (face < 0) continue;
      const std::int32_t near = r.nearest[i];
      cv::Vec3b c = kNoData;
      if (layer == PictureLayer::kCoverage) {
        if (!in.face_coverage.empty()) {
          c = coverage_colour(in.face_coverage[face]);
        } else {
          c = coverage_colour(near >= 0 ? 1.f : 0.f);
        }
      } else if (near >= 0) {
        const ExportPoint& p = in.points[near];
        if (layer == PictureLayer::kAzimuth && std::isfinite(p.azimuth_deg)) {
          double a = std::fmod(static_cast<double>(p.azimuth_deg), 180.0);
          if (a < 0) a += 180;
          c = twilight[std::min(255, static_cast<int>(a / 180.0 * 256))];
        } else if (layer == PictureLayer::kDeviation && std::isfinite(p.deviation_deg)) {
          const double t = std::clamp(p.deviation_deg / cfg.deviation_max_deg, 0.0, 1.0);
          c = viridis[std::min(255, static_cast<int>(t * 256))];
        }
      }
      const float s = r.shade[i];
      row[x] = cv::Vec3b(static_cast<std::uint8_t>(c[0] * s), static_cast<std::uint8_t>(c[1] * s),
                         static_cast<std::uint8_t>(c[2] * s));
    }
  }
  cv::Mat img(cfg.height_px, cfg.width_px, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::Mat area = img(cv::Rect(0, l.title_h, l.render_w, l.render_h));
  if (cfg.supersample > 1) {
    cv::resize(big, area, area.size(), 0, 0, cv::INTER_AREA);
  } else {
    big.copyTo(area);
  }
  std::string title = cfg.title.empty() ? "" : cfg.title + " - ";
  title += layer_title(layer) + " - " + view.name + " view";
  put_text(img, title, {static_cast<int>(12 * l.font / 0.6), static_cast<int>(l.title_h * 0.7)},
           l.font, 1);
  draw_legend(img, layer, cfg, l, twilight, viridis);
  draw_scale_bar(img, r.px_per_m, l, cfg.height_px);
  return img;
}

void check(const PictureInput& in, const PictureConfig& cfg) {
  if (in.mesh == nullptr || in.mesh->num_faces() == 0) {
    throw std::invalid_argument("render_picture: no mesh (or a mesh without faces)");
  }
  if (!in.face_coverage.empty() && in.face_coverage.size() != in.mesh->num_faces()) {
    throw std::invalid_argument("render_picture: face_coverage has " +
                                std::to_string(in.face_coverage.size()) + " entries, the mesh " +
                                std::to_string(in.mesh->num_faces()) + " faces");
  }
  const auto problems = cfg.validate();
  if (!problems.empty()) {
    std::string msg = "render_picture: invalid PictureConfig:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
}

}  // namespace

void write_fused_ply(const std::filesystem::path& path, std::span<const ExportPoint> points) {
  std::string header =
      "ply\n"
      "format binary_little_endian 1.0\n"
      "comment cfrp-inspect fused fibre map (best view per voxel)\n"
      "comment x y z in mm (part frame); n: unit surface normal; d: unit fibre axis (axial)\n"
      "comment azimuth_deg in [0, 180) in the tangent basis; inclination_deg: view inclination\n"
      "comment deviation_deg from the nominal field, NaN when none\n"
      "element vertex " + std::to_string(points.size()) + "\n";
  for (const char* p : kPlyProperties) header += std::string("property float ") + p + "\n";
  header += "end_header\n";
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw std::runtime_error("write_fused_ply: cannot create " + path.string());
  out.write(header.data(), static_cast<std::streamsize>(header.size()));
  std::vector<char> buf;
  constexpr std::size_t kChunk = 4096;
  buf.reserve(kChunk * kPlyRecordBytes);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const ExportPoint& p = points[i];
    const float rec[13] = {p.point.x() * 1e3f,  p.point.y() * 1e3f,  p.point.z() * 1e3f,
                           p.normal.x(),        p.normal.y(),        p.normal.z(),
                           p.direction.x(),     p.direction.y(),     p.direction.z(),
                           p.azimuth_deg,       p.inclination_deg,   p.confidence,
                           p.deviation_deg};
    const char* b = reinterpret_cast<const char*>(rec);
    buf.insert(buf.end(), b, b + kPlyRecordBytes);
    if (buf.size() >= kChunk * kPlyRecordBytes || i + 1 == points.size()) {
      out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
      buf.clear();
    }
  }
  out.close();
  if (!out) throw std::runtime_error("write_fused_ply: error writing " + path.string());
}

const char* to_string(PictureLayer layer) {
  switch (layer) {
    case PictureLayer::kAzimuth:
      return "azimuth";
    case PictureLayer::kDeviation:
      return "deviation";
    case PictureLayer::kCoverage:
      return "coverage";
  }
  return "?";
}

std::vector<PictureView> default_views() {
  const double e = geometry::deg_to_rad(40);
  return {{"top", {0, 0, 1}},
          {"oblique_front", {0.5 * std::cos(e), -0.866 * std::cos(e), std::sin(e)}},
          {"oblique_back", {-0.5 * std::cos(e), 0.866 * std::cos(e), std::sin(e)}}};
}

std::vector<std::string> PictureConfig::validate() const {
  std::vector<std::string> p;
  if (width_px < 240 || width_px > 8192) p.push_back("width_px must be in [240, 8192]");
  if (height_px < 160 || height_px > 8192) p.push_back("height_px must be in [160, 8192]");
  if (supersample < 1 || supersample > 4) p.push_back("supersample must be in [1, 4]");
  if (!(match_distance_m > 0)) p.push_back("match_distance_m must be > 0");
  if (!(deviation_max_deg > 0)) p.push_back("deviation_max_deg must be > 0");
  if (!(deviation_tolerance_deg >= 0)) p.push_back("deviation_tolerance_deg must be >= 0");
  return p;
}

cv::Mat render_picture(const PictureInput& input, PictureLayer layer, const PictureView& view,
                       const PictureConfig& config) {
  check(input, config);
  const PointGrid grid(input.points, config.match_distance_m);
  auto projector = make_surface_projector(config.projector, *input.mesh);
  const ViewRender r = render_view(input, view, config, grid, *projector);
  return compose(input, r, layer, view, config, colormap_lut(cv::COLORMAP_TWILIGHT),
                 colormap_lut(cv::COLORMAP_VIRIDIS));
}

std::vector<std::filesystem::path> write_pictures(const std::filesystem::path& dir,
                                                  const PictureInput& input,
                                                  std::span<const PictureLayer> layers,
                                                  std::span<const PictureView> views,
                                                  const PictureConfig& config) {
  check(input, config);
  std::filesystem::create_directories(dir);
  const PointGrid grid(input.points, config.match_distance_m);
  auto projector = make_surface_projector(config.projector, *input.mesh);
  const auto twilight = colormap_lut(cv::COLORMAP_TWILIGHT);
  const auto viridis = colormap_lut(cv::COLORMAP_VIRIDIS);
  std::vector<std::filesystem::path> files;
  for (const PictureView& view : views) {
    const ViewRender r = render_view(input, view, config, grid, *projector);
    for (const PictureLayer layer : layers) {
      const cv::Mat img = compose(input, r, layer, view, config, twilight, viridis);
      const auto file = dir / (std::string(to_string(layer)) + "_" + view.name + ".png");
      if (!cv::imwrite(file.string(), img, {cv::IMWRITE_PNG_COMPRESSION, 9})) {
        throw std::runtime_error("write_pictures: cannot write " + file.string());
      }
      files.push_back(file);
    }
  }
  return files;
}

}  // namespace cfrp::mapping
