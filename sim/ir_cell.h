// The simulated IR cell (issue 8, MODELS.md C): a side-blade-like part with a glue bead in its
// bonded flange, defects in the glue, a flash, and an IR camera at 17 viewpoints along the
// perimeter, rendering 16-bit sequences and the hidden ground truth.
//
// Part (part frame: X along the length, Y across, Z up, bottom at Z = 0): a rounded rectangle
// length × width with corner radius r; a flange band of flange_width along the outline at height
// flange_top, a body raised by body_height behind a smooth ramp, the whole bent up by bend at the
// ends; a closed mesh (top grid, bottom, walls). The glue bead follows the flange centre line (an
// inset rounded rectangle at bead_inset from the outline; s = arc length along it, n = signed
// offset from it, outward positive): centre c(s), width w(s) (smooth variation), under an outer
// skin of thickness L(x, y) in [0.5, 1.5] mm. Where glue is, the skin's interface has Γ_glue;
// elsewhere (flange outside the bead, body) air, Γ_air; thin glue Γ_thin; pores are air.
//
// Thermal model per surface point: T(t) = ε·Q/(e√(πt))·(1 + g(t)), g the blurred interface term
// 2ΣΓⁿexp(−n²L²/(αt)) — computed on a 1 mm texture of the part's XY domain (area fractions of
// glue/thin/air per texel from 4×4 sub-samples), blurred with a Gaussian of σ_x,y(t) =
// √(2 α_x,y t) (lateral diffusion, anisotropic) at `keyframes` log-spaced times and interpolated
// in log t between them; 1/√(πt) is replaced by its average over the flash duration. Per view:
// Q(u, v) non-uniform (smooth random field, radial falloff, cos of the incidence), ε a per-part
// texture (mean ε₀, multiplicative noise), sensor noise σ (mK, white, Gaussian) and a fixed
// offset pattern; counts = offset + ΔT / (K per count), 16 bit. Frames: pre_flash_frames of
// ambient, one saturated flash frame, then frames at t = kΔt, k = 1 … frames_after_flash.
// Sequence cost is one multiply-add per pixel and frame plus the noise (a table), so 1500 frames
// of 640 × 512 take about a second.
//
// Truth (evaluation only): per pixel, defect mask (the area whose glue state differs from the
// nominal bead), glue mask, foreground, and the surface area of the pixel's footprint (its four
// corners ray-cast onto the mesh, Embree — independent of thermo's projector).
//
// Thread-compatible. IrCell is const after construction; IrViewRenderer is per view and owns
// its buffers; render_frame uses `threads` threads.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "sim/ray_caster.h"

