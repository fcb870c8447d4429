// Renders the images of the simulated fibre sensor (MODELS.md A) by ray casting with Embree, and
// the per-pixel ground truth of each frame.
//
// Per pixel (ray through the pixel centre of the *distorted* image, hit point X, shading normal n
// interpolated from vertex normals, view v towards the camera, LED i at P_i, l = (P_i − X)/|·|,
// h = (l + v)/|·|, fibre axis f, coverage c, texture A):
//
//   I = G_i · F_i · [ c · A · ( exp(−(h·f)² / (2σ²)) + k_d · sqrt(1 − (l·f)²) )
//                     + (1 − c) · ρ_m · max(0, n·l) ] + b
//
// with F_i = (r₀/|P_i − X|)² · (cos ε / cos ε₀)^e · cos^k(vignetting) (ε: LED emission angle off
// the optical axis; r₀, ε₀: the nominal LED seen from the on-axis point at the stand-off d₀) and
// G_i the true gain; the specular scale puts a perfectly specular on-axis pixel at the stand-off
// at `peak_fraction` of full scale. c and A are averaged over the pixel's footprint on the surface
// (FibreField::sample_area with diameter sqrt(Ω·t²/cos θ): Ω the pixel's solid angle, t the hit
// distance, θ the view ray's incidence; docs/fibre-field.md "Pixel footprint"); the truth keeps
// the point values. Electrons get shot + read noise (EMVA 1288), are quantised to `bit_depth` and
// clipped. A pixel whose ray misses the part sees only the ambient b.
//
// Thread-compatible; render() uses `threads` worker threads internally (rows handed out in small
// chunks; each row draws its noise from its own stream seeded by (seed, frame index, row)) and is
// deterministic for a given (seed, frame index) whatever the thread count. Primary and shadow rays
// are traced as packets of eight neighbouring pixels.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "sim/fibre_field.h"
#include "sim/ray_caster.h"
#include "sim/sensor.h"

namespace cfrp::sim {

// Ground truth of one frame, row-major per pixel. Hidden: evaluation code only.
struct FrameTruth {
  int width = 0, height = 0;
  std::vector<std::int32_t> face;        // -1: the ray missed the part
  std::vector<Eigen::Vector3f> point;    // part frame, m
  std::vector<Eigen::Vector3f> normal;   // part frame, shading normal
  std::vector<Eigen::Vector3f> fibre;    // part frame, unit fibre axis
  std::vector<float> coverage;           // 1 fibre, 0 resin/gap
};

struct RenderOptions {
  bool noise = true;
  int threads = 2;
  bool want_truth = true;
};

class Renderer {
 public:
  // All three are borrowed and must outlive the renderer.
  Renderer(const RayCaster& caster, const FibreField& field, const Sensor& sensor);

  // Renders frame `frame_index` lit by LED `led` at the true pose T_part_camera. Output: a
  // CV_16UC1 image (values 0 … 2^bit_depth − 1) and, if requested, its truth.
  void render(const geometry::Pose3& T_part_camera, int led, std::uint64_t frame_index,
              const RenderOptions& options, cv::Mat& image, FrameTruth* truth) const;

  // The noise-free signal in electrons (before quantisation) of the surface point X (shading
  // normal n, fibre sample fs: direction, texture, footprint coverage) in the frame lit by `led`
  // at the true pose T_part_camera: the model render() draws its pixels from, without the shadow
  // test. For diagnostics that need the expected image (eval fibre's Cramér–Rao bound).
  double expected_electrons(const geometry::Pose3& T_part_camera, int led,
                            const Eigen::Vector3d& X, const Eigen::Vector3d& n,
                            const FibreSample& fs) const;

 private:
  struct FrameShading;
  void render_rows(const geometry::Pose3& T_part_camera, int led, std::uint64_t frame_index,
                   const RenderOptions& options, int row_begin, int row_end, cv::Mat& image,
                   FrameTruth* truth) const;

  const RayCaster& caster_;
  const FibreField& field_;
  const Sensor& sensor_;
  std::vector<Eigen::Vector3f> rays_camera_;  // unit ray per pixel (distorted image)
  std::vector<double> vignetting_;            // cos^k of each pixel's ray off the optical axis
  std::vector<float> pixel_scale_;            // sqrt(pixel solid angle), rad; 0: no ray
};

}  // namespace cfrp::sim
