// `cfrp-inspect eval thermo`: the published thermography evaluation on the simulated IR cell —
// one defect-free reference part and --parts defective parts seen from --views viewpoints along
// the perimeter; per view and part: IR sequence → PPT phase (streamed) → 8-bit phase image →
// glue segmentation (unsharp mask, and Otsu for comparison) → comparison with the reference's
// view → defect regions, areas on the mesh. Scored against the simulator's hidden truth
// (evaluation code only): FP and FN pixels over |M| (union glue mask) and over |D| (detected
// area), defect area error (mm²), time per image (segmentation + comparison + areas, one core)
// and PPT seconds per sequence.
// Also `sim ir-cell` and `thermo start|in-position|stop` (the live IR cell and the daemon's
// thermography commands; see the section "live" below).
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <thread>
#include <vector>

#include "cfrp.h"  // idlc: cfrp_dds_Defect
#include "daemon/daemon_config.h"
#include "daemon/dds_bus.h"
#include "daemon/publisher.h"
#include "geometry/mesh.h"
#include "mapping/surface_projector.h"
#include "sim/gv_camera_server.h"
#include "sim/illumination_server.h"
#include "sim/ir_cell.h"
#include "thermo/defects.h"
#include "thermo/frequency_choice.h"
#include "thermo/gated_comparison.h"
#include "thermo/heat_index.h"
#include "thermo/ppt.h"
#include "thermo/segmentation.h"
#include "tools/commands.h"