namespace cfrp::sim {

struct BladeConfig {
  double length_m = 1.2, width_m = 0.30, corner_radius_m = 0.06;
  double flange_width_m = 0.045;  // flat band along the outline
  double ramp_m = 0.03;           // flange → body
  double flange_top_m = 0.006;    // z of the flange surface at the centre
  double body_height_m = 0.025;   // body above the flange
  double bend_m = 0.015;          // z rise at the two ends (longitudinal curvature)
  double grid_m = 0.005;          // mesh spacing
};

struct GlueConfig {
  double bead_inset_m = 0.022;       // bead centre line from the outline
  double width_m = 0.012;            // nominal bead width
  double width_variation_m = 0.003;  // ± along the bead (same for every part: the dispenser)
  double meander_m = 0.0015;         // ± lateral wander of the bead centre
  double part_variation_m = 0.0004;  // part-to-part width noise (σ, smooth)
  double depth_min_m = 0.5e-3, depth_max_m = 1.5e-3;  // skin thickness over the interface
  double effusivity = 1000.0;                         // CFRP skin e, W s^½ /(m² K)
  double diffusivity_z_m2_s = 0.4e-6;
  double lateral_x_m2_s = 4e-6, lateral_y_m2_s = 2e-6;  // in-plane diffusivities
  double gamma_glue = 0.25, gamma_air = 0.98, gamma_thin = 0.6;
};

enum class GlueDefectType { kMissing, kThin, kExcess, kPorosity };
const char* to_string(GlueDefectType type);

struct GlueDefect {
  GlueDefectType type = GlueDefectType::kMissing;
  double s_m = 0;                                       // start along the bead centre line
  double length_m = 0.03;                               // along the bead
  double extra_m = 0.006;                               // kExcess: how far beyond the bead edge
  int side = 1;                                         // kExcess: +1 outward, −1 inward
  double pore_radius_m = 0.8e-3, void_fraction = 0.35;  // kPorosity
  std::uint64_t seed = 1;                               // kPorosity: pore layout
};

struct IrCameraConfig {
  int width = 640, height = 512;
  double fx = 800, fy = 800;  // px (no distortion)
  double fps = 60;
  int pre_flash_frames = 5;
  int frames_after_flash = 1500;
  double noise_mk = 50;       // temporal noise σ (NETD-like), mK
  double k_per_count = 1e-3;  // 1 mK per count
  double offset_counts = 8000;
  double fixed_pattern_counts = 20;  // σ of a per-pixel constant offset
};

struct FlashConfig {
  double q_j_m2 = 8000;         // absorbed energy at the centre of the view
  double duration_s = 0.003;    // square pulse
  double nonuniformity = 0.12;  // σ of a smooth multiplicative field
  double falloff = 0.25;        // 1 − falloff·r² at the image corners (r = 1)
  double emissivity = 0.92, emissivity_noise = 0.03;
};

struct IrCellConfig {
  BladeConfig blade;
  GlueConfig glue;
  IrCameraConfig camera;
  FlashConfig flash;
  int views = 17;
  double standoff_m = 0.30;
  double pose_noise_m = 0.05e-3, pose_noise_rad = 0.01 * 3.14159265358979 / 180;
  int keyframes = 32;
  double texel_m = 1e-3;
  int threads = 2;
  std::vector<std::string> validate() const;
};

// One physical part: its glue bead, defects, emissivity and the keyframe textures of g(t).
struct IrPart {
  std::vector<GlueDefect> defects;  // empty: the defect-free reference
  std::uint64_t seed = 0;
  struct Textures;
  std::shared_ptr<const Textures> textures;  // built by IrCell::make_part
};

// Truth of one rendered view (evaluation code only).
struct IrViewTruth {
  cv::Mat foreground;           // CV_8UC1 255 = the ray hits the part
  cv::Mat glue;                 // CV_8UC1 255 = glue under the pixel centre
  cv::Mat defect;               // CV_8UC1 255 = defect (glue state differs from the nominal bead)
  cv::Mat defect_label;         // CV_16UC1 index into IrPart::defects + 1 (0 = no defect)
  cv::Mat footprint_m2;         // CV_32FC1 surface area of the pixel (0 = not fully on the part)
  cv::Mat skin_depth_m;         // CV_32FC1 skin thickness L over the interface (0 = background)
  std::vector<int> defect_ids;  // indices into IrPart::defects seen in the view
};

class IrCell {
 public:
  // Throws std::invalid_argument listing every problem of `config`.
  explicit IrCell(const IrCellConfig& config);
  ~IrCell();

  const IrCellConfig& config() const { return config_; }
  const geometry::TriangleMesh& mesh() const { return mesh_; }
  geometry::PinholeCamera camera() const;
  double perimeter_m() const;  // of the bead centre line
  // True and reported (true + robot noise of the `seed`) viewpoint `i` of `config.views`.
  geometry::Pose3 view_pose(int i) const;
  geometry::Pose3 reported_view_pose(int i, std::uint64_t seed) const;

  // A part with the given defects (seed: part-to-part variation, emissivity, pores).
  IrPart make_part(std::uint64_t seed, std::vector<GlueDefect> defects) const;
  // `count` random defects of all four kinds spread along the bead.
  std::vector<GlueDefect> random_defects(std::uint64_t seed, int count) const;

  // (s, n) of a point in the part's XY plane: arc length along the bead centre line and the
  // signed offset from it (outward positive).
  Eigen::Vector2d perimeter_coords(double x, double y) const;
  double surface_z(double x, double y) const;

 private:
  friend class IrViewRenderer;
  IrCellConfig config_;
  geometry::TriangleMesh mesh_;
  std::unique_ptr<RayCaster> caster_;
};

class IrViewRenderer {
 public:
  // Ray casts view `view` (true pose + the robot noise of `seed`... the true pose is the nominal
  // one; the noise is in reported_view_pose) of `part` and prepares the per-pixel model.
  IrViewRenderer(const IrCell& cell, const IrPart& part, int view, std::uint64_t seed);
  ~IrViewRenderer();

  int num_frames() const;  // pre-flash + flash + frames after the flash
  int flash_frame() const;
  // Frame k (CV_16UC1; `out` is reused).
  void render_frame(int k, cv::Mat& out) const;
  // Every frame, each as row-major 16-bit pixels (the form a GvCameraServer serves).
  std::vector<std::vector<std::uint16_t>> render_all() const;
  const IrViewTruth& truth() const { return truth_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  IrViewTruth truth_;
};

}  // namespace cfrp::sim
