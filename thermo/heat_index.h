// The reflected-heat index of an IR sequence: how much of the flash's heat an interface under
// the skin sends back, per pixel, independent of the flash energy and the emissivity.
//
//   h = mean ΔT over the frames after the flash / mean ΔT over the first `early_frames` of them,
//   ΔT = counts − the mean of the frames before the flash.
//
// Without an interface T ∝ 1/√t and h depends only on the timing; an interface that reflects
// more (air, a gap, thin glue: Γ nearer 1) raises the late frames and h, a glue bond (small Γ)
// lowers it. Multiplicative factors (flash energy, emissivity) cancel in the ratio, the offset
// and fixed pattern in ΔT. The early frames (default 6: 0.1 s at 60 Hz) come before the
// interface shows under 0.5 mm of CFRP skin (L²/α ≈ 0.6 s).
//
// Why the comparison needs it (segmentation.h, ComparisonConfig::heat_test): a defect's extra or
// missing reflected heat spreads sideways with its own sign, so the index of A − R has one sign
// over a defect and around it, while the PPT phase difference turns over around it (the heat
// reaches the neighbours late): the phase's ring is told from the defect by the two signs.
//
// Time gates (set_gates): the same ratio over a window of frames only, one image per gate:
//   h_g = mean ΔT over the gate's frames / mean ΔT over the first `early_frames`.
// Early gates see the interface before the lateral diffusion has spread its signal (σ² ≈ 2α t),
// late gates see deeper interfaces (docs/thermography.md, "Time-gated sizing").
//
// Thread-compatible value type; no allocation after construction (and set_gates).
#pragma once

#include <opencv2/core.hpp>
#include <vector>

namespace cfrp::thermo {

// The frames first … last after the flash (1-based: frame k is at t = k·Δt; inclusive).
struct TimeGate {
  int first = 1, last = 1;
  bool operator==(const TimeGate&) const = default;
};

// `count` consecutive gates, the first starting at first_s after the flash, each `ratio` times
// longer than the one before (log-spaced: the interface of depth L shows at t ≈ L²/α), at the
// frame period dt; gates shorter than a frame are widened to one frame. Empty for count < 1 or
// non-positive arguments.
std::vector<TimeGate> log_spaced_gates(double first_s, double ratio, int count, double dt_s);
// Each gate's mean time after the flash, (first + last) / 2 · dt.
std::vector<double> mean_times_s(const std::vector<TimeGate>& gates, double dt_s);

class HeatIndexAccumulator {
 public:
  // Throws std::invalid_argument for a non-positive size or early_frames < 1.
  HeatIndexAccumulator(int width, int height, int early_frames = 6);

  // A frame before the flash (CV_16UC1 of the size; any row stride). false (and nothing
  // changed) for a frame of the wrong size or type.
  bool add_baseline(const cv::Mat& frame);
  // The next frame after the flash (the same frames the PPT takes), in order.
  bool add_frame(const cv::Mat& frame);

  int baseline_frames() const { return baseline_frames_; }
  int frames() const { return frames_; }
  int early_frames() const { return early_frames_; }
  // At least one baseline frame and more frames after the flash than early_frames.
  bool ready() const { return baseline_frames_ > 0 && frames_ > early_frames_; }
  // h per pixel (CV_32FC1; 0 where the early ΔT is under one count: not heated); empty when not
  // ready().
  cv::Mat result() const;
  // Starts a new sequence (keeps the buffers).
  void reset();

  // Replaces the gates (and their sums: call before the first frame of a sequence).
  void set_gates(const std::vector<TimeGate>& gates);
  const std::vector<TimeGate>& gates() const { return gates_; }
  // h_g per gate (CV_32FC1, 0 where not heated as in result()); an empty image for a gate whose
  // frames have not all been added; empty when not ready().
  std::vector<cv::Mat> gate_results() const;

 private:
  cv::Mat ratio(const cv::Mat& sum, int n) const;

  int width_, height_, early_frames_;
  int baseline_frames_ = 0, frames_ = 0;
  cv::Mat baseline_, early_, total_;  // CV_64FC1 sums of the counts
  std::vector<TimeGate> gates_;
  std::vector<cv::Mat> gate_sums_;  // CV_64FC1 per gate
};

}  // namespace cfrp::thermo
