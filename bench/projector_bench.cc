// cfrp-bench projector: SurfaceProjector backends over real scan paths, single thread.
//
// For each part (the three procedural parts and $CFRP_DATA_DIR/meshes/plate_holes.STL, in mm)
// × resolution × backend: project along a coverage scan path (plan_path, 0.15 m stand-off,
// 800×400-equivalent camera with fx = 1.25 × width, i.e. a 120 × 60 mm footprint at every
// resolution), time every frame (wall clock and thread CPU time), report the median fps (with
// --passes P, each pose's time is the best of P passes over the path). Every backend produces
// the same outputs (ids, depth, part-frame points, barycentrics; --mode depth for ids + depth only).
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "bench/benches.h"
#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "mapping/surface_projector.h"
#include "sim/parts.h"
#include "sim/scan_path.h"

namespace cfrp::bench {
namespace {

struct Part {
  std::string name;
  geometry::TriangleMesh mesh;
};

std::filesystem::path data_dir() {
  if (const char* env = std::getenv("CFRP_DATA_DIR")) return env;
#ifdef CFRP_DEFAULT_DATA_DIR
  return CFRP_DEFAULT_DATA_DIR;
#else
  return std::filesystem::path("..") / "shared" / "data";
#endif
}

geometry::CameraIntrinsics camera_for(int w, int h) {
  geometry::CameraIntrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 1.25 * w;  // 800 px → fx = 1000 px
  k.cx = 0.5 * w - 0.5;
  k.cy = 0.5 * h - 0.5;
  return k;
}

// CPU time of the calling thread (s): unlike wall time it does not count the time the thread
// waits for a core, so it stays meaningful on a loaded machine.
double thread_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

std::size_t distinct_ids(const mapping::ProjectionBuffers& b, std::vector<std::uint32_t>& stamp,
                         std::uint32_t frame) {
  std::size_t n = 0;
  for (std::size_t i = 0; i < b.num_pixels(); ++i) {
    const std::int32_t id = b.triangle_id[i];
    if (id >= 0 && stamp[static_cast<std::size_t>(id)] != frame) {
      stamp[static_cast<std::size_t>(id)] = frame;
      ++n;
    }
  }
  return n;
}

}  // namespace

int run_projector(int argc, char** argv) {
  CLI::App app{"cfrp-bench projector: SurfaceProjector backends (median fps, single thread)"};
  std::string json_path;
  std::string parts_arg = "three_hills,spherical_bump,complex_part,plate_holes";
  std::string res_arg = "400x200,800x400";
  std::string backends_arg;
  std::string mode_arg = "surface";
  int poses = 200;
  int slow_poses = 0;
  int passes = 1;
  app.add_option("--json", json_path, "write results as JSON to FILE");
  app.add_option("--parts", parts_arg, "comma-separated parts (procedural names, plate_holes)");
  app.add_option("--poses", poses, "poses along the scan path (≥ 1)")->check(CLI::PositiveNumber);
  app.add_option("--resolutions", res_arg, "comma-separated WxH");
  app.add_option("--backends", backends_arg, "comma-separated backends (default: all available)");
  app.add_option("--mode", mode_arg, "surface (ids, depth, points, barycentrics) or depth");
  app.add_option("--passes", passes,
                 "passes over the path; each pose's time is the best of its passes (robust on a "
                 "shared machine: preemption only lengthens a time)")
      ->check(CLI::PositiveNumber);
  app.add_option("--slow-poses", slow_poses,
                 "poses for the baselines rect and scanline-all (0 = same as --poses)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  mapping::ProjectionMode mode;
  if (mode_arg == "surface") {
    mode = mapping::ProjectionMode::kSurface;
  } else if (mode_arg == "depth") {
    mode = mapping::ProjectionMode::kDepthOnly;
  } else {
    std::fprintf(stderr, "cfrp-bench projector: --mode must be surface or depth\n");
    return 2;
  }
  std::vector<std::pair<int, int>> resolutions;
  if (!parse_resolutions(res_arg, 1, "projector", resolutions)) return 2;
  const std::vector<std::string> available = mapping::available_backends();
  std::vector<std::string> backends = backends_arg.empty() ? available : split_list(backends_arg);
  for (const auto& b : backends) {
    if (std::find(available.begin(), available.end(), b) == available.end()) {
      std::fprintf(stderr, "cfrp-bench projector: backend '%s' not available here\n", b.c_str());
      return 2;
    }
  }

  std::vector<Part> parts;
  for (const auto& name : split_list(parts_arg)) {
    if (name == "plate_holes") {
      const auto path = data_dir() / "meshes" / "plate_holes.STL";
      try {
        parts.push_back({name, geometry::load_mesh(path, {}).mesh});
      } catch (const std::exception& e) {
        std::fprintf(stderr, "cfrp-bench projector: skipping plate_holes: %s\n", e.what());
      }
      continue;
    }
    auto mesh = sim::make_named_part(name);
    if (!mesh) {
      std::fprintf(stderr, "cfrp-bench projector: unknown part '%s'\n", name.c_str());
      return 2;
    }
    parts.push_back({name, std::move(*mesh)});
  }

  nlohmann::json results = nlohmann::json::array();
  nlohmann::json prep = nlohmann::json::array();
  std::printf("cpu: %s\nmode: %s, single thread, median over poses along a coverage path\n\n",
              cpu_name(), mode_arg.c_str());
  std::printf("%-15s %-8s %-14s %6s %11s %11s %9s %7s %12s\n", "part", "size", "backend",
              "poses", "fps_median", "cpu_fps", "x_embree", "faces", "faces_in_view");
  for (const Part& part : parts) {
    // A real coverage path planned for the 800×400 reference camera; poses evenly spaced.
    sim::ScanPathConfig sc;
    sc.kind = sim::PathKind::kCoverage;
    sc.standoff_m = 0.15;
    const sim::Trajectory traj = sim::plan_path(part.mesh, camera_for(800, 400), sc);
    std::vector<geometry::Pose3> path;
    const std::size_t ns = traj.T_part_camera.size();
    for (int i = 0; i < poses; ++i) {
      const std::size_t k = ns <= 1 ? 0 : (static_cast<std::size_t>(i) * (ns - 1)) / std::max(1, poses - 1);
      path.push_back(traj.T_part_camera[k]);
    }
    // Preprocessing: wall time of constructing the projector (per-part tables, clusters, BVH),
    // median of 5 constructions (the machine is shared; single constructions are noisy).
    std::vector<std::unique_ptr<mapping::SurfaceProjector>> projectors;
    for (const auto& b : backends) {
      std::vector<double> ms;
      for (int rep = 0; rep < 5; ++rep) {
        const auto t0 = std::chrono::steady_clock::now();
        auto p = mapping::make_surface_projector(b, part.mesh);
        ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                         .count());
        if (rep == 0) projectors.push_back(std::move(p));
      }
      prep.push_back({{"part", part.name}, {"backend", b}, {"ms_median", median(ms)},
                      {"ms_min", *std::min_element(ms.begin(), ms.end())}});
    }
    for (const auto& [w, h] : resolutions) {
      const geometry::PinholeCamera cam(camera_for(w, h));
      mapping::ProjectionBuffers buf;
      // Faces in view: distinct triangle ids per frame; the raster's work counters per frame.
      double faces_in_view = 0;
      mapping::ProjectionStats work_sum{};
      {
        auto ref = mapping::make_surface_projector("raster", part.mesh);
        std::vector<std::uint32_t> stamp(part.mesh.num_faces(), 0);
        std::uint32_t frame = 0;
        for (const auto& T : path) {
          if (ref->project(cam, T, mode, buf) != mapping::ProjectionStatus::kOk) {
            std::fprintf(stderr, "cfrp-bench projector: projection failed\n");
            return 1;
          }
          faces_in_view += static_cast<double>(distinct_ids(buf, stamp, ++frame));
          const mapping::ProjectionStats st = ref->last_stats();
          work_sum.clusters_tested += st.clusters_tested;
          work_sum.clusters_drawn += st.clusters_drawn;
          work_sum.triangles_setup += st.triangles_setup;
          work_sum.triangles_rasterized += st.triangles_rasterized;
        }
        faces_in_view /= static_cast<double>(path.size());
      }
      const double per_frame = 1.0 / static_cast<double>(path.size());
      const nlohmann::json work = {
          {"clusters_tested", static_cast<double>(work_sum.clusters_tested) * per_frame},
          {"clusters_drawn", static_cast<double>(work_sum.clusters_drawn) * per_frame},
          {"triangles_setup", static_cast<double>(work_sum.triangles_setup) * per_frame},
          {"triangles_rasterized", static_cast<double>(work_sum.triangles_rasterized) * per_frame}};
      std::map<std::string, double> fps, cpu_fps;
      for (std::size_t bi = 0; bi < backends.size(); ++bi) {
        // One backend after the other over the whole path: each runs with its own data warm in
        // the caches, as in a real process (alternating backends pose by pose makes every one
        // evict the other's tables and halves the rasterizer's rate).
        const std::string& b = backends[bi];
        mapping::SurfaceProjector& p = *projectors[bi];
        const bool slow = b == "rect" || b == "scanline-all";
        const std::size_t n =
            slow && slow_poses > 0 ? std::min<std::size_t>(path.size(), slow_poses) : path.size();
        const std::size_t stride = path.size() / n;
        for (int warm = 0; warm < 3; ++warm) (void)p.project(cam, path[0], mode, buf);
        std::vector<double> times(n, 1e30), cpu_times(n, 1e30);
        for (std::size_t k = 0; k < n * static_cast<std::size_t>(passes); ++k) {
          const std::size_t i = k % n;
          const auto& T = path[i * stride];
          const double c0 = thread_cpu_s();
          const auto t0 = std::chrono::steady_clock::now();
          const auto status = p.project(cam, T, mode, buf);
          const auto t1 = std::chrono::steady_clock::now();
          const double c1 = thread_cpu_s();
          if (status != mapping::ProjectionStatus::kOk) {
            std::fprintf(stderr, "cfrp-bench projector: %s failed: %s\n", b.c_str(),
                         mapping::to_string(status));
            return 1;
          }
          times[i] = std::min(times[i], std::chrono::duration<double>(t1 - t0).count());
          cpu_times[i] = std::min(cpu_times[i], c1 - c0);
        }
        const double f = 1.0 / median(times);
        const double f_cpu = 1.0 / median(cpu_times);
        fps[b] = f;
        cpu_fps[b] = f_cpu;
        results.push_back({{"part", part.name}, {"width", w}, {"height", h}, {"backend", b},
                           {"fps_median", f}, {"cpu_fps_median", f_cpu},
                           {"faces", part.mesh.num_faces()},
                           {"faces_in_view_mean", faces_in_view}, {"poses", n},
                           {"passes", passes},
                           {"raster_work_per_frame", work}});
      }
      std::printf("%-15s %4dx%-4d raster work per frame: clusters %.0f tested / %.0f drawn, "
                  "triangles %.0f set up / %.0f rasterized\n",
                  part.name.c_str(), w, h, work["clusters_tested"].get<double>(),
                  work["clusters_drawn"].get<double>(), work["triangles_setup"].get<double>(),
                  work["triangles_rasterized"].get<double>());
      for (const auto& b : backends) {
        const bool slow = b == "rect" || b == "scanline-all";
        const std::size_t n =
            slow && slow_poses > 0 ? std::min<std::size_t>(path.size(), slow_poses) : path.size();
        const double ratio = fps.count("embree-packet") ? fps[b] / fps["embree-packet"] : 0.0;
        std::printf("%-15s %4dx%-4d %-14s %6zu %11.1f %11.1f %9.2f %7zu %12.1f\n",
                    part.name.c_str(), w, h, b.c_str(), n, fps[b], cpu_fps[b], ratio,
                    part.mesh.num_faces(), faces_in_view);
      }
    }
  }
  std::printf("\npreprocessing (construction, ms, median / min of 5):\n");
  for (const auto& p : prep) {
    std::printf("  %-15s %-14s %8.2f %8.2f\n", p["part"].get<std::string>().c_str(),
                p["backend"].get<std::string>().c_str(), p["ms_median"].get<double>(),
                p["ms_min"].get<double>());
  }
  if (!json_path.empty()) {
    nlohmann::json doc = {{"cpu", cpu_name()}, {"mode", mode_arg}, {"threads", 1},
                          {"camera", "fx = fy = 1.25 * width, stand-off 0.15 m (120 x 60 mm)"},
                          {"path", "sim::plan_path coverage, poses evenly spaced"},
                          {"results", results}, {"preprocessing_ms", prep}};
    std::ofstream out(json_path);
    if (!out) {
      std::fprintf(stderr, "cfrp-bench projector: cannot write %s\n", json_path.c_str());
      return 2;
    }
    out << doc.dump(2) << "\n";
  }
  return 0;
}

}  // namespace cfrp::bench
