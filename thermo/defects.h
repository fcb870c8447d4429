// Where a thermography view lies on the part: foreground, pixel footprints and the surface
// point of every pixel, from the part mesh and the camera pose (SurfaceProjector); defect
// regions measured in pixels and mm² on the mesh; GrabCut foreground when no pose is known.
//
// Footprint of pixel (u, v): its four corners (u ± ½, v ± ½) back-projected onto the mesh (one
// projection of the (W+1) × (H+1) corner grid: the same camera with the principal point moved
// by +½ px), area of the quadrilateral = ½·|d₁ × d₂| (diagonals); 0 when a corner misses the
// part. Foreground: the pixel centre's ray hits the part. The camera's distortion is ignored:
// phase images are expected in the undistorted pinhole image (docs/thermography.md).
//
// Units: m, m² inside (the reports convert to mm²). Thread-compatible: a projector per thread.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

#include "geometry/camera.h"
#include "geometry/pose.h"
#include "mapping/surface_projector.h"

namespace cfrp::thermo {

struct ViewGeometry {
  cv::Mat foreground;    // CV_8UC1, 255 = the pixel's ray hits the part
  cv::Mat footprint_m2;  // CV_32FC1, surface area of the pixel (0: not entirely on the part)
  cv::Mat face;          // CV_32SC1, triangle id at the pixel centre (−1 none)
  cv::Mat point;         // CV_32FC3, part-frame point at the pixel centre (m; NaN none)
};

// Throws std::runtime_error when the projector refuses the pose or camera (status named).
ViewGeometry compute_view_geometry(mapping::SurfaceProjector& projector,
                                   const geometry::PinholeCamera& camera,
                                   const geometry::Pose3& T_part_camera);

// Foreground by GrabCut initialised from `box` (pixels outside are background), on an 8-bit
// image (e.g. the amplitude or the last frame). For cells without a pose or mesh.
cv::Mat grabcut_foreground(const cv::Mat& image8, const cv::Rect& box, int iterations = 3);

struct DefectRegion {
  int label = 0;
  int area_px = 0;
  double area_m2 = 0;           // sum of the footprints of its pixels
  int pixels_without_area = 0;  // pixels with footprint 0 (partly off the part)
  Eigen::Vector3d centroid_part = Eigen::Vector3d::Zero();  // area-weighted, part frame (m)
  std::vector<int> faces;                                   // distinct triangle ids, ascending
  cv::Rect bbox;
};

// Regions of a label image (CV_32SC1, 0 = none, 1..num_regions) measured on the view.
std::vector<DefectRegion> measure_regions(const cv::Mat& labels, int num_regions,
                                          const ViewGeometry& geometry);

// Sum of the footprints under a mask (m²).
double masked_area_m2(const cv::Mat& mask, const cv::Mat& footprint_m2);

}  // namespace cfrp::thermo
