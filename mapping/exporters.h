// Exports of a fused fibre map (docs/reports.md): a binary PLY point cloud and PNG pictures of
// the part coloured by fibre azimuth, deviation from nominal, or coverage.
//
// The exporters take a plain span of ExportPoint (points_from_map() converts a FusionMap), so
// they can be called from tests and tools with any source of voxels.
//
// PLY: binary_little_endian 1.0, one element "vertex" with 13 float32 properties (52 bytes per
// record), in this order: x y z (mm, part frame — the unit of geometry::write_ply, so the cloud
// overlays the mesh PLY), nx ny nz (unit surface normal), dx dy dz (unit fibre axis), azimuth_deg
// ([0, 180)), inclination_deg (view inclination of the best view), confidence ([0, 1]),
// deviation_deg (from nominal; NaN when no nominal field was given).
//
// Pictures: the mesh is rendered with the project's SurfaceProjector from a near-orthographic
// pinhole camera (12° field of view, fitted to the mesh). Each pixel takes the value of the
// nearest fused voxel within match_distance_m (azimuth, deviation) or of its face (coverage
// fraction); pixels with no value are grey. Lambert shading towards the camera, a colour bar
// with labels, a scale bar (mm, valid at the depth of the part's centre) and a title.
// Azimuth uses OpenCV's cyclic COLORMAP_TWILIGHT over [0°, 180°) (axial: 0° and 180° have the
// same colour); deviation uses COLORMAP_VIRIDIS over [0, deviation_max_deg] with the tolerance
// marked; coverage runs red (0) → yellow → green (1).
//
// Thread-compatible free functions; they throw std::runtime_error (file errors) and
// std::invalid_argument (bad config) with clear messages.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <span>
#include <string>
#include <vector>

#include "geometry/mesh.h"

namespace cfrp::mapping {

class FusionMap;

struct ExportPoint {
  Eigen::Vector3f point = Eigen::Vector3f::Zero();      // part frame, m
  Eigen::Vector3f normal = Eigen::Vector3f::UnitZ();    // unit
  Eigen::Vector3f direction = Eigen::Vector3f::UnitX(); // unit fibre axis
  float azimuth_deg = 0;      // [0, 180)
  float inclination_deg = 0;  // view inclination
  float confidence = 0;       // [0, 1]
  float deviation_deg = std::numeric_limits<float>::quiet_NaN();  // NaN: no nominal
  std::int32_t triangle_id = -1;
};

// Every voxel of `map` in for_each_voxel() order; deviation_deg[i] (e.g.
// DeviationReport::voxel_deg) goes to voxel i when given (must then have num_voxels() entries).
std::vector<ExportPoint> points_from_map(const FusionMap& map,
                                         std::span<const float> deviation_deg = {});

constexpr std::size_t kPlyRecordBytes = 52;  // 13 × float32

// Writes the PLY described above. Throws std::runtime_error when the file cannot be written.
void write_fused_ply(const std::filesystem::path& path, std::span<const ExportPoint> points);

enum class PictureLayer { kAzimuth, kDeviation, kCoverage };
const char* to_string(PictureLayer layer);  // "azimuth", "deviation", "coverage"

struct PictureView {
  std::string name;                  // used in file names: "top", "oblique_front", ...
  Eigen::Vector3d towards_camera;    // direction from the part's centre to the camera (part frame)
};
// top (+Z), oblique_front (from −Y, 40° elevation), oblique_back (from +Y, 40° elevation).
std::vector<PictureView> default_views();

struct PictureConfig {
  int width_px = 1200;               // whole picture, legend included
  int height_px = 800;
  int supersample = 2;               // surface rendered at this factor, then averaged
  double match_distance_m = 0.0015;  // nearest voxel farther than this: no data
  double deviation_max_deg = 10;     // top of the deviation colour scale
  double deviation_tolerance_deg = 3;
  std::string title;                 // prefix of the picture title (e.g. the part name)
  std::string projector = "raster";  // make_surface_projector() backend
  std::vector<std::string> validate() const;
};

struct PictureInput {
  const geometry::TriangleMesh* mesh = nullptr;
  std::span<const ExportPoint> points;
  std::span<const float> face_coverage;  // per face [0, 1] (CoverageReport::face_fraction);
                                         // empty: a pixel is covered when a voxel is in reach
};

// One picture (BGR, 8 bit, width_px × height_px).
cv::Mat render_picture(const PictureInput& input, PictureLayer layer, const PictureView& view,
                       const PictureConfig& config = {});

// Renders every layer × view into `dir` as "<layer>_<view>.png" (each view projected once);
// returns the files written.
std::vector<std::filesystem::path> write_pictures(const std::filesystem::path& dir,
                                                  const PictureInput& input,
                                                  std::span<const PictureLayer> layers,
                                                  std::span<const PictureView> views,
                                                  const PictureConfig& config = {});

}  // namespace cfrp::mapping