namespace cfrp::tools {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct EvalThermoArgs {
  int parts = 4, views = 17, defects_per_part = 5, frames = 1500, threads = 2;
  std::uint64_t seed = 1;
  double noise_mk = sim::IrCameraConfig{}.noise_mk;
  double fps = 60;
  double frequency_hz = 0.04;  // bin 1 of 25 s, the published choice
  double gain_levels_per_rad = thermo::PhaseImageConfig{}.gain_levels_per_rad;
  bool invert = thermo::PhaseImageConfig{}.invert;
  double min_gt_area_mm2 = 20;
  std::string json, dump;
  bool per_comparison = false;
  bool oracle_twin = false;
  bool choose_frequency = false;  // per viewpoint from the reference (thermo/frequency_choice.h)
  bool variants = false;          // also score fixed/chosen bin × threshold/half-max sizing,
                                  // and the fixed bin with the reference-contrast threshold
  int candidate_bins = 8;
  double lateral_scale = 1.0;  // diagnostics: scales the simulator's in-plane diffusivities  //
                               // diagnostics: detectability against the same part without defects
  std::vector<double> sweep_frequencies;  // diagnostics: also score these bins and polarities
  std::vector<double> sweep_gains = {80, 150, 250};  // levels/rad of the sweep
  std::string sizing = "threshold";
  double sizing_fraction = thermo::ComparisonConfig{}.sizing_fraction;
  std::string threshold = "fixed";
  double contrast_fraction = thermo::ComparisonConfig{}.contrast_fraction;
  double min_diff_threshold = thermo::ComparisonConfig{}.min_diff_threshold;
  int contrast_window_px = thermo::ComparisonConfig{}.contrast_window_px;
  bool sign_test = thermo::ComparisonConfig{}.sign_test;
  bool heat_test = thermo::ComparisonConfig{}.heat_test;
  std::string comparison = "gated";  // or "phase" (the published comparison)
  thermo::GatedComparisonConfig gated;
  thermo::GateSpec gate_spec;
};


struct MeanWorst {
  std::vector<double> v;
  void add(double x) { v.push_back(x); }
  nlohmann::json json() const {
    if (v.empty()) return {{"mean", nullptr}, {"worst", nullptr}, {"n", 0}};
    double s = 0;
    for (double x : v) s += x;
    return {
        {"mean", s / v.size()}, {"worst", *std::max_element(v.begin(), v.end())}, {"n", v.size()}};
  }
};

struct TypeTotals {
  double gt_px = 0, fn_px = 0, outside_m_px = 0;
  int seen = 0;
};

// One true defect seen in one view, scored as a quality engineer reads a defect list: detected
// when a reported region overlaps its true pixels; its reported area is the sum of those
// regions' mm² (thermo's footprints, reported pose), its true area the mm² of its true pixels in
// the view (the simulator's footprints, true pose); area error = |reported − true| / true, over
// the detected defects with ≥ min_gt_area_mm2 in view.
struct DefectTotals {
  int seen = 0, detected = 0;
  double gt_px = 0, fn_px = 0, in_m_px = 0;
  MeanWorst area;    // % per detected defect
  MeanWorst signed_area;  // (reported − true) / true, %
  nlohmann::json json() const {
    nlohmann::json a = area.json(), sa = signed_area.json();
    return {{"seen", seen},
            {"detected", detected},
            {"gt_px", gt_px},
            {"fn_px", fn_px},
            {"recall_px", gt_px > 0 ? 1.0 - fn_px / gt_px : 1.0},
            {"fraction_in_union_mask", gt_px > 0 ? in_m_px / gt_px : 1.0},
            {"area_error_pct", a},
            {"signed_area_error_pct_mean", sa["mean"]}};
  }
};

struct Scores {
  MeanWorst fp_m, fp_d, fn_m, fn_d, area;
  // Diagnostics: FN that lie outside the union glue mask M (no threshold can detect them), and
  // the mm² computation alone: thermo's footprints vs the simulator's on the detected pixels.
  MeanWorst fn_outside_m, area_measurement;
  std::map<std::string, TypeTotals> types;
  // Per defect (DefectTotals): all, and by type, skin depth and viewpoint.
  DefectTotals all_defects;
  std::map<std::string, DefectTotals> by_type, by_depth, by_view;
  int false_regions = 0;  // reported regions that overlap no true defect
  double false_region_mm2 = 0;
  // Detected defects: true type → the kind of the region that overlaps most of it.
  std::map<std::string, std::map<std::string, int>> kinds;
  nlohmann::json json() const {
    auto group = [](const std::map<std::string, DefectTotals>& g) {
      nlohmann::json j = nlohmann::json::object();
      for (const auto& [k, t] : g) j[k] = t.json();
      return j;
    };
    nlohmann::json t = nlohmann::json::object();
    for (const auto& [name, tt] : types) {
      t[name] = {{"views_seen", tt.seen},
                 {"gt_px", tt.gt_px},
                 {"fn_px", tt.fn_px},
                 {"fn_outside_m_px", tt.outside_m_px},
                 {"recall", tt.gt_px > 0 ? 1.0 - tt.fn_px / tt.gt_px : 1.0}};
    }
    return {{"fp_over_m", fp_m.json()},
            {"fp_over_d", fp_d.json()},
            {"fn_over_m", fn_m.json()},
            {"fn_over_d", fn_d.json()},
            {"area_error_pct", all_defects.area.json()},
            {"area_error_per_comparison_pct", area.json()},
            {"per_defect",
             {{"all", all_defects.json()},
              {"by_type", group(by_type)},
              {"by_depth_mm", group(by_depth)},
              {"by_view", group(by_view)},
              {"false_regions", false_regions},
              {"false_region_mm2", false_region_mm2}}},
            {"fn_outside_union_over_m", fn_outside_m.json()},
            {"area_measurement_error_pct", area_measurement.json()},
            {"per_defect_type", t},
            {"kind_confusion", kind_json()}};
  }
  // {"by_true_type": {type: {kind: n}}, "correct": n, "classified": n}: missing → missing_glue,
  // excess → excess_glue, thin and porosity → thin_or_porous count as correct.
  nlohmann::json kind_json() const {
    int correct = 0, total = 0;
    for (const auto& [type, row] : kinds) {
      const std::string want = type == "missing" ? "missing_glue"
                               : type == "excess" ? "excess_glue"
                                                  : "thin_or_porous";
      for (const auto& [kind, n] : row) {
        total += n;
        correct += kind == want ? n : 0;
      }
    }
    return {{"by_true_type", kinds}, {"correct", correct}, {"classified", total}};
  }
};

struct ViewResult {
  cv::Mat phase, o8, mask_usm, mask_otsu, blurred;
};

// Renders the sequence of `part` at `view` and streams it through the PPT (and, with `heat`,
// the reflected-heat index: the frames before the flash as its baseline).
std::vector<cv::Mat> render_phase(const sim::IrCell& cell, const sim::IrPart& part, int view,
                                  std::uint64_t seed, const thermo::PptConfig& ppt,
                                  double& ppt_seconds, sim::IrViewTruth* truth,
                                  cv::Mat* heat = nullptr,
                                  std::vector<cv::Mat>* gated = nullptr,
                                  const std::vector<thermo::TimeGate>& gates = {}) {
  sim::IrViewRenderer renderer(cell, part, view, seed);
  if (truth) *truth = renderer.truth();
  thermo::PptConfig c = ppt;
  c.first_frame = renderer.flash_frame() + 1;
  thermo::PptAccumulator acc(c, cell.config().camera.width, cell.config().camera.height);
  std::optional<thermo::HeatIndexAccumulator> hacc;
  if (heat) hacc.emplace(cell.config().camera.width, cell.config().camera.height);
  if (hacc && gated) hacc->set_gates(gates);
  const int fl = renderer.flash_frame();
  cv::Mat frame;
  ppt_seconds = 0;
  for (int k = 0; k < renderer.num_frames(); ++k) {
    renderer.render_frame(k, frame);
    if (hacc && k < fl) hacc->add_baseline(frame);
    if (hacc && k > fl && k <= fl + c.num_frames) hacc->add_frame(frame);
    const auto t0 = Clock::now();
    acc.add_frame(frame);
    ppt_seconds += ms_since(t0) * 1e-3;
  }
  if (hacc) *heat = hacc->result();
  if (hacc && gated) *gated = hacc->gate_results();
  const auto t0 = Clock::now();
  std::vector<cv::Mat> phase = acc.result().phase;
  ppt_seconds += ms_since(t0) * 1e-3;
  return phase;
}

void write_png(const std::string& dir, const std::string& name, const cv::Mat& img) {
  if (dir.empty()) return;
  std::filesystem::create_directories(dir);
  cv::imwrite(dir + "/" + name + ".png", img);
}

void run_eval_thermo(const EvalThermoArgs& a) {
  if (a.parts < 1 || a.views < 1 || a.frames < 8 || a.defects_per_part < 0) {
    throw UsageError("--parts, --views ≥ 1, --frames ≥ 8, --defects-per-part ≥ 0");
  }
  sim::IrCellConfig cc;
  cc.views = a.views;
  cc.camera.noise_mk = a.noise_mk;
  cc.camera.frames_after_flash = a.frames;
  cc.camera.fps = a.fps;
  cc.threads = a.threads;
  cc.glue.lateral_x_m2_s *= a.lateral_scale;
  cc.glue.lateral_y_m2_s *= a.lateral_scale;
  const auto errors = cc.validate();
  if (!errors.empty()) throw UsageError("IR cell: " + errors.front());
  thermo::PptConfig ppt;
  ppt.frame_period_s = 1.0 / a.fps;
  ppt.num_frames = a.frames;
  ppt.frequencies_hz = {a.frequency_hz};
  // --choose-frequency: the candidates are the first bins (the frequency of each viewpoint is
  // chosen from the reference part's own sequence, thermo/frequency_choice.h).
  // Index 0 is the fixed frequency; the candidates follow it (1 … n_candidates).
  const int n_candidates = a.choose_frequency || a.variants ? a.candidate_bins : 0;
  if (n_candidates > 0) {
    if (a.candidate_bins < 1 || a.candidate_bins >= a.frames / 2) {
      throw UsageError("--candidate-bins must be in 1 … frames/2 − 1");
    }
    for (int n = 1; n <= a.candidate_bins; ++n) {
      ppt.frequencies_hz.push_back(n / (a.frames / a.fps));
    }
  }
  for (double f : a.sweep_frequencies) ppt.frequencies_hz.push_back(f);
  ppt.threads = a.threads;
  if (!ppt.validate().empty()) throw UsageError("PPT: " + ppt.validate().front());

  const sim::IrCell cell(cc);
  auto projector = mapping::make_surface_projector("raster", cell.mesh());
  const geometry::PinholeCamera camera = cell.camera();
  thermo::PhaseImageConfig pc;
  pc.gain_levels_per_rad = a.gain_levels_per_rad;
  pc.invert = a.invert;
  if (!pc.validate().empty()) throw UsageError("phase image: " + pc.validate().front());
  thermo::GlueSegmentationConfig usm;
  thermo::GlueSegmentationConfig otsu;
  otsu.method = thermo::GlueThresholdMethod::kOtsu;
  thermo::ComparisonConfig cmp;
  if (a.sizing == "half-max") {
    cmp.sizing = thermo::DefectSizing::kHalfMaximum;
  } else if (a.sizing == "hysteresis") {
    cmp.sizing = thermo::DefectSizing::kHysteresis;
  } else if (a.sizing != "threshold") {
    throw UsageError("--sizing must be threshold, half-max or hysteresis");
  }
  cmp.sizing_fraction = a.sizing_fraction;
  if (a.threshold == "reference-contrast") {
    cmp.threshold = thermo::DetectionThreshold::kReferenceContrast;
  } else if (a.threshold != "fixed") {
    throw UsageError("--threshold must be fixed or reference-contrast");
  }
  cmp.contrast_fraction = a.contrast_fraction;
  cmp.min_diff_threshold = a.min_diff_threshold;
  cmp.contrast_window_px = a.contrast_window_px;
  cmp.sign_test = a.sign_test;
  cmp.heat_test = a.heat_test;
  if (!cmp.validate().empty()) throw UsageError("comparison: " + cmp.validate().front());

  std::fprintf(stderr, "eval thermo: building parts (1 reference + %d)...\n", a.parts);
  const sim::IrPart reference = cell.make_part(a.seed * 1000, {});
  std::vector<sim::IrPart> parts;
  int defects_total = 0;
  for (int p = 0; p < a.parts; ++p) {
    parts.push_back(cell.make_part(a.seed * 1000 + 1 + p,
                                   cell.random_defects(a.seed * 100 + p, a.defects_per_part)));
    defects_total += static_cast<int>(parts.back().defects.size());
  }
  // Diagnostics (--oracle-twin): each defective part's twin — the same part (bead, skin, noise)
  // without its defects — so that A − twin is the defect's own signal: which fraction of each
  // defect's true pixels exceeds the comparison threshold even against a perfect reference.
  std::vector<sim::IrPart> twins;
  if (a.oracle_twin) {
    for (int p = 0; p < a.parts; ++p) twins.push_back(cell.make_part(parts[p].seed, {}));
  }
  struct OracleAcc {
    double gt = 0, over = 0, dphi = 0;
  };
  std::map<std::tuple<std::size_t, int, std::string>, OracleAcc> oracle;
  cv::setNumThreads(1);  // the per-image figure is for one core
  Scores s_usm, s_otsu, s_phase;
  std::vector<double> ms_image, ppt_s, ms_geometry;
  long sign_rejected = 0;  // regions the sign test dropped (unsharp-mask path)
  long heat_rejected = 0;  //   and the heat test
  long bright_bead = 0;    // comparisons whose reference index says the bead is bright
  long heat_untested = 0;  // comparisons without the heat test (disabled, or no glue in R)
  nlohmann::json per = nlohmann::json::array();
  std::map<std::pair<std::size_t, int>, std::array<double, 5>> sweep;
  nlohmann::json choices = nlohmann::json::array();
  struct Variant {
    std::string name;
    bool chosen;
    thermo::DefectSizing sizing;
    thermo::DetectionThreshold threshold;
    Scores usm, otsu;
  };
  std::vector<Variant> variants;
  if (a.variants) {
    using S = thermo::DefectSizing;
    using T = thermo::DetectionThreshold;
    variants.push_back({"fixed_threshold", false, S::kThreshold, T::kFixed, {}, {}});
    variants.push_back({"fixed_half_max", false, S::kHalfMaximum, T::kFixed, {}, {}});
    variants.push_back({"chosen_threshold", true, S::kThreshold, T::kFixed, {}, {}});
    variants.push_back({"chosen_half_max", true, S::kHalfMaximum, T::kFixed, {}, {}});
    variants.push_back({"fixed_reference_contrast", false, S::kThreshold, T::kReferenceContrast,
                        {}, {}});
    variants.push_back({"fixed_reference_contrast_half_max", false, S::kHalfMaximum,
                        T::kReferenceContrast, {}, {}});
  }
  for (int v = 0; v < a.views; ++v) {
    double pt = 0;
    cv::Mat ref_heat;
    const double dt_frame = 1.0 / a.fps;
    const std::vector<thermo::TimeGate> gates =
        a.comparison == "gated" ? a.gate_spec.gates(dt_frame)
                     : std::vector<thermo::TimeGate>{};
    std::vector<cv::Mat> ref_gated, gated;
    const std::vector<double> gate_times = a.gate_spec.mean_times_s(dt_frame);
    sim::IrViewTruth ref_truth;  // (written with --dump only: R's own glue, to score its bead)
    const std::vector<cv::Mat> ref_phases = render_phase(
        cell, reference, v, a.seed, ppt, pt, a.dump.empty() ? nullptr : &ref_truth, &ref_heat,
        &ref_gated, gates);
    // R's side of the gated comparison, once per view (the reference library's data).
    const thermo::GatedReference ref_prepared =
        a.comparison == "gated" ? thermo::prepare_gated_reference(ref_gated, gate_times, a.gated)
                                : thermo::GatedReference{};
    std::size_t fsel = 0, fsel_chosen = 0;
    bool invert_chosen = a.invert;
    if (n_candidates > 0) {
      // From the reference alone (its reported pose and phase images).
      const thermo::ViewGeometry rgeo = thermo::compute_view_geometry(
          *projector, camera, cell.reported_view_pose(v, a.seed + 500));
      const std::vector<cv::Mat> cand(ref_phases.begin() + 1,
                                      ref_phases.begin() + 1 + n_candidates);
      const thermo::FrequencyChoice ch = thermo::choose_frequency(cand, rgeo.foreground);
      fsel_chosen = 1 + static_cast<std::size_t>(ch.index);
      invert_chosen = ch.invert;
      if (a.choose_frequency) {
        fsel = fsel_chosen;
        pc.invert = ch.invert;
      }
      nlohmann::json js = nlohmann::json::array();
      std::string line;
      for (std::size_t i = 0; i < ch.scores.size(); ++i) {
        const auto& b = ch.scores[i];
        js.push_back({{"frequency_hz", ppt.frequencies_hz[i + 1]},
                      {"contrast_rad", b.contrast_rad},
                      {"noise_rad", b.noise_rad},
                      {"score", b.score},
                      {"glue_fraction", b.glue_fraction}});
        char buf[96];
        std::snprintf(buf, sizeof buf, " %.2f:%+.3f/%.3f", ppt.frequencies_hz[i + 1], b.contrast_rad,
                      b.noise_rad);
        line += buf;
      }
      std::fprintf(stderr, "view %2d: chose %.3f Hz, invert %d;%s\n", v,
                   ppt.frequencies_hz[fsel_chosen], ch.invert ? 1 : 0, line.c_str());
      choices.push_back({{"view", v},
                         {"frequency_hz", ppt.frequencies_hz[fsel_chosen]},
                         {"invert", ch.invert},
                         {"candidates", js}});
    }
    const cv::Mat& ref_phase = ref_phases[fsel];
    ppt_s.push_back(pt);
    for (int p = 0; p < a.parts; ++p) {
      sim::IrViewTruth truth;
      cv::Mat heat;
      const std::vector<cv::Mat> phases =
          render_phase(cell, parts[p], v, a.seed, ppt, pt, &truth, &heat, &gated, gates);
      const cv::Mat& phase = phases[fsel];
      ppt_s.push_back(pt);
      // Geometry of the view from the robot's reported pose (computed once per viewpoint in a
      // real cell; timed apart).
      auto tg = Clock::now();
      const thermo::ViewGeometry geo =
          thermo::compute_view_geometry(*projector, camera, cell.reported_view_pose(v, a.seed + p));
      ms_geometry.push_back(ms_since(tg));
      // The reference's view: 8-bit image, masks and soft blur (the reference library's data).
      const cv::Mat ref8 = thermo::phase_to_8bit(ref_phase, geo.foreground, pc);
      const cv::Mat ref_usm = thermo::segment_glue(ref8, geo.foreground, usm);
      const cv::Mat ref_otsu = thermo::segment_glue(ref8, geo.foreground, otsu);
      const cv::Mat ref_blur = thermo::soft_blur(ref8, cmp);
      // The reference's detection thresholds (per reference, like its blur; fixed: unused).
      const bool per_pixel = cmp.threshold != thermo::DetectionThreshold::kFixed;
      const cv::Mat thr_usm =
          per_pixel ? thermo::detection_threshold(ref_blur, ref_usm, geo.foreground, cmp) : cv::Mat();
      const cv::Mat thr_otsu =
          per_pixel ? thermo::detection_threshold(ref_blur, ref_otsu, geo.foreground, cmp) : cv::Mat();
      if (a.oracle_twin && !truth.defect_ids.empty()) {
        double pt_twin = 0;
        const std::vector<cv::Mat> twin =
            render_phase(cell, twins[p], v, a.seed, ppt, pt_twin, nullptr);
        std::vector<double> gains = {pc.gain_levels_per_rad};
        for (double g : a.sweep_gains) gains.push_back(g);
        for (std::size_t fi = 0; fi < phases.size(); ++fi) {
          cv::Mat dphi, dphi_b;
          cv::absdiff(phases[fi], twin[fi], dphi);
          cv::GaussianBlur(dphi, dphi_b, cv::Size(cmp.soft_blur_px, cmp.soft_blur_px), 0);
          for (double g : gains) {
            thermo::PhaseImageConfig q = pc;
            q.gain_levels_per_rad = g;
            cv::Mat d8;
            cv::absdiff(
                thermo::soft_blur(thermo::phase_to_8bit(phases[fi], geo.foreground, q), cmp),
                thermo::soft_blur(thermo::phase_to_8bit(twin[fi], geo.foreground, q), cmp), d8);
            const cv::Mat over = d8 > cmp.diff_threshold;
            for (int id : truth.defect_ids) {
              const cv::Mat lab = truth.defect_label == id + 1;
              auto& acc =
                  oracle[{fi, static_cast<int>(g), sim::to_string(parts[p].defects[id].type)}];
              const double n = cv::countNonZero(lab);
              acc.gt += n;
              acc.over += cv::countNonZero(lab & over);
              acc.dphi += n > 0 && g == pc.gain_levels_per_rad ? cv::mean(dphi_b, lab)[0] * n : 0.0;
            }
          }
        }
      }
      // Timed: the image's own processing.
      const auto t0 = Clock::now();
      const cv::Mat o8 = thermo::phase_to_8bit(phase, geo.foreground, pc);
      const cv::Mat mask = thermo::segment_glue(o8, geo.foreground, usm);
      thermo::GatedDiagnostics gdiag;
      std::vector<cv::Mat> twin_gated;
      if (a.oracle_twin && a.comparison == "gated") {
        double ptw = 0;
        cv::Mat th;
        // The twin's own noise draw (with A's, E is exactly 0 off the defects: no noise to
        // measure, nothing detected).
        render_phase(cell, twins[p], v, a.seed + 7777, ppt, ptw, nullptr, &th, &twin_gated, gates);
      }
      const thermo::Comparison c =
          a.comparison == "gated"
              ? (twin_gated.empty()
                     ? thermo::compare_gated(gated, ref_prepared, geo.foreground, mask, ref_usm,
                                             a.gated, &gdiag)
                     : thermo::compare_gated(gated, twin_gated, gate_times, geo.foreground, mask,
                                             ref_usm, a.gated, &gdiag))
              : thermo::compare_with_reference(o8, mask, ref8, ref_usm, geo.foreground, cmp,
                                               ref_blur, thr_usm, heat, ref_heat);
      if (a.comparison == "gated") {
        const auto gd = static_cast<std::size_t>(std::max(0, gdiag.detection_gate));
        if (gdiag.detection_gate >= 0) {
          std::fprintf(stderr,
                       "gated view %d part %d: detection gate %d, C %.4f, noise %.5f, fit k %.4f "
                       "%.4f %.4f\n",
                       v, p, gdiag.detection_gate, gdiag.contrast[gd], gdiag.noise[gd],
                       gdiag.k0[gd], gdiag.k1[gd], gdiag.k2[gd]);
        }
        for (const auto& r : gdiag.regions) {
          const int id = truth.defect_label.at<std::uint16_t>(r.peak);
          std::fprintf(stderr,
                       "gated   region at (%d, %d): peak/C %.3f, peak/n %.1f, sized at gate %d to "
                       "%d px; true defect %d\n",
                       r.peak.x, r.peak.y, r.peak_over_contrast, r.peak_over_noise, r.sizing_gate,
                       r.area_px, id - 1);
        }
      }
      sign_rejected += c.sign_rejected;
      heat_rejected += c.heat_rejected;
      bright_bead += c.heat_polarity < 0 ? 1 : 0;
      heat_untested += c.heat_tested ? 0 : 1;
      const auto regions = thermo::measure_regions(c.labels, c.num_regions, geo);
      const auto kinds = thermo::classify_regions(c, mask, ref_usm);
      ms_image.push_back(ms_since(t0));
      const cv::Mat mask_o = thermo::segment_glue(o8, geo.foreground, otsu);
      const thermo::Comparison co =
          thermo::compare_with_reference(o8, mask_o, ref8, ref_otsu, geo.foreground, cmp, ref_blur,
                                         thr_otsu, heat, ref_heat);
      const auto regions_o = thermo::measure_regions(co.labels, co.num_regions, geo);
      // The published comparison (phase images, unsharp mask), scored beside the main one.
      const thermo::Comparison cp =
          a.comparison == "phase"
              ? c
              : thermo::compare_with_reference(o8, mask, ref8, ref_usm, geo.foreground, cmp,
                                               ref_blur, thr_usm, heat, ref_heat);
      const auto regions_p = thermo::measure_regions(cp.labels, cp.num_regions, geo);

      cv::Mat gt;
      cv::bitwise_and(truth.defect, geo.foreground, gt);
      const double gt_area_mm2 = thermo::masked_area_m2(gt, truth.footprint_m2) * 1e6;
      // Diagnostics: every (bin, polarity, gain) on the same sequences.
      for (std::size_t fi = 0; fi < phases.size() && !a.sweep_frequencies.empty(); ++fi) {
        for (int inv = 0; inv < 2; ++inv) {
          for (double gain : a.sweep_gains) {
            thermo::PhaseImageConfig q;
            q.invert = inv == 1;
            q.gain_levels_per_rad = gain;
            const cv::Mat r8s = thermo::phase_to_8bit(ref_phases[fi], geo.foreground, q);
            const cv::Mat a8s = thermo::phase_to_8bit(phases[fi], geo.foreground, q);
            const auto cs = thermo::compare_with_reference(
                a8s, thermo::segment_glue(a8s, geo.foreground, usm), r8s,
                thermo::segment_glue(r8s, geo.foreground, usm), geo.foreground, cmp, {}, {}, heat,
                ref_heat);
            cv::Mat fp = cs.defect_mask & ~gt, fn = gt & ~cs.defect_mask;
            const double m = std::max(1, cv::countNonZero(cs.union_mask));
            auto& acc = sweep[{fi, inv * 100000 + static_cast<int>(gain)}];
            acc[0] += cv::countNonZero(fp) / m;
            acc[1] += cv::countNonZero(fn) / m;
            acc[2] += 1;
            if (gt_area_mm2 >= a.min_gt_area_mm2) {
              const double det = thermo::masked_area_m2(cs.defect_mask, geo.footprint_m2) * 1e6;
              acc[3] += 100.0 * std::abs(det - gt_area_mm2) / gt_area_mm2;
              acc[4] += 1;
            }
          }
        }
      }
      auto score = [&](const thermo::Comparison& cm, Scores& sc, double det_area_mm2,
                       const std::vector<thermo::DefectRegion>& regs,
                       const std::vector<thermo::DefectKind>& region_kinds) {
        cv::Mat fp, fn, not_gt, not_d;
        cv::bitwise_not(gt, not_gt);
        cv::bitwise_not(cm.defect_mask, not_d);
        cv::bitwise_and(cm.defect_mask, not_gt, fp);
        cv::bitwise_and(gt, not_d, fn);
        const double m = std::max(1, cv::countNonZero(cm.union_mask));
        const double d = cv::countNonZero(cm.defect_mask);
        const double nfp = cv::countNonZero(fp), nfn = cv::countNonZero(fn);
        cv::Mat outside;
        cv::bitwise_not(cm.union_mask, outside);
        cv::bitwise_and(fn, outside, outside);
        const double nout = cv::countNonZero(outside);
        sc.fn_outside_m.add(nout / m);
        nlohmann::json jt = nlohmann::json::array();
        std::vector<char> region_matched(regs.size() + 1, 0);
        for (int id : truth.defect_ids) {
          cv::Mat lab = truth.defect_label == id + 1;
          cv::bitwise_and(lab, gt, lab);
          const double g = cv::countNonZero(lab);
          if (g == 0) continue;
          cv::Mat lf, lo;
          cv::bitwise_and(lab, fn, lf);
          cv::bitwise_and(lab, outside, lo);
          const std::string type = sim::to_string(parts[p].defects[id].type);
          TypeTotals& tt = sc.types[type];
          const double nlf = cv::countNonZero(lf), nlo = cv::countNonZero(lo);
          tt.gt_px += g;
          tt.fn_px += nlf;
          tt.outside_m_px += nlo;
          ++tt.seen;
          // The regions that overlap it, the true mm², the skin depth and the difference.
          std::vector<int> hit(regs.size() + 1, 0);  // overlap in pixels, per region
          double depth_sum = 0, diff_sum = 0;
          int diff_peak = 0;
          for (int r = 0; r < lab.rows; ++r) {
            const std::uint8_t* l = lab.ptr<std::uint8_t>(r);
            const int* rl = cm.labels.ptr<int>(r);
            const float* dp = truth.skin_depth_m.ptr<float>(r);
            const std::uint8_t* df = cm.difference.ptr<std::uint8_t>(r);
            for (int u = 0; u < lab.cols; ++u) {
              if (!l[u]) continue;
              ++hit[rl[u]];
              depth_sum += dp[u];
              diff_sum += df[u];
              diff_peak = std::max<int>(diff_peak, df[u]);
            }
          }
          double reported = 0;
          bool detected = false;
          for (std::size_t i = 1; i < hit.size(); ++i) {
            if (!hit[i]) continue;
            detected = true;
            region_matched[i] = 1;
            reported += regs[i - 1].area_m2 * 1e6;
          }
          if (detected && region_kinds.size() == regs.size() + 1) {
            std::size_t most = 1;
            for (std::size_t i = 2; i < hit.size(); ++i) most = hit[i] > hit[most] ? i : most;
            ++sc.kinds[type][thermo::to_string(region_kinds[most])];
          }
          const double true_mm2 = thermo::masked_area_m2(lab, truth.footprint_m2) * 1e6;
          const double depth_mm = depth_sum / g * 1e3;
          char dbin[32];
          const double lo_mm = std::floor(depth_mm * 4) / 4;
          std::snprintf(dbin, sizeof dbin, "%.2f-%.2f", lo_mm, lo_mm + 0.25);
          char vbin[16];
          std::snprintf(vbin, sizeof vbin, "%02d", v);
          double err = -1;
          for (DefectTotals* t : {&sc.all_defects, &sc.by_type[type], &sc.by_depth[dbin],
                                  &sc.by_view[vbin]}) {
            ++t->seen;
            t->detected += detected ? 1 : 0;
            t->gt_px += g;
            t->fn_px += nlf;
            t->in_m_px += g - nlo;
            if (detected && true_mm2 >= a.min_gt_area_mm2) {
              err = 100.0 * std::abs(reported - true_mm2) / true_mm2;
              t->area.add(err);
              t->signed_area.add(100.0 * (reported - true_mm2) / true_mm2);
            }
          }
          jt.push_back({{"type", type},
                        {"id", id},
                        {"gt_px", g},
                        {"fn_px", nlf},
                        {"fn_outside_m_px", nlo},
                        {"true_mm2", true_mm2},
                        {"reported_mm2", reported},
                        {"detected", detected},
                        {"area_error_pct", err < 0 ? nlohmann::json(nullptr) : nlohmann::json(err)},
                        {"skin_depth_mm", depth_mm},
                        {"diff_mean", diff_sum / g},
                        {"diff_peak", diff_peak}});
        }
        for (std::size_t i = 1; i < region_matched.size(); ++i) {
          if (region_matched[i]) continue;
          ++sc.false_regions;
          sc.false_region_mm2 += regs[i - 1].area_m2 * 1e6;
        }
        double meas = -1;
        const double det_true_mm2 =
            thermo::masked_area_m2(cm.defect_mask, truth.footprint_m2) * 1e6;
        if (det_true_mm2 >= a.min_gt_area_mm2) {
          meas = 100.0 * std::abs(det_area_mm2 - det_true_mm2) / det_true_mm2;
          sc.area_measurement.add(meas);
        }
        sc.fp_m.add(nfp / m);
        sc.fn_m.add(nfn / m);
        sc.fp_d.add(d > 0 ? nfp / d : 0.0);
        sc.fn_d.add(d > 0 ? nfn / d : (nfn > 0 ? 1.0 : 0.0));
        double err = -1;
        if (gt_area_mm2 >= a.min_gt_area_mm2) {
          err = 100.0 * std::abs(det_area_mm2 - gt_area_mm2) / gt_area_mm2;
          sc.area.add(err);
        }
        return nlohmann::json{
            {"m_px", m},
            {"d_px", d},
            {"fp_px", nfp},
            {"fn_px", nfn},
            {"gt_px", cv::countNonZero(gt)},
            {"detected_mm2", det_area_mm2},
            {"gt_mm2", gt_area_mm2},
            {"fn_outside_m_px", nout},
            {"defects", jt},
            {"detected_true_mm2", det_true_mm2},
            {"area_error_pct", err < 0 ? nlohmann::json(nullptr) : nlohmann::json(err)}};
      };
      double det_mm2 = 0;
      nlohmann::json reg = nlohmann::json::array();
      for (const auto& r : regions) {
        det_mm2 += r.area_m2 * 1e6;
        reg.push_back(
            {{"area_px", r.area_px},
             {"area_mm2", r.area_m2 * 1e6},
             {"centroid_part_m", {r.centroid_part.x(), r.centroid_part.y(), r.centroid_part.z()}},
             {"faces", r.faces.size()}});
      }
      const double det_o_mm2 = thermo::masked_area_m2(co.defect_mask, geo.footprint_m2) * 1e6;
      const nlohmann::json ju = score(c, s_usm, det_mm2, regions, kinds);
      const nlohmann::json jo =
          score(co, s_otsu, det_o_mm2, regions_o, thermo::classify_regions(co, mask_o, ref_otsu));
      const nlohmann::json jp =
          score(cp, s_phase, thermo::masked_area_m2(cp.defect_mask, geo.footprint_m2) * 1e6,
                regions_p, thermo::classify_regions(cp, mask, ref_usm));
      // --variants: the same sequences with the fixed / chosen bin × threshold / half-max sizing.
      for (std::size_t vi = 0; vi < variants.size(); ++vi) {
        Variant& va = variants[vi];
        const std::size_t fi = va.chosen ? fsel_chosen : 0;
        thermo::PhaseImageConfig q = pc;
        q.invert = va.chosen ? invert_chosen : a.invert;
        thermo::ComparisonConfig cv_cmp = cmp;
        cv_cmp.sizing = va.sizing;
        cv_cmp.threshold = va.threshold;
        const cv::Mat r8v = thermo::phase_to_8bit(ref_phases[fi], geo.foreground, q);
        const cv::Mat a8v = thermo::phase_to_8bit(phases[fi], geo.foreground, q);
        const cv::Mat rbv = thermo::soft_blur(r8v, cv_cmp);
        for (int mth = 0; mth < 2; ++mth) {
          const thermo::GlueSegmentationConfig& sg = mth == 0 ? usm : otsu;
          const thermo::Comparison cvv = thermo::compare_with_reference(
              a8v, thermo::segment_glue(a8v, geo.foreground, sg), r8v,
              thermo::segment_glue(r8v, geo.foreground, sg), geo.foreground, cv_cmp, rbv, {}, heat,
              ref_heat);
          const auto rv = thermo::measure_regions(cvv.labels, cvv.num_regions, geo);
          double dm = 0;
          for (const auto& r : rv) dm += r.area_m2 * 1e6;
          score(cvv, mth == 0 ? va.usm : va.otsu, dm, rv, {});
        }
      }
      std::fprintf(stderr,
                   "view %2d part %d: |M| %6.0f |D| %6.0f FP %5.0f FN %5.0f  GT %6.1f mm² "
                   "det %6.1f mm²  (otsu FP %6.0f FN %5.0f)  %.1f ms, ppt %.2f s\n",
                   v, p, ju["m_px"].get<double>(), ju["d_px"].get<double>(),
                   ju["fp_px"].get<double>(), ju["fn_px"].get<double>(), gt_area_mm2, det_mm2,
                   jo["fp_px"].get<double>(), jo["fn_px"].get<double>(), ms_image.back(), pt);
      if (a.per_comparison) {
        per.push_back({{"view", v},
                       {"part", p},
                       {"usm", ju},
                       {"otsu", jo},
                       {"phase", jp},
                       {"regions", reg},
                       {"defects_in_view", truth.defect_ids.size()}});
      }
      if (!a.dump.empty()) {
        const std::string tag = "v" + std::to_string(v) + "_p" + std::to_string(p);
        if (p == 0) {
          std::ofstream col(a.dump + "/v" + std::to_string(v) + "_ref_column.txt");
          for (int r = 0; r < ref_phase.rows; ++r) {
            col << r << " " << ref_phase.at<float>(r, ref_phase.cols / 2) << " "
                << int(truth.glue.at<std::uint8_t>(r, ref_phase.cols / 2)) << " "
                << int(geo.foreground.at<std::uint8_t>(r, ref_phase.cols / 2)) << "\n";
          }
          write_png(a.dump, "v" + std::to_string(v) + "_ref_o8", ref8);
          write_png(a.dump, "v" + std::to_string(v) + "_ref_mask", ref_usm);
          write_png(a.dump, "v" + std::to_string(v) + "_ref_otsu", ref_otsu);
          if (!ref_prepared.bead.empty()) {
            write_png(a.dump, "v" + std::to_string(v) + "_ref_bead", ref_prepared.bead);
          }
          write_png(a.dump, "v" + std::to_string(v) + "_ref_truth_glue", ref_truth.glue);
        }
        write_png(a.dump, tag + "_o8", o8);
        write_png(a.dump, tag + "_mask", mask);
        write_png(a.dump, tag + "_defects", c.defect_mask);
        if (a.comparison == "gated") {
          cv::Mat pic = c.difference.clone();
          cv::Mat edge;
          cv::morphologyEx(c.defect_mask, edge, cv::MORPH_GRADIENT, cv::Mat());
          pic.setTo(0, edge);
          cv::morphologyEx(gt, edge, cv::MORPH_GRADIENT, cv::Mat());
          pic.setTo(255, edge);
          write_png(a.dump, tag + "_gated", pic);
        }
        write_png(a.dump, tag + "_gt", gt);
        write_png(a.dump, tag + "_truth_glue", truth.glue);
      }
    }
  }
  for (const auto& [key, acc] : sweep) {
    std::fprintf(stderr,
                 "sweep f %.3f Hz invert %d gain %4d: FP/|M| %.4f FN/|M| %.4f area error %.1f %% "
                 "(n %g, %g)\n",
                 ppt.frequencies_hz[key.first], key.second / 100000, key.second % 100000,
                 acc[0] / acc[2], acc[1] / acc[2], acc[4] > 0 ? acc[3] / acc[4] : 0.0, acc[2],
                 acc[4]);
  }
  // Per-defect breakdown (stderr): where FN and the area error come from.
  for (const auto& [name, sc] : {std::pair<const char*, const Scores*>{"usm", &s_usm},
                                 std::pair<const char*, const Scores*>{"otsu", &s_otsu},
                                 std::pair<const char*, const Scores*>{"phase", &s_phase}}) {
    auto line = [&](const std::string& key, const DefectTotals& t) {
      const auto j = t.json();
      std::fprintf(stderr,
                   "%s %-18s seen %3d detected %3d recall_px %.3f in M %.3f area err %6.1f %% "
                   "(signed %+6.1f %%, n %d)\n",
                   name, key.c_str(), t.seen, t.detected, j["recall_px"].get<double>(),
                   j["fraction_in_union_mask"].get<double>(),
                   j["area_error_pct"]["mean"].is_null()
                       ? -1.0
                       : j["area_error_pct"]["mean"].get<double>(),
                   j["signed_area_error_pct_mean"].is_null()
                       ? 0.0
                       : j["signed_area_error_pct_mean"].get<double>(),
                   static_cast<int>(t.area.v.size()));
    };
    line("all", sc->all_defects);
    for (const auto& [k, t] : sc->by_type) line("type " + k, t);
    for (const auto& [k, t] : sc->by_depth) line("depth " + k, t);
    for (const auto& [k, t] : sc->by_view) line("view " + k, t);
    std::fprintf(stderr, "%s false regions %d, %.1f mm²\n", name, sc->false_regions,
                 sc->false_region_mm2);
  }
  nlohmann::json oracle_json = nlohmann::json::array();
  for (const auto& [key, acc] : oracle) {
    const auto& [fi, gain, type] = key;
    const double frac = acc.gt > 0 ? acc.over / acc.gt : 0.0;
    std::fprintf(
        stderr, "oracle f %.3f Hz gain %4d %-9s: %.3f of the true pixels over the threshold%s\n",
        ppt.frequencies_hz[fi], gain, type.c_str(), frac,
        gain == static_cast<int>(pc.gain_levels_per_rad)
            ? (", mean |dphi| " + std::to_string(acc.dphi / std::max(1.0, acc.gt)) + " rad").c_str()
            : "");
    oracle_json.push_back({{"frequency_hz", ppt.frequencies_hz[fi]},
                           {"gain_levels_per_rad", gain},
                           {"type", type},
                           {"true_px", acc.gt},
                           {"fraction_over_threshold", frac}});
  }
  auto mean = [](const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x;
    return v.empty() ? 0.0 : s / v.size();
  };
  nlohmann::json doc = s_usm.json();
  doc["comparisons"] = a.parts * a.views;
  doc["ms_per_image"] = mean(ms_image);
  doc["sign_rejected_regions"] = sign_rejected;  // unsharp-mask path, --sign-test
  doc["heat_rejected_regions"] = heat_rejected;  // unsharp-mask path, --heat-test
  doc["heat_polarity_bright_bead"] = bright_bead;
  doc["heat_untested"] = heat_untested;
  doc["ppt_seconds_per_sequence"] = mean(ppt_s);
  doc["otsu"] = s_otsu.json();
  doc["phase"] = s_phase.json();
  doc["settings"] = {{"parts", a.parts},
                     {"views", a.views},
                     {"seed", a.seed},
                     {"noise_mk", a.noise_mk},
                     {"frames", a.frames},
                     {"fps", a.fps},
                     {"frequency_hz", a.frequency_hz},
                     {"gain_levels_per_rad", a.gain_levels_per_rad},
                     {"invert", a.invert},
                     {"lateral_scale", a.lateral_scale},
                     {"sizing", a.sizing},
                     {"choose_frequency", a.choose_frequency},
                     {"candidate_bins", a.candidate_bins},
                     {"sizing_fraction", a.sizing_fraction},
                     {"threshold", a.threshold},
                     {"contrast_fraction", a.contrast_fraction},
                     {"min_diff_threshold", a.min_diff_threshold},
                     {"contrast_window_px", a.contrast_window_px},
                     {"sign_test", a.sign_test},
                     {"heat_test", a.heat_test},
                     {"comparison", a.comparison},
                     {"gates", {{"first_s", a.gate_spec.first_s},
                                {"ratio", a.gate_spec.ratio},
                                {"count", a.gate_spec.count}}},
                     {"gated", {{"detect_snr", a.gated.detect_snr},
                                {"detect_contrast", a.gated.detect_contrast},
                                {"size_onset", a.gated.size_onset},
                                {"size_fraction", a.gated.size_fraction},
                                {"local_px", a.gated.local_px},
                                {"local_floor", a.gated.local_floor},
                                {"work_scale", a.gated.work_scale},
                                {"bead_relative", a.gated.bead_relative},
                                {"fit_missing_ends", a.gated.fit_missing_ends},
                                {"fit_a_bands", a.gated.fit_a_bands}}},
                     {"defects", defects_total},
                     {"width", cc.camera.width},
                     {"height", cc.camera.height},
                     {"ms_view_geometry", mean(ms_geometry)},
                     {"min_gt_area_mm2", a.min_gt_area_mm2}};
  if (a.per_comparison) doc["per_comparison"] = per;
  if (a.oracle_twin) doc["oracle_twin"] = oracle_json;
  if (n_candidates > 0) doc["frequency_choice"] = choices;
  if (!variants.empty()) {
    nlohmann::json jv = nlohmann::json::object();
    for (const Variant& va : variants) {
      jv[va.name] = {{"usm", va.usm.json()}, {"otsu", va.otsu.json()}};
      for (const auto& [mname, sc] : {std::pair<const char*, const Scores*>{"usm", &va.usm},
                                      std::pair<const char*, const Scores*>{"otsu", &va.otsu}}) {
        const auto j = sc->json();
        auto num = [](const nlohmann::json& x) { return x.is_null() ? -1.0 : x.get<double>(); };
        std::fprintf(stderr,
                     "variant %-16s %-4s FP/|M| %.4f / %.4f  FN/|M| %.4f / %.4f  FP/|D| %.3f  "
                     "FN/|D| %.3f  area err/defect %.1f %% (n %d)  per comparison %.1f %%  "
                     "detected %d of %d\n",
                     va.name.c_str(), mname, num(j["fp_over_m"]["mean"]),
                     num(j["fp_over_m"]["worst"]), num(j["fn_over_m"]["mean"]),
                     num(j["fn_over_m"]["worst"]), num(j["fp_over_d"]["mean"]),
                     num(j["fn_over_d"]["mean"]), num(j["area_error_pct"]["mean"]),
                     static_cast<int>(sc->all_defects.area.v.size()),
                     num(j["area_error_per_comparison_pct"]["mean"]), sc->all_defects.detected,
                     sc->all_defects.seen);
        for (const auto& [k, t] : sc->by_type) {
          const auto jt = t.json();
          std::fprintf(stderr, "variant %-16s %-4s   %-9s seen %3d det %3d recall_px %.3f area %.1f %%\n",
                       va.name.c_str(), mname, k.c_str(), t.seen, t.detected,
                       jt["recall_px"].get<double>(), num(jt["area_error_pct"]["mean"]));
        }
      }
    }
    doc["variants"] = jv;
  }
  const std::string out = doc.dump(2);
  std::printf("%s\n", out.c_str());
  if (!a.json.empty()) {
    std::ofstream f(a.json);
    if (!f) throw std::runtime_error("cannot write " + a.json);
    f << out << "\n";
  }
}

}  // namespace

