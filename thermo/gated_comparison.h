// Comparison of a sequence with its reference in time gates (docs/thermography.md, "The gated
// comparison"): defects found and sized before the lateral diffusion has spread them.
//
// Why: the PPT phase at 0.04 Hz is dominated by the late frames, when the heat reflected by the
// glue has spread sideways by σ = √(2 α t) ≈ 10–14 mm, more than the 12 mm bead; deep defects
// fall under the threshold and the found ones are sized by their blurred core. A gate of frames
// early after the flash sees the same interface with a blur of 2–4 mm.
//
// Input: the gate images of A and R (HeatIndexAccumulator::set_gates / gate_results, the same
// gates for both) and each gate's mean time after the flash. h_g = mean ΔT over the gate / mean
// ΔT over the first frames, so flash energy and emissivity cancel. Per gate g:
//
//   D_g = log h_A,g − log h_R,g        (a defect changes the heat its interface sends back)
//   E_g = D_g − (k0 + k1 · log h_R,g + k2 · ∂ log h_R / ∂ log t)
//                                      (robust fit over the view, 3σ trimmed: a skin thicker
//                                       by a factor s responds like R at t / s², k2 ≈ −2 (s−1);
//                                       k0, k1: an offset and a scale of the contrast. That is
//                                       the part, not a defect)
//   n_g = 1.4826 · MAD of E_g          (the noise, over the view)
//   C_g = R's own bead contrast: of log h_R less its Gaussian neighbourhood (σ bead_scale_px:
//         the glue, which reflects less heat, is a trough), the median − the 2nd percentile
//         (from the gates alone: no phase segmentation or polarity enters)
//
// Detection, at the gate g_d where R's bead is best seen (C_g / n_g largest): the connected
// regions of |E| ≥ max(detect_snr · n, detect_contrast · C) with ≥ min_region_px pixels.
// Sizing, per region: the earliest gate ≤ g_d where the region's peak |E| is at least
// size_onset × its peak at g_d and detect_snr × that gate's noise (the signal is there, the blur
// is the smallest). There the region is the pixels connected to its peak with |E| (its sign) ≥
// size_fraction × the largest |E| within local_px, and ≥ local_floor × the region's plateau
// (the upper quartile of its half-maximum region): the half-maximum rule, which puts the edge of
// a blurred step at the step, applied locally so that a defect whose signal changes along it
// (width, depth, pores) keeps its weaker end.
//
// The sizing's fractions are of the change in h that E stands for (exp(E) − 1, or 1 − exp(E)
// for less heat): the lateral diffusion blurs h, not log h, so a blurred edge lies at the half
// level of h.
//
// Sizing against R's bead (bead_relative, the default). R's bead is outlined once per reference
// view from its own gates (GatedReference::bead: per pixel, at the earliest gate where its
// valley is established, a first outline below half of the valley's depth or below the half
// level between the floor and its own side's rim; then its edges by a fit of the blurred band
// on each chord across it, bead_profile.h; `across`: the unit normal across it). Then, by the
// sign of E:
//   less glue (missing, thin, porous: E > 0) lies in the bead and fills its width; where at
//     least half of the half-maximum region lies on the bead, only its extent along the bead is
//     measured: per bead pixel the largest E on its chord across the bead, then the same local
//     half-maximum rule on these chord maxima, over the bead's whole width (the parts at the
//     peak and wherever they meet the detected region; the gaps of up to about the local
//     maximum's radius between the parts of the stretch's level, closed). A porous stretch's
//     signal follows its pores; its chord maxima follow the stretch.
//   The local maximum's radius follows the sizing gate's blur (GatedReference::blur_px, measured
//     on R's bead edges): at least twice it, so that at a blurred step's edge it reaches the
//     plateau. A missing stretch that runs out of the image (its plateau beyond the edge) ends
//     where a blurred step of that blur, fitted to its chord maxima along the bead, puts it.
//     A missing stretch in view (fit_missing_ends) ends where a blurred box fitted to its chord
//     maxima along the bead puts its ends, with the blur along the bead fitted as well (the
//     lateral diffusion of a fibre composite is not the same along the bead as across it) and a
//     plateau that may slope; on a straight piece of bead (the normal within 15°) whose box holds
//     the signal's fall on both sides. A stretch a few blurs long does not reach its plateau,
//     and half of its local maximum put its ends too far out.
//   more glue (excess: E < 0) lies beside the bead; its part on the bead is what the blur
//     spilled there, and a symmetric blur spills as much outwards: the region is its part off
//     the bead less that many pixels, taken from its outer side (farthest from the bead).
// A's own bead (fit_a_bands, the default). The bead's width differs from part to part (about
// the same path: the dispenser's), so a defect sized against R's bead takes R's width for A's.
// Where A's bead still shows (excess glue beside it, thin or porous glue in it), the band of
// the blurred bead (bead_profile.h) is fitted on the same chords across it in A and in R, at
// the gate up to the sizing gate where R's fitted band agrees best with R's outline:
//   excess: A's band is its bead and the strip. The strip begins as far beyond R's edge as A's
//     edge on the other side lies beyond R's there, and ends at A's band's edge: both from the
//     medians over the strip's chords, the strip is then painted at those distances from R's
//     (smoothed) edge, over its extent along the bead;
//   less glue: where A still shows a band in the stretch (thin or porous glue: A's band at
//     least 0.3 as deep as R's, over the median chord), each side of the stretch moves to A's
//     edge (the median of b_A − b_R over that side's chords). Under a missing stretch A has
//     air, no band: it keeps R's width.
//
// The statistics and the detection run on images reduced by work_scale (area average; a small
// pixel is valid only where all its full-size pixels are); the sizing runs at the full size in
// each region's box (bilinear up-sampling of E).
//
// Thread-safe free functions. R's side (its logs, their time derivative, its bead trough) can be
// prepared once per reference view (prepare_gated_reference) and compared with many images.
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "thermo/heat_index.h"
#include "thermo/segmentation.h"

