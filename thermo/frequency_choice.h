// Choice of the PPT bin (and the phase polarity) of a viewpoint from its defect-free reference
// part: the bin with the best glue/no-glue contrast over the phase noise. No ground truth: the
// glue is found in each candidate bin's reference phase image itself.
//
// Per candidate bin n (phase image φ_n of the reference view, foreground F):
//   m = G_s(φ_n)                                light smoothing (s = 2 px), inside F
//   H = m − G_σ(m)                              high-pass at the bead scale (the unsharp mask's
//                                               blur, σ = 15.5 px): removes the slow drift of
//                                               φ with the skin thickness
//   glue class = the minority Otsu class of H over F (the bead is a narrow band: a few % of a
//                flange view), air class = the rest
//   contrast c_n = mean_glue(H) − mean_air(H)   (rad, signed)
//   noise σ_n = 1.4826·MAD(φ_n(u+1) − φ_n(u))/√2 over F (the white pixel phase noise; it
//               grows with f because |F_n| falls while the sensor noise is white)
//   score = |c_n| / σ_n; the chosen bin maximises it; invert = c_n > 0 (glue comes out dark)
//
// Why this criterion: a missing-glue defect changes the phase by the glue/air contrast of its
// bin; thin glue and porosity by a fraction of it; the comparison's threshold must sit above
// the noise. With the skin 0.5–1.5 mm deep (blind frequencies 1.7–0.19 Hz, MODELS D) the
// contrast of bin 1 of a 25 s sequence changes sign within the depth range while bins 2–4
// keep it (docs/thermography.md); the reference shows which, per view.
//
// Thread-safe free function.
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace cfrp::thermo {

struct FrequencyChoiceConfig {
  double smoothing_sigma_px = 2.0;
  double highpass_sigma_px = 15.5;
  std::vector<std::string> validate() const;
};

struct BinScore {
  double contrast_rad = 0;  // signed: mean glue − mean air of the high-passed phase
  double noise_rad = 0;
  double score = 0;         // |contrast| / noise
  double glue_fraction = 0; // of the foreground
};

struct FrequencyChoice {
  int index = 0;        // into the candidate phase images
  bool invert = true;   // PhaseImageConfig::invert that makes the glue dark
  std::vector<BinScore> scores;
};

// `phases`: the reference view's CV_32FC1 phase at each candidate bin; `foreground` CV_8UC1.
// Throws std::invalid_argument for empty input, mismatched sizes or an invalid config.
FrequencyChoice choose_frequency(const std::vector<cv::Mat>& phases, const cv::Mat& foreground,
                                 const FrequencyChoiceConfig& config = {});

}  // namespace cfrp::thermo