// --- live: the simulated IR cell for cfrp-inspectd and the thermography commands ---------------
// `sim ir-cell`: one viewpoint of a simulated IR part served as a GigE Vision IR camera (looped
// sequence: ambient, flash, cooling) and a Modbus TCP flash controller; --config-out writes a
// cfrp-inspectd config for it. `thermo start|in-position|stop`: the DDS commands of a
// thermography scan (docs/thermography.md "Through the daemon"), answered from cfrp/status.
namespace {

std::atomic<bool> g_ir_cell_stop{false};
extern "C" void on_ir_cell_signal(int) { g_ir_cell_stop.store(true); }

struct IrCellLiveArgs {
  double defect_length_mm = 0;  // 0: the defect-free reference part
  std::uint64_t seed = 7;
  int view = 0, width = 320, height = 256, frames = 200;
  double fx = 400, fps = 100, skin_mm = 0.5, seconds = 0;
  std::string address = "127.0.0.1";
  int modbus_port = 1502;
  std::string config_out;
};

void write_daemon_config(const IrCellLiveArgs& a, const sim::IrCell& cell, int modbus_port) {
  const std::filesystem::path out(a.config_out);
  const std::filesystem::path dir = out.parent_path().empty() ? "." : out.parent_path();
  std::filesystem::create_directories(dir);
  geometry::write_ply(cell.mesh(), dir / "ir_blade.ply");
  const auto k = cell.camera().intrinsics();
  const geometry::Pose3 T = cell.view_pose(a.view);
  const Eigen::Quaterniond q(T.rotation());
  std::ofstream f(out);
  f.precision(17);
  f << "# cfrp-inspectd against `cfrp-inspect sim ir-cell` (written by it)\n"
    << "[service]\ncell = \"ir-sim\"\nstore = \"thermo-scans.db\"\nreport_dir = \"reports\"\n"
    << "[camera]\nid = \"no-fibre-camera\"\n"
    << "[pose]\nbind_address = \"127.0.0.1\"\nport = 0\n"
    << "[illumination]\ntransport = \"modbus\"\nhost = \"" << a.address
    << "\"\nport = " << modbus_port << "\n"
    << "[dds]\ninterface_address = \"127.0.0.1\"\nmulticast = false\npeers = [\"127.0.0.1\"]\n"
    << "[[part]]\nname = \"blade-ref\"\nmesh = \"ir_blade.ply\"\nthermography = \"side-blade\"\n"
    << "thermo_reference = true\n"
    << "[[part]]\nname = \"blade\"\nmesh = \"ir_blade.ply\"\nthermography = \"side-blade\"\n"
    << "[thermo]\nframes = " << a.frames << "\nfrequencies_hz = [" << a.fps / a.frames
    << "]\nmax_frames_before_flash = " << 2 * (a.frames + 6) + 20 << "\nframe_timeout_s = 1.0\n"
    << "[thermo.camera]\nid = \"" << a.address << "\"\nwidth = " << a.width
    << "\nheight = " << a.height << "\npixel_format = \"Mono16\"\nframe_rate_hz = " << a.fps
    << "\npacket_resend = false\npool_buffers = 64\nqueue_capacity = 48\n"
    << "[thermo.intrinsics]\nfx_px = " << k.fx << "\nfy_px = " << k.fy << "\ncx_px = " << k.cx
    << "\ncy_px = " << k.cy << "\n";
  if (a.width < 640) {  // the published pixel sizes scaled with the resolution
    const double r = a.width / 640.0;
    auto odd = [](double v) { return std::max(1, static_cast<int>(std::lround(v)) | 1); };
    f << "[thermo.segmentation]\nmedian_aperture_px = " << odd(13 * r)
      << "\nusm_kernel_px = " << odd(99 * r) << "\nmin_contour_area_px = " << 150 * r * r * 1.07
      << "\n[thermo.comparison]\nsoft_blur_px = " << odd(29 * r)
      << "\nmin_region_px = " << std::max(1, static_cast<int>(30 * r * r * 1.33)) << "\n";
  }
  f << "[[thermo.viewpoint]]\nindex = " << a.view << "\n[thermo.viewpoint.T_part_camera]\n"
    << "xyz_m = [" << T.translation().x() << ", " << T.translation().y() << ", "
    << T.translation().z() << "]\nq_wxyz = [" << q.w() << ", " << q.x() << ", " << q.y() << ", "
    << q.z() << "]\n";
  std::printf("wrote %s (and ir_blade.ply beside it)\n", out.c_str());
}

void run_ir_cell(const IrCellLiveArgs& a) {
  sim::IrCellConfig c;
  c.camera.width = a.width;
  c.camera.height = a.height;
  c.camera.fx = c.camera.fy = a.fx;
  c.camera.fps = a.fps;
  c.camera.frames_after_flash = a.frames;
  c.glue.depth_min_m = c.glue.depth_max_m = a.skin_mm * 1e-3;
  if (a.view < 0 || a.view >= c.views) throw UsageError("--view must be in 0 … 16");
  const sim::IrCell cell(c);
  std::vector<sim::GlueDefect> defects;
  if (a.defect_length_mm > 0) {
    sim::GlueDefect d;
    d.type = sim::GlueDefectType::kMissing;
    d.length_m = a.defect_length_mm * 1e-3;
    const double s = cell.perimeter_m() * a.view / c.views - d.length_m / 2;
    d.s_m = s < 0 ? s + cell.perimeter_m() : s;  // centred on the viewpoint
    defects.push_back(d);
  }
  const sim::IrPart part = cell.make_part(a.seed, defects);
  const sim::IrViewRenderer r(cell, part, a.view, 1);
  std::vector<std::vector<std::uint16_t>> frames = r.render_all();
  sim::IlluminationModel light;
  sim::ModbusIlluminationServer modbus(light, a.modbus_port, a.address.c_str());
  modbus.start();
  sim::GvCameraServerConfig sc;
  sc.address = a.address;
  sc.serial = "CFRP-SIM-IR";
  sc.width = a.width;
  sc.height = a.height;
  sc.frame_rate_hz = a.fps;
  sc.sequential = true;  // every sequence contiguous, even on a loaded machine
  sim::GvCameraServer camera(sc, std::move(frames));
  camera.start();
  if (!a.config_out.empty()) write_daemon_config(a, cell, modbus.port());
  std::printf(
      "serving viewpoint %d of the %s (seed %llu): IR camera %s (%dx%d Mono16, %g Hz, "
      "%d frames looped), flash controller Modbus %s:%d; Ctrl-C ends\n",
      a.view, defects.empty() ? "defect-free part" : "part with missing glue",
      static_cast<unsigned long long>(a.seed), a.address.c_str(), a.width, a.height, a.fps,
      r.num_frames(), a.address.c_str(), modbus.port());
  std::fflush(stdout);
  std::signal(SIGINT, on_ir_cell_signal);
  std::signal(SIGTERM, on_ir_cell_signal);
  const auto t0 = Clock::now();
  while (!g_ir_cell_stop.load() &&
         (a.seconds <= 0 || std::chrono::duration<double>(Clock::now() - t0).count() < a.seconds)) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  camera.stop();
  modbus.stop();
  std::printf("served %llu frames, %u flash(es)\n",
              static_cast<unsigned long long>(camera.frames_served()), light.status().flashes);
}

struct ThermoCommandArgs {
  std::string config, part;
  std::uint32_t viewpoint = 0;
  double timeout_s = 120;
};

// Sends one command and waits for the daemon's answer (a new status message); prints it and the
// defects published meanwhile. Throws std::runtime_error when the answer is a rejection/failure.
void run_thermo_command(daemon::CommandKind kind, const ThermoCommandArgs& a) {
  const daemon::DaemonConfig cfg = daemon::load_daemon_config(a.config);
  daemon::DdsDomain domain(cfg.dds);
  daemon::DdsCommandSender sender(domain);
  daemon::DdsMapSubscriber status(domain);
  daemon::DdsReader<cfrp_dds_Defect> defects(
      domain, &cfrp_dds_Defect_desc, daemon::topics::kDefects, daemon::QosProfile::kCommands);
  const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                        std::chrono::duration<double>(a.timeout_s));
  while (Clock::now() < until && (sender.matched_readers() == 0 || !status.last_status())) {
    status.wait_and_poll(100'000'000);
  }
  if (!status.last_status()) {
    throw std::runtime_error("no cfrp-inspectd answers on DDS (domain " +
                             std::to_string(cfg.dds.domain_id) + ", partition " +
                             cfg.dds.partition + ")");
  }
  const std::string before = status.last_status()->message;
  daemon::Command c;
  c.cell = cfg.cell;
  c.kind = kind;
  c.part = a.part;
  c.viewpoint = a.viewpoint;
  c.command_id = daemon::new_command_id();
  // Resent until the daemon acknowledges the id (a repeat is not carried out twice).
  const double left_s = std::chrono::duration<double>(until - Clock::now()).count();
  const std::optional<daemon::StatusReport> ack =
      daemon::send_acknowledged(sender, status, c, std::max(0.0, left_s));
  if (!ack) {
    throw std::runtime_error("the daemon did not acknowledge the command within --timeout-s");
  }
  std::string answer = ack->message != before ? ack->message : "";
  int received = 0;
  while (answer.empty() && Clock::now() < until) {
    status.wait_and_poll(100'000'000);
    defects.take([&](const cfrp_dds_Defect& d) {
      ++received;
      std::printf(
          "defect %s viewpoint %u #%u: %s, %.1f mm² (%u px), centroid (%.1f, %.1f, %.1f) mm, "
          "%u faces\n",
          d.scan_id, d.viewpoint, d.defect_index, d.kind, d.area_mm2, d.area_px, d.cx * 1e3,
          d.cy * 1e3, d.cz * 1e3, d.faces._length);
    });
    const auto s = status.last_status();
    if (s && s->message != before) {
      answer = s->message;
      break;
    }
  }
  if (answer.empty()) throw std::runtime_error("no answer from the daemon within --timeout-s");
  std::printf("%s\n", answer.c_str());
  // The station's answers (daemon/thermo_station.cc): anything else is a refusal or a failure.
  bool ok = false;
  switch (kind) {
    case daemon::CommandKind::kStartScan:
      ok = answer.rfind("thermography scan ", 0) == 0 ||
           answer.rfind("thermography: recording the reference library", 0) == 0;
      break;
    case daemon::CommandKind::kThermoInPosition:
      ok = answer.find(": accepted, ") != std::string::npos ||
           answer.find(": reference recorded") != std::string::npos;
      break;
    default:
      ok = answer.find(" done: ") != std::string::npos ||
           answer.find("' saved: ") != std::string::npos;
      break;
  }
  const bool failed = !ok;
  if (failed) throw std::runtime_error("the daemon did not carry the command out");
}

