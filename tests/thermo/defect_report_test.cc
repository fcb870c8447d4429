// The defect report (thermo/defect_report.h) on a box-shaped part: one defect on its top face and
// one on its +Y side. The top picture is always written; a side's picture only when a defect
// face is seen from there, and each picture shows the defect faces it sees in red.
#include "thermo/defect_report.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <string>
#include <vector>

namespace cfrp::thermo {
namespace {

namespace fs = std::filesystem;

// A 0.4 × 0.1 × 0.05 m box, two triangles per side, wound outwards; `top` and `back` get the
// face ids of its +Z and +Y sides.
geometry::TriangleMesh box(std::vector<int>& top, std::vector<int>& back) {
  const float x = 0.4f, y = 0.1f, z = 0.05f;
  std::vector<Eigen::Vector3f> v = {{0, 0, 0}, {x, 0, 0}, {x, y, 0}, {0, y, 0},
                                    {0, 0, z}, {x, 0, z}, {x, y, z}, {0, y, z}};
  std::vector<Eigen::Vector3i> f = {
      {0, 2, 1}, {0, 3, 2},  // −Z
      {4, 5, 6}, {4, 6, 7},  // +Z
      {0, 1, 5}, {0, 5, 4},  // −Y
      {3, 7, 6}, {3, 6, 2},  // +Y
      {0, 4, 7}, {0, 7, 3},  // −X
      {1, 2, 6}, {1, 6, 5},  // +X
  };
  top = {2, 3};
  back = {6, 7};
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

// Pixels of the defect red (BGR: red well above green and blue).
int red_pixels(const fs::path& png) {
  const cv::Mat img = cv::imread(png.string());
  int n = 0;
  for (int r = 0; r < img.rows; ++r) {
    for (int c = 0; c < img.cols; ++c) {
      const cv::Vec3b p = img.at<cv::Vec3b>(r, c);
      n += p[2] > 120 && p[1] < 60 && p[0] < 60;
    }
  }
  return n;
}

TEST(DefectReport, TopViewAlwaysAndEverySideThatSeesADefect) {
  std::vector<int> top, back;
  const geometry::TriangleMesh mesh = box(top, back);
  auto projector = mapping::make_surface_projector("raster", mesh);
  std::vector<ReportedDefect> defects(2);
  defects[0].viewpoint = 0, defects[0].index = 0, defects[0].kind = "missing_glue";
  defects[0].region.faces = {top[0]};
  defects[0].region.area_m2 = 2e-4;
  defects[0].region.centroid_part = {0.3, 0.03, 0.05};
  defects[1].viewpoint = 3, defects[1].index = 1, defects[1].kind = "excess_glue";
  defects[1].region.faces = {back[0], back[1]};
  defects[1].region.area_m2 = 5e-4;
  defects[1].region.centroid_part = {0.1, 0.1, 0.025};
  const fs::path dir = fs::path(::testing::TempDir()) / "defect_report_test";
  fs::remove_all(dir);
  const auto written = write_defect_report(dir, "scan-7", "box", mesh, *projector, defects, 800);
  std::set<std::string> names;
  for (const auto& p : written) names.insert(p.filename().string());
  EXPECT_EQ(names, (std::set<std::string>{"defects.json", "defects_top.png", "defects_back.png"}));
  ASSERT_EQ(written.front().filename(), "defects.json");
  // Top: the top face's half (one of its two triangles) is red; the +Y side is edge-on.
  const int top_red = red_pixels(dir / "defects_top.png");
  EXPECT_GT(top_red, 1000);
  // Back (from +Y): the whole +Y side is red, and it is the side's whole area in the picture.
  const int back_red = red_pixels(dir / "defects_back.png");
  EXPECT_GT(back_red, 1000);
  const cv::Mat back_img = cv::imread((dir / "defects_back.png").string());
  EXPECT_EQ(back_img.cols, 800);
  // The +Y side is 0.4 × 0.05 m, the top 0.4 × 0.1 m with one of its two triangles red: equal
  // areas, equal scales (both pictures 800 px for the 0.4 m length).
  EXPECT_NEAR(back_red, top_red, 0.1 * top_red);
  std::ifstream in(dir / "defects.json");
  const auto j = nlohmann::json::parse(in);
  ASSERT_EQ(j["defects"].size(), 2u);
  EXPECT_EQ(j["defects"][1]["kind"], "excess_glue");
  EXPECT_NEAR(j["total_area_mm2"].get<double>(), 700.0, 1e-9);
  // No defect: the top view only.
  const auto none = write_defect_report(dir / "none", "scan-8", "box", mesh, *projector, {}, 400);
  ASSERT_EQ(none.size(), 2u);
  EXPECT_EQ(none[1].filename(), "defects_top.png");
  EXPECT_EQ(red_pixels(none[1]), 0);
}

}  // namespace
}  // namespace cfrp::thermo
