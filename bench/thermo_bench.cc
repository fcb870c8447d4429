// cfrp-bench thermo-seg: one 640×512 phase image through phase → 8-bit, glue segmentation
// (published defaults), comparison with the reference (its masks and soft blur precomputed, as
// the reference library stores them; also timed with the reference blurred per image) and the
// defect regions with their areas on the mesh (view geometry precomputed per viewpoint). One
// core (cv::setNumThreads(1)); median of --repeat runs. The image: a synthetic glue bead (dark,
// 30 px, meandering) over an air-backed skin whose phase drifts with depth, noise, a 20 %
// background border; the part has a 60 px gap in the bead. The comparison runs the sign and
// the heat tests (ComparisonConfig defaults; synthetic heat indices). Acceptance (issue 8):
// ≤ 30 ms. The gated comparison (thermo/gated_comparison.h, the default of the daemon and the
// evaluation) is timed the same way: phase → 8-bit → segmentation → compare_gated on the
// default 11 gates (synthetic gate images of the same bead and gap, and beside the gap an
// excess strip and a thin stretch, whose sizing fits the bands across the bead in A and R: the
// interface shows with exp(−τ/t) and spreads with σ² = 2αt) → areas.
// Reports wall time and the thread's CPU time (on a loaded machine the wall time includes the
// time the thread waited for the core).
//
// cfrp-bench ppt: PPT phase of a --frames × WxH 16-bit sequence (default 1500 × 640×512, the
// acceptance figure of issue 8: ≤ 1.5 s on two cores), streamed frame by frame through
// thermo::PptAccumulator with 1 and 2 threads, per method (direct, goertzel). The frames come
// from a pool of --pool distinct synthetic cooling frames (64 × 640 KB, larger than the caches)
// cycled in order, so every add_frame reads a frame from memory as a camera's would arrive; the
// pool is generated before timing. Reports the median of --repeat runs (wall clock and the
// process CPU time), seconds per sequence and frames/s; then the reflected-heat index of the
// same frames (thermo/heat_index.h, one thread), which the daemon computes beside the PPT.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <string>
#include <vector>

#include "bench/benches.h"
#include "mapping/surface_projector.h"
#include "thermo/defects.h"
#include "thermo/gated_comparison.h"
#include "thermo/heat_index.h"
#include "thermo/ppt.h"
#include "thermo/segmentation.h"