void add_live_commands(CLI::App& app) {
  CLI::App* sim = app.get_subcommand("sim");
  auto* cell = sim->add_subcommand(
      "ir-cell",
      "one viewpoint of the simulated IR cell as a GigE Vision IR camera + Modbus flash");
  auto a = std::make_shared<IrCellLiveArgs>();
  cell->add_option("--defect-length-mm", a->defect_length_mm,
                   "missing glue centred on the viewpoint (0: the defect-free reference part)")
      ->capture_default_str();
  cell->add_option("--seed", a->seed, "part seed")->capture_default_str();
  cell->add_option("--view", a->view, "viewpoint 0 … 16")->capture_default_str();
  cell->add_option("--width", a->width)->capture_default_str();
  cell->add_option("--height", a->height)->capture_default_str();
  cell->add_option("--fx", a->fx, "focal length (px)")->capture_default_str();
  cell->add_option("--fps", a->fps)->capture_default_str();
  cell->add_option("--frames", a->frames, "frames after the flash")->capture_default_str();
  cell->add_option("--skin-mm", a->skin_mm, "glue depth")->capture_default_str();
  cell->add_option("--address", a->address, "IPv4 address of both devices")->capture_default_str();
  cell->add_option("--modbus-port", a->modbus_port, "0: any")->capture_default_str();
  cell->add_option("--seconds", a->seconds, "0: until Ctrl-C")->capture_default_str();
  cell->add_option("--config-out", a->config_out, "write a cfrp-inspectd config for this cell");
  cell->callback([a] { run_ir_cell(*a); });

  auto* thermo = app.add_subcommand(
      "thermo", "thermography scan commands to cfrp-inspectd over DDS (docs/thermography.md)");
  thermo->require_subcommand(1);
  const struct {
    const char* name;
    const char* help;
    daemon::CommandKind kind;
  } kinds[] = {{"start", "START_SCAN --part (thermography or reference part)",
                daemon::CommandKind::kStartScan},
               {"in-position", "THERMO_IN_POSITION --viewpoint: flash, sequence, defects",
                daemon::CommandKind::kThermoInPosition},
               {"stop", "STOP_SCAN: close the scan / save the reference library",
                daemon::CommandKind::kStopScan}};
  for (const auto& k : kinds) {
    auto* c = thermo->add_subcommand(k.name, k.help);
    auto t = std::make_shared<ThermoCommandArgs>();
    c->add_option("--config", t->config, "the daemon's config file ([dds], cell)")->required();
    if (k.kind == daemon::CommandKind::kStartScan) c->add_option("--part", t->part)->required();
    if (k.kind == daemon::CommandKind::kThermoInPosition) {
      c->add_option("--viewpoint", t->viewpoint)->required();
    }
    c->add_option("--timeout-s", t->timeout_s)->capture_default_str();
    const daemon::CommandKind kind = k.kind;
    c->callback([t, kind] { run_thermo_command(kind, *t); });
  }
}

}  // namespace

