#include "mapping/exporters.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

namespace cfrp::mapping {
namespace {

namespace fs = std::filesystem;

fs::path temp_path(const std::string& name) {
  return fs::temp_directory_path() / ("cfrp_exporters_" + std::to_string(::getpid()) + "_" + name);
}

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// A strict reader of a PLY header following the PLY specification (Turk, 1994 / Bourke):
// "ply", one format line, then comment / obj_info / element / property lines, "end_header".
struct PlyHeader {
  std::string format;
  std::string version;
  struct Element {
    std::string name;
    std::size_t count = 0;
    std::vector<std::pair<std::string, std::string>> properties;  // (type, name)
  };
  std::vector<Element> elements;
  std::size_t header_bytes = 0;
};

std::size_t type_size(const std::string& t) {
  static const std::map<std::string, std::size_t> sizes = {
      {"char", 1},  {"uchar", 1},  {"short", 2},  {"ushort", 2},  {"int", 4},    {"uint", 4},
      {"float", 4}, {"double", 8}, {"int8", 1},   {"uint8", 1},   {"int16", 2},  {"uint16", 2},
      {"int32", 4}, {"uint32", 4}, {"float32", 4}, {"float64", 8}};
  const auto it = sizes.find(t);
  return it == sizes.end() ? 0 : it->second;
}

PlyHeader parse_ply_header(const std::string& file) {
  PlyHeader h;
  const std::size_t end = file.find("end_header\n");
  if (end == std::string::npos) throw std::runtime_error("no end_header line");
  h.header_bytes = end + std::strlen("end_header\n");
  std::istringstream in(file.substr(0, end));
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    if (line.find('\r') != std::string::npos) throw std::runtime_error("CR in header");
    std::istringstream ls(line);
    std::string word;
    ls >> word;
    if (n == 0) {
      if (line != "ply") throw std::runtime_error("first line is not 'ply'");
    } else if (n == 1) {
      if (word != "format") throw std::runtime_error("second line is not a format line");
      ls >> h.format >> h.version;
      std::string extra;
      if (ls >> extra) throw std::runtime_error("junk after the format line");
    } else if (word == "comment" || word == "obj_info") {
    } else if (word == "element") {
      PlyHeader::Element e;
      std::string count;
      ls >> e.name >> count;
      if (e.name.empty() || count.empty() ||
          count.find_first_not_of("0123456789") != std::string::npos) {
        throw std::runtime_error("bad element line: " + line);
      }
      e.count = std::stoull(count);
      h.elements.push_back(e);
    } else if (word == "property") {
      if (h.elements.empty()) throw std::runtime_error("property before any element");
      std::string type, name, extra;
      ls >> type >> name;
      if (type == "list" || type_size(type) == 0 || name.empty() || (ls >> extra)) {
        throw std::runtime_error("bad or unexpected property line: " + line);
      }
      for (const auto& p : h.elements.back().properties) {
        if (p.second == name) throw std::runtime_error("duplicate property " + name);
      }
      h.elements.back().properties.emplace_back(type, name);
    } else {
      throw std::runtime_error("unknown header line: " + line);
    }
    ++n;
  }
  return h;
}

std::vector<ExportPoint> sample_points() {
  std::vector<ExportPoint> pts(3);
  for (int i = 0; i < 3; ++i) {
    pts[i].point = Eigen::Vector3f(0.01f * i, -0.02f, 0.1234f);
    pts[i].normal = Eigen::Vector3f(0, 0, 1);
    pts[i].direction = Eigen::Vector3f(std::cos(0.3f * i), std::sin(0.3f * i), 0);
    pts[i].azimuth_deg = 17.f * i;
    pts[i].inclination_deg = 2.5f + i;
    pts[i].confidence = 0.5f + 0.1f * i;
    pts[i].deviation_deg = i == 1 ? std::numeric_limits<float>::quiet_NaN() : 1.5f * i;
  }
  return pts;
}

TEST(FusedPlyTest, HeaderFollowsThePlySpecAndSizeMatches) {
  const auto pts = sample_points();
  const fs::path p = temp_path("map.ply");
  write_fused_ply(p, pts);
  const std::string file = read_all(p);
  const PlyHeader h = parse_ply_header(file);
  EXPECT_EQ(h.format, "binary_little_endian");
  EXPECT_EQ(h.version, "1.0");
  ASSERT_EQ(h.elements.size(), 1u);
  EXPECT_EQ(h.elements[0].name, "vertex");
  EXPECT_EQ(h.elements[0].count, pts.size());
  const std::vector<std::string> names = {"x",  "y",  "z",  "nx", "ny", "nz", "dx", "dy", "dz",
                                          "azimuth_deg", "inclination_deg", "confidence",
                                          "deviation_deg"};
  ASSERT_EQ(h.elements[0].properties.size(), names.size());
  std::size_t record = 0;
  for (std::size_t i = 0; i < names.size(); ++i) {
    EXPECT_EQ(h.elements[0].properties[i].second, names[i]);
    EXPECT_EQ(h.elements[0].properties[i].first, "float");
    record += type_size(h.elements[0].properties[i].first);
  }
  EXPECT_EQ(record, kPlyRecordBytes);
  ASSERT_EQ(file.size(), h.header_bytes + pts.size() * record);
  // The records decode to the input (x y z in mm).
  for (std::size_t i = 0; i < pts.size(); ++i) {
    float rec[13];
    std::memcpy(rec, file.data() + h.header_bytes + i * record, record);
    EXPECT_FLOAT_EQ(rec[0], pts[i].point.x() * 1e3f);
    EXPECT_FLOAT_EQ(rec[2], pts[i].point.z() * 1e3f);
    EXPECT_FLOAT_EQ(rec[5], 1.f);
    EXPECT_FLOAT_EQ(rec[6], pts[i].direction.x());
    EXPECT_FLOAT_EQ(rec[9], pts[i].azimuth_deg);
    EXPECT_FLOAT_EQ(rec[10], pts[i].inclination_deg);
    EXPECT_FLOAT_EQ(rec[11], pts[i].confidence);
    if (i == 1) {
      EXPECT_TRUE(std::isnan(rec[12]));
    } else {
      EXPECT_FLOAT_EQ(rec[12], pts[i].deviation_deg);
    }
  }
  fs::remove(p);
}

TEST(FusedPlyTest, EmptyMapIsAValidFileAndUnwritablePathThrows) {
  const fs::path p = temp_path("empty.ply");
  write_fused_ply(p, {});
  const std::string file = read_all(p);
  const PlyHeader h = parse_ply_header(file);
  EXPECT_EQ(h.elements.at(0).count, 0u);
  EXPECT_EQ(file.size(), h.header_bytes);
  fs::remove(p);
  EXPECT_THROW(write_fused_ply("/nonexistent-dir/x.ply", {}), std::runtime_error);
}

// A flat 400 × 400 mm square at z = 0 (two faces, CCW from +Z), with voxels every 2 mm: fibre
// azimuth 90° on the left half (x < 0), 0° on the right; deviation 0° left, ≥ max right.
struct Flat {
  geometry::TriangleMesh mesh;
  std::vector<ExportPoint> points;
};

Flat flat_square() {
  Flat f;
  f.mesh = geometry::TriangleMesh(
      {{-0.2f, -0.2f, 0}, {0.2f, -0.2f, 0}, {0.2f, 0.2f, 0}, {-0.2f, 0.2f, 0}},
      {{0, 1, 2}, {0, 2, 3}});
  for (int i = 0; i < 200; ++i) {
    for (int j = 0; j < 200; ++j) {
      ExportPoint p;
      p.point = Eigen::Vector3f(-0.199f + 0.002f * i, -0.199f + 0.002f * j, 0);
      p.azimuth_deg = p.point.x() < 0 ? 90.f : 0.f;
      p.deviation_deg = p.point.x() < 0 ? 0.f : 50.f;
      f.points.push_back(p);
    }
  }
  return f;
}

cv::Vec3b lut(int map, int index) {
  cv::Mat one(1, 1, CV_8UC1, cv::Scalar(index)), out;
  cv::applyColorMap(one, out, map);
  return out.at<cv::Vec3b>(0, 0);
}

void expect_near(const cv::Vec3b& a, const cv::Vec3b& b, int tol, const std::string& what) {
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(a[c], b[c], tol) << what << " channel " << c;
}

TEST(PictureTest, TopViewColoursEachHalfByItsVoxelsWithTheCyclicMap) {
  const Flat f = flat_square();
  PictureConfig cfg;
  cfg.match_distance_m = 0.003;
  const PictureInput in{&f.mesh, f.points, {}};
  const auto views = default_views();
  const cv::Mat img = render_picture(in, PictureLayer::kAzimuth, views[0], cfg);
  ASSERT_EQ(img.cols, cfg.width_px);
  ASSERT_EQ(img.rows, cfg.height_px);
  ASSERT_EQ(img.type(), CV_8UC3);
  // Render area: left of the legend, below the title. The square is centred in it.
  const int legend_w = std::clamp(static_cast<int>(cfg.width_px * 0.16), 96, 220);
  const int cx = (cfg.width_px - legend_w) / 2;
  const int title_h = static_cast<int>(std::lround(std::clamp(cfg.height_px / 800.0 * 0.6, 0.33, 0.9) * 50));
  const int cy = title_h + (cfg.height_px - title_h) / 2;
  // Face-on: shade 1, so colours are the colour map's own. Image +x = part +x (top view).
  expect_near(img.at<cv::Vec3b>(cy, cx - 150), lut(cv::COLORMAP_TWILIGHT, 128), 2, "left (90°)");
  expect_near(img.at<cv::Vec3b>(cy, cx + 150), lut(cv::COLORMAP_TWILIGHT, 0), 2, "right (0°)");
  // Background white in the render-area corner; the legend has a colour bar (non-white pixels).
  EXPECT_EQ(img.at<cv::Vec3b>(title_h + 3, 3), cv::Vec3b(255, 255, 255));
  const cv::Mat legend = img(cv::Rect(cfg.width_px - legend_w, 0, legend_w, cfg.height_px));
  cv::Mat grey;
  cv::cvtColor(legend, grey, cv::COLOR_BGR2GRAY);
  EXPECT_GT(cv::countNonZero(grey < 250), 500);
}

TEST(PictureTest, DeviationAndCoverageLayersAndNoData) {
  const Flat f = flat_square();
  PictureConfig cfg;
  cfg.width_px = 600;
  cfg.height_px = 400;
  cfg.match_distance_m = 0.003;
  const auto top = default_views()[0];
  const int legend_w = std::clamp(static_cast<int>(cfg.width_px * 0.16), 96, 220);
  const int title_h = static_cast<int>(std::lround(std::clamp(cfg.height_px / 800.0 * 0.6, 0.33, 0.9) * 50));
  const int cx = (cfg.width_px - legend_w) / 2, cy = title_h + (cfg.height_px - title_h) / 2;
  const cv::Mat dev = render_picture({&f.mesh, f.points, {}}, PictureLayer::kDeviation, top, cfg);
  expect_near(dev.at<cv::Vec3b>(cy, cx - 70), lut(cv::COLORMAP_VIRIDIS, 0), 2, "deviation 0");
  expect_near(dev.at<cv::Vec3b>(cy, cx + 70), lut(cv::COLORMAP_VIRIDIS, 255), 2, "deviation max");
  // Coverage per face: face 0 (lower right triangle) 0 → red, face 1 (upper left) 1 → green.
  const std::vector<float> cov = {0.f, 1.f};
  const cv::Mat c = render_picture({&f.mesh, f.points, cov}, PictureLayer::kCoverage, top, cfg);
  const cv::Vec3b lower_right = c.at<cv::Vec3b>(cy + 60, cx + 60);  // image y down = part −y
  const cv::Vec3b upper_left = c.at<cv::Vec3b>(cy - 60, cx - 60);
  EXPECT_GT(lower_right[2], 180);
  EXPECT_LT(lower_right[1], 80);
  EXPECT_GT(upper_left[1], 140);
  EXPECT_LT(upper_left[2], 100);
  // No voxels: the part is grey everywhere (and the coverage layer is red: nothing in reach).
  const cv::Mat none = render_picture({&f.mesh, {}, {}}, PictureLayer::kAzimuth, top, cfg);
  expect_near(none.at<cv::Vec3b>(cy, cx - 70), cv::Vec3b(185, 185, 185), 1, "no data");
  expect_near(none.at<cv::Vec3b>(cy, cx + 70), cv::Vec3b(185, 185, 185), 1, "no data");
}

// Longest run of dark pixels in a row of the bottom strip: the scale bar's outline.
int longest_dark_run(const cv::Mat& img, int y0, int y1, int x1) {
  int best = 0;
  for (int y = y0; y < y1; ++y) {
    int run = 0;
    for (int x = 0; x < x1; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      run = (p[0] < 80 && p[1] < 80 && p[2] < 80) ? run + 1 : 0;
      best = std::max(best, run);
    }
  }
  return best;
}

TEST(PictureTest, ScaleBarMatchesThePartSize) {
  const Flat f = flat_square();
  PictureConfig cfg;  // 1200 × 800: the 400 mm square gets a 100 mm bar
  const cv::Mat img = render_picture({&f.mesh, {}, {}}, PictureLayer::kAzimuth, default_views()[0], cfg);
  const int legend_w = std::clamp(static_cast<int>(cfg.width_px * 0.16), 96, 220);
  // Width of the part in pixels: non-white run along the middle row.
  const int cy = cfg.height_px / 2;
  int part = 0;
  for (int x = 0; x < cfg.width_px - legend_w; ++x) {
    if (img.at<cv::Vec3b>(cy, x) != cv::Vec3b(255, 255, 255)) ++part;
  }
  const int bar = longest_dark_run(img, cfg.height_px - 40, cfg.height_px, cfg.width_px - legend_w);
  ASSERT_GT(part, 300);
  EXPECT_NEAR(bar, part * 100.0 / 400.0, 3) << "bar " << bar << " px, part " << part << " px";
}

TEST(PictureTest, WritePicturesWritesEveryLayerAndViewAndRejectsBadInput) {
  const Flat f = flat_square();
  PictureConfig cfg;
  cfg.width_px = 480;
  cfg.height_px = 320;
  const fs::path dir = temp_path("pics");
  const std::vector<PictureLayer> layers = {PictureLayer::kAzimuth, PictureLayer::kDeviation,
                                            PictureLayer::kCoverage};
  const auto views = default_views();
  const auto files = write_pictures(dir, {&f.mesh, f.points, {}}, layers, views, cfg);
  ASSERT_EQ(files.size(), 9u);
  for (const auto& file : files) {
    const cv::Mat m = cv::imread(file.string());
    ASSERT_FALSE(m.empty()) << file;
    EXPECT_EQ(m.cols, 480);
    EXPECT_EQ(m.rows, 320);
  }
  EXPECT_TRUE(fs::exists(dir / "azimuth_oblique_front.png"));
  fs::remove_all(dir);
  const std::vector<float> wrong = {1.f};
  EXPECT_THROW(render_picture({&f.mesh, f.points, wrong}, PictureLayer::kCoverage, views[0], cfg),
               std::invalid_argument);
  EXPECT_THROW(render_picture({nullptr, {}, {}}, PictureLayer::kCoverage, views[0], cfg),
               std::invalid_argument);
  cfg.width_px = 10;
  EXPECT_THROW(render_picture({&f.mesh, {}, {}}, PictureLayer::kAzimuth, views[0], cfg),
               std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::mapping
