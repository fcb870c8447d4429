// Pulsed phase thermography (MODELS.md D): the phase of the temporal Fourier transform of an IR
// sequence at one or a few chosen frequencies, per pixel.
//
//   F_n = Δt · Σ_{k=0}^{N-1} T_k · e^{−j2πkn/N},   φ_n = atan2(Im F_n, Re F_n),   f_n = n/(N·Δt)
//
// T_k are the frames first_frame … first_frame + N − 1 of the sequence (truncation: the frames
// before the flash and the flash frame itself are left out; N fixes the frequency grid). A
// requested frequency f is evaluated at the nearest bin n = round(f·N·Δt), 1 ≤ n < N/2; the
// result reports the bin frequencies actually used. Phase is insensitive to multiplicative
// factors (heating non-uniformity, emissivity) and, for n ≥ 1, to a constant offset: raw 16-bit
// counts are used as they are.
//
// Methods: kDirect (default) accumulates Re/Im per pixel in float with precomputed twiddles,
// frame by frame (a streaming pass, nothing stored but 2 floats per pixel and bin); kGoertzel
// runs the Goertzel recursion per pixel in double (same bins, same result to ~1e-6 rad; float
// Goertzel is not offered: at n/N ≈ 1e-3 its recursion loses ~N² in precision); kFft takes the
// full FFT of each pixel's series (cv::dft, rows of pixels at a time) and needs the whole
// sequence in memory (compute_ppt only).
//
// Threading: PptAccumulator is thread-compatible; internally it splits each frame's rows over
// `threads` threads (the caller's and threads − 1 workers it owns). compute_ppt is a free
// function; it runs its own threads.
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <span>
#include <string>
#include <vector>

namespace cfrp::thermo {

enum class PptMethod { kDirect, kGoertzel, kFft };
const char* to_string(PptMethod method);
// "direct", "goertzel", "fft"; throws std::invalid_argument otherwise.
PptMethod parse_ppt_method(const std::string& name);

struct PptConfig {
  double frame_period_s = 1.0 / 60.0;  // Δt
  int first_frame = 0;                 // index of the first frame used (truncation)
  int num_frames = 1500;               // N (with Δt = 1/60 s: 25 s, f_1 = 0.04 Hz)
  std::vector<double> frequencies_hz = {0.04};
  PptMethod method = PptMethod::kDirect;
  int threads = 2;  // 1 … 64
  // Every violation, one message each (empty = valid).
  std::vector<std::string> validate() const;
  // The bin n of each requested frequency (validate() first).
  std::vector<int> bins() const;
};

struct PptResult {
  std::vector<int> bins;
  std::vector<double> frequencies_hz;  // n / (N Δt) of each bin
  std::vector<cv::Mat> phase;          // CV_32FC1, rad in (−π, π], one per bin
  std::vector<cv::Mat> amplitude;      // CV_32FC1, |F_n| (counts · s)
};

// Streaming PPT: feed the frames of one sequence in order; frames outside
// [first_frame, first_frame + N) are counted and skipped. kDirect or kGoertzel only.
class PptAccumulator {
 public:
  // Throws std::invalid_argument for an invalid config, kFft, or a non-positive image size.
  PptAccumulator(const PptConfig& config, int width, int height);
  ~PptAccumulator();
  PptAccumulator(const PptAccumulator&) = delete;
  PptAccumulator& operator=(const PptAccumulator&) = delete;

  // Adds the next frame of the sequence (CV_16UC1, width × height, any row stride). Returns
  // false (and changes nothing) for a frame of the wrong size or type.
  bool add_frame(const cv::Mat& frame);
  int frames_seen() const { return frames_seen_; }
  int frames_used() const { return frames_used_; }
  bool complete() const;  // all N frames accumulated
  // Phase and amplitude of the frames accumulated so far (normally: complete() is true).
  PptResult result() const;
  // Starts a new sequence (keeps the buffers).
  void reset();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int frames_seen_ = 0;
  int frames_used_ = 0;
};

// PPT of a whole sequence in memory (any method). Throws std::invalid_argument for an invalid
// config, frames of different size or type, or fewer than first_frame + N frames.
PptResult compute_ppt(std::span<const cv::Mat> frames, const PptConfig& config);

// Index of the flash frame: the first frame whose mean rises by more than `min_rise` counts over
// the previous frame's, with the largest rise among the first `search_frames`. −1 if none.
int find_flash_frame(std::span<const cv::Mat> frames, double min_rise = 100.0,
                     int search_frames = 50);

}  // namespace cfrp::thermo
