// Glue segmentation of a PPT phase image and comparison with a defect-free reference
// (MODELS.md E, the published method and defaults).
//
//   phase → 8-bit O:  O = level + s·gain·(φ − median_foreground(φ)), s = −1 when `invert`. The
//                     glue must come out dark and the flat air-backed skin (the majority, at
//                     the median) above the threshold 180. At 0.04 Hz (bin 1 of a 25 s
//                     sequence) the glue lags less than the air-backed skin in 12 of the 17
//                     simulated viewpoints, so the default inverts (less lag → darker); the
//                     sign depends on the bin and the depth: choose_frequency
//                     (frequency_choice.h) gives it per viewpoint from the reference
//   glue mask:        median filter (aperture 13) → unsharp mask: B = Gaussian of O (kernel
//                     99 px, σ by OpenCV's rule 0.3·((k−1)/2 − 1) + 0.8 = 15.5 px; computed on
//                     a 4× area-decimated image with σ/4 and upsampled bilinearly — B is
//                     smooth at that scale; blur_decimation = 1 is the exact blur), U = |O − B|,
//                     C = a·O − a·B (a = 25), S = O where U < th else O + C (th = 0: everywhere)
//                     → S < 180 → contours (border following) with area < min removed
//   Otsu variant:     median → Otsu threshold of the foreground histogram (dark class = glue)
//   comparison:       A and R Gaussian-blurred (kernel 29 px), M = mask(A) ∪ mask(R), keep
//                     |A − R| > 25 inside M and the foreground → defect regions
//
// B is computed inside the foreground only (normalised convolution: Gaussian(O·F)/Gaussian(F),
// F the foreground; off by `blur_within_foreground`) so the background does not bleed into the
// part's border; every mask is ANDed with the foreground.
//
// Thread-safe free functions (OpenCV calls use the caller's thread: cv::setNumThreads is left
// to the application; the benchmark and evaluation set it to 1 for the one-core figure).
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace cfrp::thermo {

struct PhaseImageConfig {
  double level = 200.0;                // 8-bit level of the foreground's median phase
  double gain_levels_per_rad = 150.0;  // 8-bit levels per radian of phase
  bool invert = true;                  // true: less lag → lower O (dark)
  std::vector<std::string> validate() const;
};

// CV_32FC1 phase (rad) + CV_8UC1 foreground (non-zero = part) → CV_8UC1 O (background: level).
cv::Mat phase_to_8bit(const cv::Mat& phase, const cv::Mat& foreground,
                      const PhaseImageConfig& config = {});

enum class GlueThresholdMethod { kUnsharpMask, kOtsu };

struct GlueSegmentationConfig {
  GlueThresholdMethod method = GlueThresholdMethod::kUnsharpMask;
  int median_aperture_px = 13;         // odd, ≥ 1 (1: none)
  int usm_kernel_px = 99;              // "radius r": Gaussian kernel size, odd
  double usm_amount = 25.0;            // a
  double usm_threshold = 0.0;          // th (0 disables the |O − B| test)
  double glue_threshold = 180.0;       // keep S < this (8-bit)
  double min_contour_area_px = 150.0;  // contours with a smaller area are removed
  bool blur_within_foreground = true;
  int blur_decimation = 4;  // 1: exact Gaussian at full size; 2, 4, 8: decimated (see above)
  std::vector<std::string> validate() const;
};

// Glue mask (CV_8UC1, 255 = glue) of the 8-bit phase image O. Throws std::invalid_argument for
// an invalid config or mismatched images.
cv::Mat segment_glue(const cv::Mat& o8, const cv::Mat& foreground,
                     const GlueSegmentationConfig& config = {});

// How far a detected region extends (its area):
//   kThreshold:   the pixels with |A − R| > diff_threshold (the published rule; the area then
//                 depends on the defect's contrast: a strong defect's blurred flanks are kept,
//                 a weak one's centre only)
//   kHalfMaximum: detection as above, then each region's extent is where |A − R| ≥
//                 sizing_fraction × its own peak (connected to it, inside M): the half-maximum
//                 (−6 dB) sizing rule of NDT — a step blurred by any symmetric kernel (lateral
//                 diffusion, the soft blur) crosses half its height at the step, so the
//                 extent of a defect wider than the blur does not depend on its contrast
//   kHysteresis:  detection as above, then each region's extent is where |A − R| ≥
//                 sizing_fraction × T(x) (connected to it, inside M): two thresholds (Canny);
//                 a detected region keeps the flanks a single threshold cuts off, a region that
//                 never exceeds T is not grown into one
enum class DefectSizing { kThreshold, kHalfMaximum, kHysteresis };

// The detection threshold T(x) on |A − R| (8-bit levels):
//   kFixed:             diff_threshold everywhere (the published rule)
//   kReferenceContrast: T(x) = min(diff_threshold, max(min_diff_threshold,
//                       contrast_fraction · C(x))), C(x) the reference's own glue contrast near
//                       x: |mean of blur(R) over its skin − mean over its glue| in a Gaussian
//                       window of contrast_window_px (normalised convolutions inside the
//                       foreground; diff_threshold where the window holds too little of either).
//                       Why: the signal of a missing or misplaced bead (|A − R| ≈ C where A has
//                       skin and R glue, or the reverse) and the part-to-part variation along a
//                       bead (its width and the skin moving the blurred edges: ∝ C) are both
//                       attenuated with the skin depth by the same lateral diffusion, so a fixed
//                       threshold loses deep defects while a fraction of C keeps the same share
//                       of the glue's contrast at every depth. Never above the fixed threshold:
//                       where the bead's contrast is strong the rule is the published one.
enum class DetectionThreshold { kFixed, kReferenceContrast };

struct ComparisonConfig {
  int soft_blur_px = 29;         // Gaussian kernel size, odd
  double diff_threshold = 25.0;  // |A − R| > this (8-bit levels): detection
  int min_region_px = 30;        // connected defect regions smaller than this are dropped
  DefectSizing sizing = DefectSizing::kThreshold;
  double sizing_fraction = 0.5;  // kHalfMaximum: fraction of the region's peak; kHysteresis:
                                 // of the detection threshold; (0, 1]
  DetectionThreshold threshold = DetectionThreshold::kFixed;
  double contrast_fraction = 0.5;   // kReferenceContrast: T = this · C(x), (0, 1]
  double min_diff_threshold = 8.0;  // kReferenceContrast: T never below this (noise floor)
  int contrast_window_px = 61;      // kReferenceContrast: Gaussian kernel size for C(x), odd
  // The sign test (not in the published method; docs/thermography.md, "The sign test"): a
  // region is kept only where the sign of blur(A) − blur(R) agrees with where it lies. The glue
  // is dark in O by the glue mask's own definition, so a region brighter than R (A has less of
  // the dark glue: missing, thin or porous glue) must lie mostly in R's glue mask, and a region
  // darker than R (more glue: excess beyond the bead) mostly outside it ("mostly": at least
  // half of the region's Σ |A − R|, so its core decides, not the flanks a sizing rule adds).
  // The lateral diffusion gives every defect a ring of the opposite sign around it (the
  // defect's extra or missing reflected heat reaches its neighbours late, which moves their
  // phase the other way); the ring's lobes on the bead fail the test, real defects pass it.
  // false: the published rule.
  bool sign_test = true;
  // The heat test (docs/thermography.md, "The heat test"; needs the reflected-heat index of A
  // and R, heat_index.h, passed to compare_with_reference): a region is kept only where the
  // index says the same as its phase: brighter than R (less glue) with more reflected heat than
  // R (Σ over the region of h_A − h_R > 0), darker (more glue) with less. The phase's ring
  // around a defect has the phase sign of the opposite change, the index has the defect's own
  // sign there (heat spreads sideways with its sign). The glue's polarity comes from R itself:
  // its glue mask must hold the lower index (glue reflects less heat than air); where it holds
  // the higher, the bead is bright in this image and the test reads "brighter" as more glue
  // (Comparison::heat_polarity). Skipped where either index is missing.
  bool heat_test = true;
  std::vector<std::string> validate() const;
};

// What a defect region is, from the two glue masks under it (the majority of its pixels):
//   kMissing: glue in the reference, none in the image (missing glue);
//   kExcess:  glue in the image, none in the reference (glue beyond the reference's bead);
//   kWeak:    glue in both (the bead is still seen, its signal changed: thin glue, porosity);
//   kUnknown: in neither mask (a region of the union mask's rim).
// The sign of A − R is not used: it flips with the frequency and the skin depth. Where the
// heat test found the bead bright in this image (Comparison::heat_polarity −1: the masks hold
// the skin), missing and excess are swapped.
enum class DefectKind { kMissing, kExcess, kWeak, kUnknown };
struct Comparison {
  int sign_rejected = 0;  // regions (≥ min_region_px) dropped by ComparisonConfig::sign_test
  int heat_rejected = 0;  //   and by ComparisonConfig::heat_test (after the sign test)
  bool heat_tested = false;  // the heat test ran (enabled, both indices given, R has glue)
  // +1: R's glue mask has the lower heat index (the glue is dark, as the glue mask assumes);
  // −1: the higher (the bead is bright in this image: the heat test reads the signs the other
  // way); 0: not tested.
  int heat_polarity = 0;
  cv::Mat union_mask;   // CV_8UC1 M = mask(A) ∪ mask(R) (∩ foreground)
  cv::Mat difference;   // CV_8UC1 |blur(A) − blur(R)| (everywhere)
  cv::Mat defect_mask;  // CV_8UC1 255 = defect pixels inside M (rule: ComparisonConfig::sizing)
  cv::Mat labels;       // CV_32SC1 connected regions of defect_mask (0 = none)
  int num_regions = 0;
  // Per region 0 … num_regions (0 unused) where the comparison knows the kind itself
  // (compare_gated); empty: classify_regions reads it from the glue masks.
  std::vector<DefectKind> region_kinds;
};

// Comparison of image A with the reference R of the same view. `reference_blurred` may be the
// precomputed soft blur of R and `threshold_map` the precomputed detection_threshold() of R
// (empty: computed here). `heat_a`, `heat_r`: the reflected-heat indices of A and R
// (HeatIndexAccumulator::result(), CV_32FC1 of the image size) for the heat test; empty: no
// heat test.
Comparison compare_with_reference(const cv::Mat& a8, const cv::Mat& mask_a, const cv::Mat& r8,
                                  const cv::Mat& mask_r, const cv::Mat& foreground,
                                  const ComparisonConfig& config = {},
                                  const cv::Mat& reference_blurred = {},
                                  const cv::Mat& threshold_map = {}, const cv::Mat& heat_a = {},
                                  const cv::Mat& heat_r = {});

const char* to_string(DefectKind kind);  // "missing_glue", "excess_glue", "thin_or_porous", "unknown"

// One kind per region 1 … c.num_regions (index 0 unused: kUnknown); c.region_kinds where the
// comparison gave them.
std::vector<DefectKind> classify_regions(const Comparison& c, const cv::Mat& mask_a,
                                         const cv::Mat& mask_r);

// The soft blur of the comparison (for precomputing the reference's).
cv::Mat soft_blur(const cv::Mat& o8, const ComparisonConfig& config = {});

// T(x) of `config.threshold` (CV_32FC1, levels) for the reference's soft blur `rb` and glue mask
// `mask_r` (for precomputing it once per reference).
cv::Mat detection_threshold(const cv::Mat& rb, const cv::Mat& mask_r, const cv::Mat& foreground,
                            const ComparisonConfig& config = {});

}  // namespace cfrp::thermo
