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
// Thread-compatible value type; no allocation after construction.
#pragma once

#include <opencv2/core.hpp>

namespace cfrp::thermo {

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

 private:
  int width_, height_, early_frames_;
  int baseline_frames_ = 0, frames_ = 0;
  cv::Mat baseline_, early_, total_;  // CV_64FC1 sums of the counts
};

}  // namespace cfrp::thermo