namespace cfrp::bench {
namespace {

double process_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

}  // namespace

int run_ppt(int argc, char** argv) {
  CLI::App app{"cfrp-bench ppt: PPT phase of an IR sequence (seconds per sequence)"};
  std::string json_path, resolution = "640x512", methods = "direct,goertzel", thread_list = "1,2";
  int frames = 1500, pool = 64, repeat = 3;
  double fps = 60.0;
  app.add_option("--json", json_path, "write results as JSON to FILE");
  app.add_option("--resolution", resolution, "WxH")->capture_default_str();
  app.add_option("--frames", frames, "frames N of the sequence")->capture_default_str();
  app.add_option("--fps", fps, "frame rate (sets Δt and so the bin of 0.04 Hz)")
      ->capture_default_str();
  app.add_option("--pool", pool, "distinct frames cycled")->capture_default_str();
  app.add_option("--methods", methods, "direct,goertzel")->capture_default_str();
  app.add_option("--threads", thread_list, "thread counts")->capture_default_str();
  app.add_option("--repeat", repeat, "runs per case (median)")->check(CLI::PositiveNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  std::vector<std::pair<int, int>> res;
  if (!parse_resolutions(resolution, 8, "ppt", res) || res.size() != 1 || frames < 8 || pool < 1) {
    std::fprintf(stderr, "cfrp-bench ppt: want one --resolution, --frames ≥ 8, --pool ≥ 1\n");
    return 2;
  }
  const auto [w, h] = res[0];
  // Synthetic cooling frames: per pixel A/√t + noise, A from a smooth pattern.
  std::vector<cv::Mat> frame_pool;
  std::mt19937 rng(1);
  std::normal_distribution<float> noise(0.f, 40.f);
  for (int k = 0; k < pool; ++k) {
    cv::Mat f(h, w, CV_16UC1);
    const double t = (k + 1) * (static_cast<double>(frames) / pool) / fps;
    for (int r = 0; r < h; ++r) {
      auto* row = f.ptr<std::uint16_t>(r);
      for (int u = 0; u < w; ++u) {
        const double a = 4000.0 * (1.0 + 0.3 * std::sin(0.02 * u) * std::cos(0.03 * r));
        row[u] = cv::saturate_cast<std::uint16_t>(8000.0 + a / std::sqrt(t) + noise(rng));
      }
    }
    frame_pool.push_back(f);
  }
  nlohmann::json doc = {{"cpu", cpu_name()}, {"width", w},   {"height", h},
                        {"frames", frames},  {"fps", fps},   {"frequency_hz", 0.04},
                        {"repeat", repeat},  {"pool", pool}, {"runs", nlohmann::json::array()}};
  std::printf("%-9s %7s %12s %12s %10s\n", "method", "threads", "s/sequence", "cpu s", "frames/s");
  for (const auto& mname : split_list(methods)) {
    for (const auto& tname : split_list(thread_list)) {
      thermo::PptConfig c;
      c.frame_period_s = 1.0 / fps;
      c.num_frames = frames;
      c.frequencies_hz = {1.0 / (frames / fps)};
      try {
        c.method = thermo::parse_ppt_method(mname);
        c.threads = std::stoi(tname);
        thermo::PptAccumulator acc(c, w, h);
      } catch (const std::exception& e) {
        std::fprintf(stderr, "cfrp-bench ppt: %s\n", e.what());
        return 2;
      }
      thermo::PptAccumulator acc(c, w, h);
      std::vector<double> wall, cpu;
      double checksum = 0;
      for (int rep = 0; rep < repeat; ++rep) {
        acc.reset();
        const double c0 = process_cpu_s();
        const auto t0 = std::chrono::steady_clock::now();
        for (int k = 0; k < frames; ++k) acc.add_frame(frame_pool[k % pool]);
        const auto res_ppt = acc.result();
        wall.push_back(
            std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
        cpu.push_back(process_cpu_s() - c0);
        checksum = res_ppt.phase[0].at<float>(h / 2, w / 2);
      }
      const double s = median(wall);
      std::printf("%-9s %7d %12.3f %12.3f %10.0f\n", mname.c_str(), c.threads, s, median(cpu),
                  frames / s);
      doc["runs"].push_back({{"method", mname},
                             {"threads", c.threads},
                             {"seconds_per_sequence", s},
                             {"cpu_seconds", median(cpu)},
                             {"frames_per_s", frames / s},
                             {"phase_centre_rad", checksum}});
    }
  }
  {
    // The reflected-heat index the daemon computes from the same frames (thermo/heat_index.h,
    // one thread: 8 baseline frames and the sequence).
    thermo::HeatIndexAccumulator heat(w, h);
    std::vector<double> wall;
    double checksum = 0;
    for (int rep = 0; rep < repeat; ++rep) {
      heat.reset();
      const auto t0 = std::chrono::steady_clock::now();
      for (int k = 0; k < 8; ++k) heat.add_baseline(frame_pool[k % pool]);
      for (int k = 0; k < frames; ++k) heat.add_frame(frame_pool[k % pool]);
      const cv::Mat hi = heat.result();
      wall.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      checksum = hi.at<float>(h / 2, w / 2);
    }
    const double s = median(wall);
    std::printf("%-9s %7d %12.3f %12s %10.0f\n", "heat", 1, s, "-", frames / s);
    doc["heat_index"] = {{"threads", 1}, {"seconds_per_sequence", s}, {"frames_per_s", frames / s},
                         {"index_centre", checksum}};
  }
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    if (!out) {
      std::fprintf(stderr, "cfrp-bench ppt: cannot write %s\n", json_path.c_str());
      return 1;
    }
    out << doc.dump(2) << "\n";
  }
  return 0;
}

}  // namespace cfrp::bench

namespace cfrp::bench {

int run_thermo_seg(int argc, char** argv) {
  CLI::App app{"cfrp-bench thermo-seg: segmentation + comparison + areas per phase image"};
  std::string json_path;
  int repeat = 31;
  app.add_option("--json", json_path, "write results as JSON to FILE");
  app.add_option("--repeat", repeat, "runs (median)")->check(CLI::PositiveNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  const int w = 640, h = 512;
  cv::setNumThreads(1);
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.f, 0.004f);
  auto make_phase = [&](bool gap) {
    cv::Mat p(h, w, CV_32FC1);
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) {
        const bool bead =
            std::abs(v - 256 - 12 * std::sin(u / 90.0)) < 15 && !(gap && u >= 300 && u < 360);
        p.at<float>(v, u) =
            static_cast<float>(-1.35 + 0.25 * u / w + (bead ? 0.35 : 0.0)) + noise(rng);
      }
    }
    return p;
  };
  const cv::Mat phase_r = make_phase(false), phase_a = make_phase(true);
  // View geometry of a plate seen from 0.3 m (footprints ≈ 0.14 mm²), border rows off the part.
  const geometry::TriangleMesh plate(
      {{-0.2f, -0.085f, 0.f}, {0.2f, -0.085f, 0.f}, {0.2f, 0.085f, 0.f}, {-0.2f, 0.085f, 0.f}},
      {{0, 1, 2}, {0, 2, 3}});
  auto proj = mapping::make_surface_projector("raster", plate);
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 800;
  k.cx = (w - 1) / 2.0;
  k.cy = (h - 1) / 2.0;
  const geometry::PinholeCamera cam(k);
  const auto T = geometry::look_at({0, 0, 0.3}, {0, 0, 0}, Eigen::Vector3d::UnitX());
  const thermo::ViewGeometry geo = thermo::compute_view_geometry(*proj, cam, T);
  const thermo::GlueSegmentationConfig sc;
  thermo::GlueSegmentationConfig oc;
  oc.method = thermo::GlueThresholdMethod::kOtsu;
  const thermo::ComparisonConfig cc;
  thermo::ComparisonConfig hc = cc;  // half-maximum sizing (segmentation.h)
  hc.sizing = thermo::DefectSizing::kHalfMaximum;
  const cv::Mat r8 = thermo::phase_to_8bit(phase_r, geo.foreground);
  const cv::Mat mr = thermo::segment_glue(r8, geo.foreground, sc);
  const cv::Mat rb = thermo::soft_blur(r8, cc);
  // Reflected-heat indices for the heat test (its cost does not depend on the values): the
  // reference's bead reflects less, the gap of A more.
  cv::Mat heat_r(h, w, CV_32FC1, cv::Scalar(1.5f));
  heat_r.setTo(1.2f, mr);
  cv::Mat heat_a = heat_r.clone();
  heat_a.setTo(1.5f, thermo::segment_glue(thermo::phase_to_8bit(phase_a, geo.foreground),
                                          geo.foreground, sc) == 0);
  // Gate images: 1 + exp(−0.6 s / t) · blur_σ(t)(interface), σ² = 2 · 12 px²/s · t, 0.2 % noise.
  const thermo::GateSpec spec;
  const double dt = 1.0 / 60;
  const std::vector<double> times = spec.mean_times_s(dt);
  auto make_gates = [&](bool gap, std::uint64_t seed) {
    cv::Mat interface(h, w, CV_32FC1);
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) {
        const double n = v - 256 - 12 * std::sin(u / 90.0);  // across the bead
        const bool bead = std::abs(n) < 15 && !(gap && u >= 300 && u < 360);
        // A's defects beside the gap: an excess strip 10 px beyond the bead's lower edge and a
        // stretch of thin glue (reflecting half of what air does).
        const bool excess = gap && u >= 440 && u < 520 && n >= 15 && n < 25;
        const bool thin = gap && u >= 120 && u < 180 && std::abs(n) < 15;
        interface.at<float>(v, u) = thin ? 0.5f : (bead || excess) ? 0.f : 1.f;
      }
    }
    cv::RNG grng(seed);
    std::vector<cv::Mat> out;
    for (double t : times) {
      cv::Mat b, n(h, w, CV_32FC1);
      const double sigma = std::sqrt(2 * 12.0 * t);
      cv::GaussianBlur(interface, b, cv::Size(0, 0), sigma, sigma, cv::BORDER_REPLICATE);
      grng.fill(n, cv::RNG::NORMAL, 0.0, 0.002);
      cv::Mat g = 1.0 + std::exp(-0.6 / t) * b + n;
      g.setTo(0, geo.foreground == 0);
      out.push_back(g);
    }
    return out;
  };
  const std::vector<cv::Mat> gates_r = make_gates(false, 1), gates_a = make_gates(true, 2);
  // R's side once per reference view (like its masks and blur above); its cost, with the
  // bead's outline, is per reference view and scan, not per image.
  const auto t_prep0 = std::chrono::steady_clock::now();
  const thermo::GatedReference prepared = thermo::prepare_gated_reference(gates_r, times);
  const double ms_prepare = std::chrono::duration<double, std::milli>(
                                std::chrono::steady_clock::now() - t_prep0)
                                .count();
  std::vector<double> t_all, t_ref_blur, t_seg, t_otsu, cpu_all, t_half, cpu_half, t_gated,
      cpu_gated;
  int regions_gated = 0;
  double area_gated_mm2 = 0;
  auto thread_cpu_ms = [] {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return 1e3 * static_cast<double>(ts.tv_sec) + 1e-6 * static_cast<double>(ts.tv_nsec);
  };
  int regions = 0;
  double area_mm2 = 0;
  for (int i = 0; i < repeat; ++i) {
    const double c0 = thread_cpu_ms();
    auto t0 = std::chrono::steady_clock::now();
    const cv::Mat a8 = thermo::phase_to_8bit(phase_a, geo.foreground);
    const cv::Mat ma = thermo::segment_glue(a8, geo.foreground, sc);
    auto t1 = std::chrono::steady_clock::now();
    const auto c = thermo::compare_with_reference(a8, ma, r8, mr, geo.foreground, cc, rb, {},
                                                  heat_a, heat_r);
    const auto reg = thermo::measure_regions(c.labels, c.num_regions, geo);
    auto t2 = std::chrono::steady_clock::now();
    cpu_all.push_back(thread_cpu_ms() - c0);
    const auto c2 = thermo::compare_with_reference(a8, ma, r8, mr, geo.foreground, cc);
    const auto reg2 = thermo::measure_regions(c2.labels, c2.num_regions, geo);
    auto t3 = std::chrono::steady_clock::now();
    const cv::Mat mo = thermo::segment_glue(a8, geo.foreground, oc);
    auto t4 = std::chrono::steady_clock::now();
    // Segmentation + comparison with half-maximum sizing + areas.
    const double c5 = thread_cpu_ms();
    const auto t5 = std::chrono::steady_clock::now();
    const cv::Mat ah = thermo::phase_to_8bit(phase_a, geo.foreground);
    const cv::Mat mh = thermo::segment_glue(ah, geo.foreground, sc);
    const auto ch = thermo::compare_with_reference(ah, mh, r8, mr, geo.foreground, hc, rb);
    const auto regh = thermo::measure_regions(ch.labels, ch.num_regions, geo);
    const auto t6 = std::chrono::steady_clock::now();
    cpu_half.push_back(thread_cpu_ms() - c5);
    (void)regh;
    // The gated comparison: segmentation + compare_gated + areas (the kinds come with it).
    const double c7 = thread_cpu_ms();
    const auto t7 = std::chrono::steady_clock::now();
    const cv::Mat ag = thermo::phase_to_8bit(phase_a, geo.foreground);
    const cv::Mat mg = thermo::segment_glue(ag, geo.foreground, sc);
    const auto cg = thermo::compare_gated(gates_a, prepared, geo.foreground, mg, mr);
    const auto regg = thermo::measure_regions(cg.labels, cg.num_regions, geo);
    const auto t8 = std::chrono::steady_clock::now();
    cpu_gated.push_back(thread_cpu_ms() - c7);
    regions_gated = cg.num_regions;
    area_gated_mm2 = 0;
    for (const auto& r : regg) area_gated_mm2 += r.area_m2 * 1e6;
    auto ms = [](auto a, auto b) {
      return std::chrono::duration<double, std::milli>(b - a).count();
    };
    t_seg.push_back(ms(t0, t1));
    t_all.push_back(ms(t0, t2));
    t_ref_blur.push_back(ms(t0, t1) + ms(t2, t3));
    t_otsu.push_back(ms(t3, t4));
    t_half.push_back(ms(t5, t6));
    t_gated.push_back(ms(t7, t8));
    regions = c.num_regions;
    area_mm2 = 0;
    for (const auto& r : reg) area_mm2 += r.area_m2 * 1e6;
    (void)reg2;
    (void)mo;
  }
  const nlohmann::json doc = {{"cpu", cpu_name()},
                              {"width", w},
                              {"height", h},
                              {"repeat", repeat},
                              {"ms_per_image", median(t_all)},
                              {"cpu_ms_per_image", median(cpu_all)},
                              {"ms_segmentation", median(t_seg)},
                              {"ms_per_image_reference_blurred_per_image", median(t_ref_blur)},
                              {"ms_otsu_segmentation", median(t_otsu)},
                              {"ms_per_image_half_max", median(t_half)},
                              {"cpu_ms_per_image_half_max", median(cpu_half)},
                              {"regions", regions},
                              {"defect_area_mm2", area_mm2},
                              {"ms_per_image_gated", median(t_gated)},
                              {"cpu_ms_per_image_gated", median(cpu_gated)},
                              {"ms_prepare_gated_reference", ms_prepare},
                              {"gates", spec.count},
                              {"regions_gated", regions_gated},
                              {"defect_area_mm2_gated", area_gated_mm2}};
  std::printf("%s\n", doc.dump(2).c_str());
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    if (!out) {
      std::fprintf(stderr, "cfrp-bench thermo-seg: cannot write %s\n", json_path.c_str());
      return 1;
    }
    out << doc.dump(2) << "\n";
  }
  return 0;
}

}  // namespace cfrp::bench