namespace cfrp::thermo {

// Pixel sizes are of the full-size image.
struct GatedComparisonConfig {
  double smoothing_px = 1.5;     // Gaussian σ on E
  double detect_snr = 8.0;       // detection: |E| ≥ this × n (and sizing gate: peak ≥ this × n)
  double detect_contrast = 0.2;  //   and |E| ≥ this × C (the bead's own contrast)
  double size_onset = 0.25;      // sizing gate: peak ≥ this × the peak at the detection gate, (0, 1]
  double size_fraction = 0.5;    // sizing: fraction of the local maximum, (0, 1]
  int local_px = 12;             // radius of the local maximum (0: the region's plateau); with
                                 // bead_relative, twice R's bead-edge blur at the sizing gate
                                 // where that is more
  double bead_scale_px = 40;     // σ of the neighbourhood for R's bead contrast C
  double missing_contrast = 0.75;  // kind: missing glue where the peak ≥ this × C (air: ≈ C,
                                  // thin glue ≈ ½ C)
  double local_floor = 0.25;     // never where |E| < this × the region's plateau, [0, 1]
  int min_region_px = 30;        // regions smaller than this (detected or sized) are dropped
  int work_scale = 2;            // statistics and detection at 1/this of the size (1, 2, 4)
  bool bead_relative = true;     // size against R's bead (bead_from_gates): see above
  bool fit_missing_ends = true;  // with bead_relative: a missing stretch's ends by a fit of a
                                 // blurred box along the bead, its blur there fitted too
  bool fit_a_bands = true;       // with bead_relative: excess strips and thin or porous stretches
                                 // sized to A's own bead, by band fits on chords in A and R
  std::vector<std::string> validate() const;
};

// The gates of the comparison: log-spaced (log_spaced_gates) from first_s, each `ratio` times
// longer, `count` of them. The defaults reach 0.2 · 1.5¹¹ = 17 s: a bead under 1.5 mm of skin
// shows at L²/α ≈ 5.6 s.
struct GateSpec {
  double first_s = 0.2, ratio = 1.5;
  int count = 11;
  std::vector<std::string> validate() const;
  // The gates at frame period dt and their mean times after the flash.
  std::vector<TimeGate> gates(double dt_s) const;
  std::vector<double> mean_times_s(double dt_s) const;
};

// Which comparison a scan runs: the published one of PPT phase images (segmentation.h,
// compare_with_reference) or the gated one (compare_gated).
enum class ComparisonMethod { kPhase, kGated };
const char* to_string(ComparisonMethod m);  // "phase", "gated"

// What the comparison saw (for the evaluation and the logs).
struct GatedDiagnostics {
  int detection_gate = -1;
  std::vector<double> noise, contrast, k0, k1, k2;  // per gate
  // Per detected region (in detection order): peak |E| / C and / n at the detection gate, the
  // sizing gate, the pixels it was sized to and its peak there (full-size pixel).
  struct Region {
    double peak_over_contrast = 0, peak_over_noise = 0;
    int sizing_gate = -1, area_px = 0;
    cv::Point peak;
  };
  std::vector<Region> regions;
};

// The defect regions of A against R. `gates_a`, `gates_r`: CV_32FC1 gate images of the image
// size (0 = not heated; an empty image: a gate not recorded, skipped); `gate_times`: > 0, one
// per gate; `glue_a`, `glue_r`: the glue masks (segment_glue of the phase images: for
// union_mask only). The result
// fills Comparison::defect_mask, labels, num_regions, union_mask (glue_a ∪ glue_r ∩ foreground,
// for the metrics and classify_regions) and difference (128 + 100 · E / C at the detection
// gate, 8-bit, for pictures) and region_kinds (from the sign of E: less reflected heat than R is
// excess glue; more is missing glue where its peak reaches missing_contrast · C, else thin or
// porous). Throws std::invalid_argument for an invalid config, mismatched
// images or gate counts.
// R's side of the comparison at config.work_scale (value type).
struct GatedReference {
  cv::Size size;        // of the full-size gate images (empty: no gate recorded)
  int work_scale = 0;
  std::vector<double> times;  // each gate's mean time after the flash (s)
  cv::Mat heated;       // CV_8UC1 full size: h_R > 0
  std::vector<cv::Mat> log_h, log_h_dt, trough;  // per gate, reduced (empty: not recorded)
  cv::Mat bead;    // CV_8UC1 full size: R's glue bead, from its gates (bead_from_gates)
  cv::Mat across;  // CV_32FC2 full size: the unit normal across the bead
  std::vector<double> blur_px;  // per gate: the blur σ of the bead's edge (full-size px; 0: unknown)
};
// Throws std::invalid_argument for an invalid config, mismatched images or gate times.
GatedReference prepare_gated_reference(const std::vector<cv::Mat>& gates_r,
                                      const std::vector<double>& gate_times,
                                      const GatedComparisonConfig& config = {});

Comparison compare_gated(const std::vector<cv::Mat>& gates_a, const GatedReference& reference,
                         const cv::Mat& foreground, const cv::Mat& glue_a, const cv::Mat& glue_r,
                         const GatedComparisonConfig& config = {},
                         GatedDiagnostics* diagnostics = nullptr);
// The same, preparing R's side here.
Comparison compare_gated(const std::vector<cv::Mat>& gates_a, const std::vector<cv::Mat>& gates_r,
                         const std::vector<double>& gate_times, const cv::Mat& foreground, const cv::Mat& glue_a, const cv::Mat& glue_r,
                         const GatedComparisonConfig& config = {},
                         GatedDiagnostics* diagnostics = nullptr);

}  // namespace cfrp::thermo