void add_thermo_commands(CLI::App& app) {
  CLI::App* eval = app.get_subcommand("eval");
  auto* cmd = eval->add_subcommand(
      "thermo", "thermography: PPT, glue segmentation and comparison on the simulated IR cell");
  auto a = std::make_shared<EvalThermoArgs>();
  cmd->add_option("--parts", a->parts, "defective parts")->capture_default_str();
  cmd->add_option("--views", a->views, "viewpoints along the perimeter")->capture_default_str();
  cmd->add_option("--seed", a->seed, "seed of the parts, defects and noise")->capture_default_str();
  cmd->add_option("--noise-mk", a->noise_mk, "sensor noise σ (mK)")->capture_default_str();
  cmd->add_option("--frames", a->frames, "frames after the flash (N of the PPT)")
      ->capture_default_str();
  cmd->add_option("--fps", a->fps, "IR frame rate")->capture_default_str();
  cmd->add_option("--frequency-hz", a->frequency_hz, "PPT frequency")->capture_default_str();
  cmd->add_option("--gain", a->gain_levels_per_rad, "phase → 8-bit gain (levels/rad)")
      ->capture_default_str();
  cmd->add_option("--invert", a->invert, "phase → 8-bit polarity: true = less lag is darker")
      ->capture_default_str();
  cmd->add_option("--defects-per-part", a->defects_per_part, "random defects per part")
      ->capture_default_str();
  cmd->add_option("--threads", a->threads, "threads of the renderer and the PPT")
      ->capture_default_str();
  cmd->add_option("--min-gt-area-mm2", a->min_gt_area_mm2,
                  "comparisons with less true defect area are left out of the area error")
      ->capture_default_str();
  cmd->add_option("--sizing", a->sizing,
                  "defect extent: threshold (published), half-max (of each region's peak) or "
                  "hysteresis (down to --sizing-fraction of the threshold)")
      ->capture_default_str();
  cmd->add_option("--sizing-fraction", a->sizing_fraction,
                  "half-max: fraction of the peak; hysteresis: of the threshold")
      ->capture_default_str();
  cmd->add_flag("--choose-frequency", a->choose_frequency,
                "choose each viewpoint's PPT bin and polarity from the reference part's sequence");
  cmd->add_option("--threshold", a->threshold,
                  "detection threshold: fixed (published) | reference-contrast (a fraction of "
                  "the reference's own glue contrast, thermo/segmentation.h)")
      ->capture_default_str();
  cmd->add_option("--contrast-fraction", a->contrast_fraction,
                  "reference-contrast: threshold = this × the local glue contrast")
      ->capture_default_str();
  cmd->add_option("--min-diff-threshold", a->min_diff_threshold,
                  "reference-contrast: lowest threshold (8-bit levels)")
      ->capture_default_str();
  cmd->add_option("--contrast-window-px", a->contrast_window_px,
                  "reference-contrast: Gaussian window of the local contrast (odd)")
      ->capture_default_str();
  cmd->add_option("--sign-test", a->sign_test,
                  "drop regions whose sign of A - R contradicts where they lie (thermo/"
                  "segmentation.h, ComparisonConfig::sign_test)")
      ->capture_default_str();
  cmd->add_option("--heat-test", a->heat_test,
                  "drop regions whose reflected-heat index contradicts their phase (thermo/"
                  "heat_index.h, ComparisonConfig::heat_test)")
      ->capture_default_str();
  cmd->add_flag("--variants", a->variants,
                "also score the fixed and the chosen bin, each with threshold and half-max "
                "sizing, and the fixed bin with the reference-contrast threshold (both sizings)");
  cmd->add_option("--candidate-bins", a->candidate_bins, "--choose-frequency: bins 1 … this")
      ->capture_default_str();
  cmd->add_option("--json", a->json, "write the results here");
  cmd->add_option("--dump", a->dump, "write the 8-bit phase images and masks (PNG) here");
  cmd->add_flag("--per-comparison", a->per_comparison, "add every comparison to the JSON");
  cmd->add_option("--comparison", a->comparison,
                  "gated (default: thermo/gated_comparison.h) or phase (the published "
                  "comparison of PPT phase images); the other JSON blocks: \"phase\" is always "
                  "the published comparison, \"otsu\" the same with Otsu segmentation")
      ->check(CLI::IsMember({"phase", "gated"}));
  cmd->add_option("--gated-snr", a->gated.detect_snr, "gated: detection |E| ≥ this × noise");
  cmd->add_option("--gated-contrast", a->gated.detect_contrast,
                  "gated: detection |E| ≥ this × the bead's contrast");
  cmd->add_option("--gated-onset", a->gated.size_onset,
                  "gated: sizing gate, peak ≥ this × the peak at the detection gate");
  cmd->add_option("--gated-fraction", a->gated.size_fraction, "gated: sizing fraction of the peak");
  cmd->add_option("--gated-local", a->gated.local_px, "gated: local maximum radius (px)");
  cmd->add_option("--gated-floor", a->gated.local_floor, "gated: floor × plateau");
  cmd->add_option("--gated-bead-relative", a->gated.bead_relative,
                  "gated: size against R's bead (true|false)");
  cmd->add_option("--gated-fit-missing-ends", a->gated.fit_missing_ends,
                  "gated: a missing stretch's ends by a blurred box fitted along the bead "
                  "(true|false)");
  cmd->add_option("--gated-fit-a-bands", a->gated.fit_a_bands,
                  "gated: excess strips and thin or porous stretches sized to A's own bead by "
                  "band fits across it in A and R (true|false)");
  cmd->add_option("--gated-scale", a->gated.work_scale, "gated: analysis at 1/this size");
  cmd->add_option("--gated-missing", a->gated.missing_contrast,
                  "gated: kind missing_glue where the peak ≥ this × the bead's contrast");
  cmd->add_option("--gate-first", a->gate_spec.first_s, "gated: first gate's start (s)");
  cmd->add_option("--gate-ratio", a->gate_spec.ratio, "gated: each gate this much longer");
  cmd->add_option("--gate-count", a->gate_spec.count, "gated: number of gates");
  cmd->add_option("--lateral-scale", a->lateral_scale,
                  "diagnostics: scale the simulated in-plane diffusivities (lateral blur σ² ∝ it)")
      ->capture_default_str();
  cmd->add_flag("--oracle-twin", a->oracle_twin,
                "diagnostics: score each defect against its part's defect-free twin");
  cmd->add_option("--sweep-frequencies", a->sweep_frequencies,
                  "diagnostics: also score these frequencies × polarity × gain (stderr)");
  cmd->add_option("--sweep-gains", a->sweep_gains, "gains (levels/rad) of the sweep")
      ->capture_default_str();
  cmd->callback([a] { run_eval_thermo(*a); });
  add_live_commands(app);
}

}  // namespace cfrp::tools
