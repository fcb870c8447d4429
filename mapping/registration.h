// Model-based registration of N images taken in 6-DoF motion (DESIGN.md §1).
//
// Sliding window: each new frame closes the set of the last N frames. The reference is the frame
// at index N/2 of the set. Every pixel of the reference's (undistorted pinhole) grid is
// back-projected onto the mesh through the surface projector; each 3D point X is then forward-
// projected into every image i of the set with that image's pose and the full (distorted) camera
// model, tested for occlusion against image i's depth buffer (camera Z of X ≤ depth + tolerance)
// and sampled bilinearly. The result is an N-channel virtual image V with a validity mask M
// (valid = seen and sampled inside all N images) and, per pixel, the 3D point, normal and
// triangle id of the reference (the reference's points and normals follow its smoothed pose, see
// RegistrationConfig::pose_smoothing_degree). Each frame is projected once, when it arrives, on
// the set's grid (RegistrationConfig::grid_step_px; its surface buffers serve both as reference
// and as occluder).
//
// Units: metres, pixels. Threading: thread-compatible; one Registration per stage thread.
#pragma once

#include <cstdint>
#include <deque>
#include <memory>
#include <opencv2/core.hpp>
#include <span>
#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "mapping/surface_projector.h"

namespace cfrp::mapping {

struct RegistrationConfig {
  int set_size = 8;                          // N, 5…32
  double occlusion_tolerance_m = 0.001;      // depth test slack
  std::string projector = "raster";          // SurfaceProjector backend
  int border_px = 1;                         // samples closer than this to the image edge: invalid
  // Reported poses carry independent per-frame noise while the sensor moves smoothly: the poses
  // of a set are replaced by a least-squares polynomial of this degree in the frame index
  // (translation, and rotation as a rotation vector relative to the reference), which cuts
  // the noise of each pose by ≈ √((degree + 1) / N). −1: use the reported poses as they are.
  int pose_smoothing_degree = 2;
  // The robot's reported-pose noise (datasheet / measured repeatability of the stream, 1σ per
  // axis): a set whose poses leave larger residuals around the polynomial (the motion is not a
  // polynomial of that degree over the set: fast motion over curved surfaces) is not smoothed
  // (RegisteredSet::poses_smoothed = false).
  double pose_noise_m = 0.05e-3;
  double pose_noise_rad = 0.01 * 3.14159265358979323846 / 180.0;
  // The polynomial is fitted over the poses of the frames ending with the set whose frame ids
  // lie within this many of the newest (the set's N and the ones before it; frame ids are the
  // time axis, so frames the caller dropped leave a gap, not an error; the window restarts after
  // a refused frame or where the ids do not increase):
  // what the registration needs is the set's poses *relative to each other*, and their error
  // after the fit falls with the window's length (for white noise and degree 2, RMS in units of
  // the noise: 0.64 over the 8 frames of the set, 0.35 over 12, 0.19 over 24). If the window's
  // residuals fail the test above (the motion is not that polynomial over the longer span), the
  // set's own N poses are fitted instead, then the reported ones are kept. ≤ set_size: the set
  // only. Longer is not always better: that test lets a bias of about the noise through, and
  // over 20–24 frames at 0.1 m/s on curved parts it does (docs/registration.md).
  int pose_smoothing_window = 12;  // frames, 0…64
  // The virtual image on every k-th pixel of the reference grid (k × k cells), with every image
  // prefiltered on arrival by a k-pixel box (odd k; k + 1 taps with half-weight ends for even k,
  // so it stays centred): each sample averages the cell it stands for. MODELS.md B: the output
  // grid may be coarser than the pixels as long as it stays finer than the fusion voxel, and a
  // cell's average divides the camera noise by ≈ k, as the neighbourhood average of per-pixel
  // fits does, at 1/k² of the fits. grid_step_for_voxel() gives the coarsest step the voxel
  // allows. 1: every pixel, no prefilter.
  int grid_step_px = 1;  // 1…4
  std::vector<std::string> validate() const;
};

// One frame as the synchronizer delivers it.
struct PosedImage {
  cv::Mat image;                  // CV_16UC1 (or CV_32FC1), the camera's distorted image
  geometry::Pose3 T_part_camera;  // at the exposure midpoint
  int led = 0;                    // LED that lit it
  std::uint64_t frame_id = 0;
  bool has_pose = true;           // false: the synchronizer found no pose for it
};

enum class SetStatus {
  kOk,
  kNotEnoughFrames,  // fewer than N frames so far
  kBadImage,         // wrong size or type, or NaN intensities
  kBadPose,          // non-finite or non-rigid pose
  kProjectorError,
  kNotLatestSet,     // resample_latest(): the set is not this window's last register_latest()
};
const char* to_string(SetStatus s);

// The virtual image of one set, row-major over the reference grid; values are pixel-major:
// value(p, i) = values[p * n + i].
struct RegisteredSet {
  int width = 0, height = 0, n = 0;
  // Grid of the set on the reference's pinhole pixels: set pixel (x, y) is reference pixel
  // (step·x + offset, step·y + offset), offset = (step − 1) / 2 (RegistrationConfig::grid_step_px).
  int step = 1;
  std::uint64_t reference_frame_id = 0;
  std::vector<float> values;
  std::vector<std::uint8_t> valid;
  std::vector<std::int32_t> triangle_id;
  std::vector<Eigen::Vector3f> point;   // part frame
  std::vector<Eigen::Vector3f> normal;  // part frame, interpolated vertex normal
  // Per image of the set: pose, LED, frame id (for the estimator's light geometry).
  std::vector<geometry::Pose3> T_part_camera;
  std::vector<int> led;
  std::vector<std::uint64_t> frame_id;
  std::size_t num_valid = 0;
  bool poses_smoothed = false;  // RegistrationConfig::pose_smoothing_degree applied to this set
  // Per image: the shift added to its sample positions (distorted pixels) by
  // Registration::resample_latest(); zero after register_latest().
  std::vector<Eigen::Vector2f> sample_shift_px;

  float value(std::size_t p, int i) const { return values[p * static_cast<std::size_t>(n) + i]; }
  // The reference pinhole pixel that set pixel p stands for.
  Eigen::Vector2i reference_pixel(std::size_t p) const {
    const int off = (step - 1) / 2;
    const auto w = static_cast<std::size_t>(width);
    return {step * static_cast<int>(p % w) + off, step * static_cast<int>(p / w) + off};
  }
};

// The coarsest grid step (RegistrationConfig::grid_step_px, 1…4) whose cell, k pixels seen at
// the stand-off through a camera of focal length fx_px, is no wider than voxel_m.
int grid_step_for_voxel(double voxel_m, double standoff_m, double fx_px);

// Where the registration sampled pixel p of the reference grid in image i (diagnostics and
// evaluation): distorted pixel coordinates, NaN when not sampled.
struct SampleLocations {
  std::vector<Eigen::Vector2f> uv;  // [p * n + i]
};

// Why frames were refused (each refused frame also empties the window, so the N sets that
// would contain it are not produced: sets_lost counts those).
struct RejectionReasons {
  std::uint64_t wrong_size = 0;            // image size differs from the camera's
  std::uint64_t wrong_type = 0;            // not CV_16UC1 / CV_32FC1, or empty
  std::uint64_t non_finite_intensity = 0;  // NaN or ±inf in a float image
  std::uint64_t missing_pose = 0;          // PosedImage::has_pose == false
  std::uint64_t non_finite_pose = 0;       // NaN / inf in the pose
  std::uint64_t non_rigid_pose = 0;        // rotation not orthonormal (tolerance 1e-6) or det ≠ 1
};

struct RegistrationCounters {
  std::uint64_t frames = 0, sets = 0;
  std::uint64_t rejected_bad_image = 0, rejected_bad_pose = 0, rejected_projector = 0;  // totals
  RejectionReasons reasons;
  std::uint64_t sets_lost = 0;  // sets not produced because a frame of theirs was refused
};

class Registration {
 public:
  // Throws std::invalid_argument listing every problem of config or camera.
  Registration(const geometry::TriangleMesh& mesh, const geometry::PinholeCamera& camera,
               const RegistrationConfig& config);
  ~Registration();

  // Adds a frame (projects it once). A rejected frame clears the window (the next set needs N
  // good consecutive frames) and is counted with its reason; never throws. No heap allocation
  // once every slot holds a frame of the camera's size (steady state).
  SetStatus add_frame(const PosedImage& frame);
  // Registers the last N frames into `out` (buffers reused). `where`, if given, receives the
  // sample locations.
  SetStatus register_latest(RegisteredSet& out, SampleLocations* where = nullptr);
  // Samples the set of the last register_latest() again with image i's sample positions moved
  // by shift_px[i] (distorted pixels; out.sample_shift_px is set to them): the refinement of
  // fibre_mapping.h. kNotLatestSet (nothing changed) if `out` is not the set of the last
  // register_latest() of the current window (a planar set, or the window has moved on),
  // kBadPose if a shift is not finite. Never throws; no heap allocation.
  SetStatus resample_latest(RegisteredSet& out, std::span<const Eigen::Vector2f> shift_px,
                            SampleLocations* where = nullptr);
  // Samples and their gradients ∂I_i/∂(u, v) (DN per pixel) of every image of the current window
  // at the set's sample positions (with set.sample_shift_px) of `pixels` (reference grid
  // indices): value / gradient[k n + i] for pixels[k], zero where the sample is not valid.
  // sigma_px = 0: the bilinear sample and the derivative of its cell; > 0: the image smoothed
  // to σ in all (a smooth function of the position, for the refinement's linearisation): the
  // cubic B-spline of the image (1/3 px²) after the grid step's box, with a Gaussian for what
  // σ² still lacks, made once per frame when a set first asks for it. `set` is the last register_latest() / resample_latest() result of the
  // current window (otherwise every sample is left invalid). No heap allocation once sized.
  void sample_subset(const RegisteredSet& set, std::span<const std::int32_t> pixels, float sigma_px,
                     std::vector<float>& value, std::vector<Eigen::Vector2f>& gradient);
  // Sizes sample_subset()'s scratch for subsets of up to max_pixels (no allocation after).
  void reserve_subset(std::size_t max_pixels);
  // The published planar-translation baseline: image i is sampled at the reference pixel
  // shifted by the camera translation relative to the reference, seen on a plane at the median
  // reference depth (no rotation, no parallax, no occlusion test). Same outputs as above.
  SetStatus register_latest_planar(RegisteredSet& out, SampleLocations* where = nullptr);

  const RegistrationCounters& counters() const { return counters_; }
  const RegistrationConfig& config() const { return config_; }

 private:
  struct Slot;
  SetStatus reject(SetStatus status, std::uint64_t& reason);
  // Fills the per-set fields of `out` shared by both methods; returns the set in time order.
  void begin_set(RegisteredSet& out, const Slot** set, SampleLocations* where);
  void window(const Slot** set) const;  // the last N slots in time order
  // Forward projection of the gathered reference points (fp_*) into every image of the set with
  // out.sample_shift_px: values, validity, sample locations.
  void forward_pass(RegisteredSet& out, const Slot* const* set, SampleLocations* where);
  bool smooth_set_poses(std::vector<geometry::Pose3>& poses);
  const geometry::TriangleMesh& mesh_;
  geometry::PinholeCamera camera_;
  geometry::PinholeCamera pinhole_;
  geometry::PinholeCamera grid_;  // the set's grid (pinhole_ scaled by 1 / grid_step_px): each
                                  // frame is projected on it, and its depth buffer tests occlusion
  RegistrationConfig config_;
  std::unique_ptr<SurfaceProjector> projector_;
  std::vector<std::unique_ptr<Slot>> slots_;  // ring of N
  std::size_t next_ = 0, filled_ = 0;
  // Reported poses and frame ids of the last pose_smoothing_window accepted frames (ring), and
  // scratch for their fit (poses oldest first, their frame offsets from the reference).
  std::vector<geometry::Pose3> pose_ring_, pose_window_;
  std::vector<std::uint64_t> pose_ring_id_;
  std::vector<double> pose_window_k_;
  std::size_t pose_next_ = 0, pose_filled_ = 0;
  RegistrationCounters counters_;
  // Forward-projection scratch (structure of arrays over the reference pixels that hit the
  // mesh), reused between sets.
  std::vector<std::int32_t> fp_pixel_, fp_ok_;
  std::vector<float> fp_x_, fp_y_, fp_z_, fp_value_, fp_u_, fp_v_;
  int fp_count_ = 0;
  std::uint64_t fp_reference_frame_id_ = ~std::uint64_t{0};
  // sample_subset(): the subset's points, and per image its unshifted sample positions and
  // tests (image-major), kept for the next call on the same pixels of the same set.
  std::vector<std::int32_t> gr_ok_, sub_pixels_;
  std::vector<float> gr_x_, gr_y_, gr_z_, gr_u_, gr_v_;
  std::vector<geometry::Pose3> sub_poses_;
  std::uint64_t sub_reference_frame_id_ = ~std::uint64_t{0};
  cv::Mat filter_tmp_;  // scratch of the image filters (the grid step's box, the subset's smoothing)
};

}  // namespace cfrp::mapping
