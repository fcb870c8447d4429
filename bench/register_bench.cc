// cfrp-bench register: sets per second of the fibre pipeline without fusion — registration
// (projection of each new frame, forward projection of the reference into the N images of the
// set), fibre estimation and surface mapping — on frames pre-rendered with the simulator.
//
// For each part × resolution × thread count: the default sensor (MODELS.md F) scaled to the
// resolution (fx = 1.25 × width, so the footprint stays 120 × 60 mm), a coverage path at
// 0.1 m/s, `sets + N − 1` consecutive frames at 125 fps from the middle of the path (one LED per
// frame), reported poses = true + noise (0.05 mm, 0.01°), a 0/90 weave field. Only the pipeline
// is timed; rendering happens before. Estimation uses the simulator's true LED gains, lobe width
// and vignetting in place of the calibrations (speed only; accuracy is `cfrp-inspect eval fibre`).
//
// Threads: with T threads, T independent pipelines (what a daemon stage pool does): each
// receives every frame (its sliding window needs each frame's depth buffer) and registers and
// estimates the sets whose last frame index ≡ its rank (mod T). Reported: sets/s over the wall
// time of the round, sets/s over the busiest thread's CPU time (meaningful on a loaded machine),
// and mean ms per set of each stage (projection counts every frame a pipeline projects), with
// their thread CPU time and the cheapest single set's; --passes P measures P times and reports
// the fastest pass (the figures to take on a shared, loaded machine).
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "bench/benches.h"
#include "calib/sensor_calibration.h"
#include "mapping/fibre_mapping.h"
#include "mapping/fusion_map.h"
#include "mapping/registration.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/ray_caster.h"
#include "sim/recording.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"

namespace cfrp::bench {
namespace {

double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

struct StageTimes {
  double projection = 0, forward = 0, estimation = 0, mapping = 0;  // seconds, summed
  // Thread CPU time of the same stages (estimation and mapping together): what the stages cost
  // on a loaded machine, where wall time includes waiting for the CPU.
  double projection_cpu = 0, forward_cpu = 0, estimate_cpu = 0, refine_cpu = 0;
  // The cheapest single set (frame for projection) by CPU time: on a shared machine the figure
  // least inflated by other processes (cache and core sharing).
  double min_projection_cpu = 1e9, min_forward_cpu = 1e9, min_estimate_cpu = 1e9;
  int sets = 0;
  double cpu_s = 0;
  std::uint64_t accepted = 0, registered = 0, grid_fallbacks = 0;
};

// One pipeline: a Registration and the estimation outputs, fed every frame of a round.
struct Pipeline {
  mapping::Registration reg;
  mapping::RegisteredSet set;
  mapping::FibreMeasurements meas;
  mapping::RegistrationRefiner refiner;
  StageTimes t;
  bool failed = false;

  Pipeline(const geometry::TriangleMesh& mesh, const geometry::PinholeCamera& cam,
           const mapping::RegistrationConfig& rc)
      : reg(mesh, cam, rc) {}

  // Frames [0, frames.size()); sets close at frames j ≥ n − 1 with j % threads == rank.
  void run(const std::vector<mapping::PosedImage>& frames, int n, int rank, int threads,
           const mapping::FibreEstimationConfig& ec, const mapping::SurfaceFilterConfig& fc,
           bool timed) {
    const double c0 = thread_cpu_seconds();
    for (std::size_t j = 0; j < frames.size(); ++j) {
      auto t0 = std::chrono::steady_clock::now();
      double u0 = thread_cpu_seconds();
      if (reg.add_frame(frames[j]) != mapping::SetStatus::kOk) failed = true;
      const double tp = seconds_since(t0);
      double u1 = thread_cpu_seconds();
      if (timed) {
        t.projection += tp, t.projection_cpu += u1 - u0;
        t.min_projection_cpu = std::min(t.min_projection_cpu, u1 - u0);
      }
      if (static_cast<int>(j) < n - 1 || static_cast<int>(j) % threads != rank) continue;
      t0 = std::chrono::steady_clock::now();
      if (reg.register_latest(set) != mapping::SetStatus::kOk) failed = true;
      const double tf = seconds_since(t0);
      const double u2 = thread_cpu_seconds();
      // With the refinement (if enabled): subset fits, shifts, resampling, then the estimation.
      refiner.estimate(reg, set, ec, fc, meas);
      const double e_s = meas.timing.estimation_s, m_s = meas.timing.mapping_s;
      const double u3 = thread_cpu_seconds();
      if (!timed) continue;
      t.forward_cpu += u2 - u1;
      t.estimate_cpu += u3 - u2;
      t.refine_cpu += std::max(0.0, (u3 - u2) - (e_s + m_s));  // what the final estimation does not take
      t.min_forward_cpu = std::min(t.min_forward_cpu, u2 - u1);
      t.min_estimate_cpu = std::min(t.min_estimate_cpu, u3 - u2);
      t.forward += tf;
      t.estimation += e_s;
      t.mapping += m_s;
      t.accepted += meas.accepted;
      t.registered += meas.registered;
      t.grid_fallbacks += meas.grid_fallbacks;
      ++t.sets;
    }
    if (timed) t.cpu_s += thread_cpu_seconds() - c0;
  }
};

}  // namespace

int run_register(int argc, char** argv) {
  CLI::App app{"cfrp-bench register: registration + estimation + mapping (sets/s)"};
  std::string json_path;
  std::string parts_arg = "three_hills,spherical_bump,complex_part";
  std::string res_arg = "400x200,800x400";
  std::string threads_arg = "1,2";
  std::string field_arg = "weave";
  std::string solver_arg = "grid-gauss-newton";
  int sets = 16;
  double min_seconds = 1.0;
  int passes = 1;
  int refine_iterations = mapping::ShiftRefinementConfig{}.iterations;
  int grid_step = 0;
  app.add_option("--json", json_path, "write results as JSON to FILE");
  app.add_option("--refine-iterations", refine_iterations,
                 "registration refinement steps (mapping::ShiftRefinementConfig; 0: off)")
      ->check(CLI::Range(0, 20))->capture_default_str();
  app.add_option("--grid-step", grid_step,
                 "virtual image on every k-th reference pixel (RegistrationConfig::grid_step_px); "
                 "0: the coarsest the default fusion voxel allows (grid_step_for_voxel)")
      ->check(CLI::Range(0, 4))->capture_default_str();
  app.add_option("--parts", parts_arg, "comma-separated procedural parts")->capture_default_str();
  app.add_option("--sets", sets, "sets per round (frames rendered: sets + N - 1)")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--resolutions", res_arg, "comma-separated WxH")->capture_default_str();
  app.add_option("--threads", threads_arg, "comma-separated thread counts")->capture_default_str();
  app.add_option("--field", field_arg, "fibre field preset")->capture_default_str();
  app.add_option("--solver", solver_arg, "cone model solver: gauss-newton | grid-gauss-newton | grid")
      ->capture_default_str();
  app.add_option("--min-seconds", min_seconds, "repeat rounds until this much wall time")
      ->capture_default_str();
  app.add_option("--passes", passes,
                 "measure this many times (each --min-seconds long) and report the fastest pass "
                 "(by the busiest thread's CPU time): the figure to take on a shared machine")
      ->check(CLI::Range(1, 100))->capture_default_str();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  const auto parsed_solver = mapping::cone_solver_from_string(solver_arg);
  if (!parsed_solver) {
    std::fprintf(stderr, "cfrp-bench register: --solver must be gauss-newton, grid-gauss-newton or grid\n");
    return 2;
  }
  const mapping::ConeSolver solver = *parsed_solver;

  std::vector<std::pair<int, int>> resolutions;
  if (!parse_resolutions(res_arg, 16, "register", resolutions)) return 2;
  std::vector<int> thread_counts;
  for (const auto& s : split_list(threads_arg)) {
    const int t = std::atoi(s.c_str());
    if (t < 1 || t > 16) {
      std::fprintf(stderr, "cfrp-bench register: bad thread count '%s'\n", s.c_str());
      return 2;
    }
    thread_counts.push_back(t);
  }
  std::unique_ptr<sim::FibreField> field;
  try {
    field = sim::make_fibre_field(sim::fibre_field_preset(field_arg));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cfrp-bench register: %s\n", e.what());
    return 2;
  }

  nlohmann::json results = nlohmann::json::array();
  std::printf("cpu: %s\nregistration + estimation + mapping, field %s, cone solver %s\n\n",
              cpu_name(), field_arg.c_str(), solver_arg.c_str());
  std::printf("%-15s %-8s %7s %5s %9s %9s %8s %8s %8s %8s %9s %9s\n", "part", "size", "threads",
              "sets", "sets_s", "cpu_sets_s", "proj_ms", "fwd_ms", "est_ms", "map_ms", "accepted",
              "fallback");
  for (const auto& name : split_list(parts_arg)) {
    const auto mesh = sim::make_named_part(name);
    if (!mesh) {
      std::fprintf(stderr, "cfrp-bench register: unknown part '%s'\n", name.c_str());
      return 2;
    }
    const sim::RayCaster caster(*mesh);
    for (const auto& [w, h] : resolutions) {
      sim::SensorConfig sc;
      sc.camera.width = w;
      sc.camera.height = h;
      sc.camera.fx = sc.camera.fy = 1.25 * w;
      sc.camera.cx = 0.5 * w - 0.5;
      sc.camera.cy = 0.5 * h - 0.5;
      const sim::Sensor sensor = sim::make_sensor(sc);
      const geometry::PinholeCamera camera(sensor.nominal.camera);
      sim::ScanPathConfig pc;
      pc.standoff_m = sensor.nominal.standoff_m;
      const sim::Trajectory traj = sim::plan_path(*mesh, sensor.nominal.camera, pc);
      const sim::Renderer renderer(caster, *field, sensor);
      const int n = sensor.nominal.ring.count;
      const int frames_total = sets + n - 1;
      // Frames from the middle of the path (over the part), 125 fps.
      const double t0 = 0.45 * geometry::to_seconds(traj.duration());
      std::vector<cv::Mat> images(static_cast<std::size_t>(frames_total));
      std::vector<mapping::PosedImage> frames;
      std::mt19937_64 rng(17);
      const auto r0 = std::chrono::steady_clock::now();
      for (int j = 0; j < frames_total; ++j) {
        const geometry::Pose3 T =
            traj.at(geometry::from_seconds(t0 + j / sensor.nominal.fps_hz));
        const int led = j % n;
        renderer.render(T, led, static_cast<std::uint64_t>(j), sim::RenderOptions{true, 2, false},
                        images[static_cast<std::size_t>(j)], nullptr);
        frames.push_back({images[static_cast<std::size_t>(j)],
                          sim::perturb_pose(T, rng, 0.05e-3, 0.01 * M_PI / 180.0), led,
                          static_cast<std::uint64_t>(j)});
      }
      std::fprintf(stderr, "  %s %dx%d: rendered %d frames in %.1f s\n", name.c_str(), w, h,
                   frames_total, seconds_since(r0));
      mapping::RegistrationConfig rc;
      rc.set_size = n;
      rc.grid_step_px = grid_step > 0 ? grid_step
                                      : mapping::grid_step_for_voxel(mapping::FusionMapConfig{}.voxel_size_m,
                                                                     sensor.nominal.standoff_m, sc.camera.fx);
      const int gw = w / rc.grid_step_px, gh = h / rc.grid_step_px;
      mapping::FibreEstimationConfig ec;
      ec.led_positions_camera = sensor.nominal.led_positions_camera;
      ec.saturation_dn = std::pow(2.0, sensor.nominal.bit_depth) - 1;
      ec.emission_exponent = sensor.nominal.ring.emission_exponent;
      ec.standoff_m = sensor.nominal.standoff_m;
      // Speed only: the truth in place of the calibrations (as eval fibre --calibration oracle).
      calib::apply_sensor_truth(sensor, ec);
      ec.cone.solver = solver;
      ec.refinement.iterations = refine_iterations;
      mapping::SurfaceFilterConfig fc;
      fc.min_distance_m = sensor.nominal.standoff_m - 0.03;
      fc.max_distance_m = sensor.nominal.standoff_m + 0.03;

      for (const int threads : thread_counts) {
        std::vector<std::unique_ptr<Pipeline>> pipes;
        for (int r = 0; r < threads; ++r) pipes.push_back(std::make_unique<Pipeline>(*mesh, camera, rc));
        auto round = [&](bool timed) {
          if (threads == 1) {
            pipes[0]->run(frames, n, 0, 1, ec, fc, timed);
            return;
          }
          std::vector<std::thread> pool;
          for (int r = 0; r < threads; ++r) {
            pool.emplace_back([&, r] { pipes[static_cast<std::size_t>(r)]->run(frames, n, r, threads, ec, fc, timed); });
          }
          for (auto& th : pool) th.join();
        };
        round(false);  // warm-up: sizes every buffer
        StageTimes sum;
        double max_cpu = 0, wall = 0, min_proj = 1e9, min_fwd = 1e9, min_est = 1e9;
        int rounds = 0;
        bool failed = false;
        for (int pass = 0; pass < passes; ++pass) {
          for (auto& p : pipes) p->t = StageTimes{};
          double pass_wall = 0;
          int pass_rounds = 0;
          do {
            const auto w0 = std::chrono::steady_clock::now();
            round(true);
            pass_wall += seconds_since(w0);
            ++pass_rounds;
          } while (pass_wall < min_seconds);
          StageTimes s;
          double pass_cpu = 0;
          for (const auto& p : pipes) {
            s.projection += p->t.projection;
            s.forward += p->t.forward;
            s.estimation += p->t.estimation;
            s.mapping += p->t.mapping;
            s.projection_cpu += p->t.projection_cpu;
            s.forward_cpu += p->t.forward_cpu;
            s.estimate_cpu += p->t.estimate_cpu;
            s.refine_cpu += p->t.refine_cpu;
            s.min_projection_cpu = std::min(s.min_projection_cpu, p->t.min_projection_cpu);
            s.min_forward_cpu = std::min(s.min_forward_cpu, p->t.min_forward_cpu);
            s.min_estimate_cpu = std::min(s.min_estimate_cpu, p->t.min_estimate_cpu);
            s.sets += p->t.sets;
            s.accepted += p->t.accepted;
            s.registered += p->t.registered;
            s.grid_fallbacks += p->t.grid_fallbacks;
            pass_cpu = std::max(pass_cpu, p->t.cpu_s);
            failed = failed || p->failed;
          }
          // Fastest pass by CPU time per set of the busiest thread.
          min_proj = std::min(min_proj, s.min_projection_cpu);
          min_fwd = std::min(min_fwd, s.min_forward_cpu);
          min_est = std::min(min_est, s.min_estimate_cpu);
          if (pass == 0 || pass_cpu / s.sets < max_cpu / sum.sets) {
            sum = s;
            max_cpu = pass_cpu;
            wall = pass_wall;
            rounds = pass_rounds;
          }
        }
        if (failed) {
          std::fprintf(stderr, "cfrp-bench register: a frame or set was rejected\n");
          return 1;
        }
        const double per = 1e3 / std::max(1, sum.sets);
        const double sets_s = sum.sets / wall, cpu_sets_s = sum.sets / std::max(1e-9, max_cpu);
        const double accepted = static_cast<double>(sum.accepted) /
                                (static_cast<double>(sum.sets) * gw * gh);
        // Gauss–Newton pixels handed to the grid search, per registered pixel.
        const double fallback = static_cast<double>(sum.grid_fallbacks) /
                                std::max(1.0, static_cast<double>(sum.registered));
        std::printf("%-15s %4dx%-4d/%d %5d %5d %9.1f %9.1f %8.3f %8.3f %8.3f %8.3f %8.1f%% %8.2f%%"
                    "   cpu ms: proj %.3f fwd %.3f est+map+refine %.3f (refine %.3f) (cheapest: %.3f %.3f %.3f)\n",
                    name.c_str(), w, h, rc.grid_step_px, threads, sum.sets, sets_s, cpu_sets_s,
                    sum.projection * per, sum.forward * per, sum.estimation * per,
                    sum.mapping * per, 100 * accepted, 100 * fallback, sum.projection_cpu * per,
                    sum.forward_cpu * per, sum.estimate_cpu * per, sum.refine_cpu * per, 1e3 * min_proj, 1e3 * min_fwd,
                    1e3 * min_est);
        std::fflush(stdout);
        results.push_back({{"part", name}, {"width", w}, {"height", h}, {"threads", threads},
                           {"sets", sum.sets}, {"rounds", rounds}, {"sets_per_s", sets_s},
                           {"cpu_sets_per_s", cpu_sets_s},
                           {"ms_per_set", {{"projection", sum.projection * per},
                                           {"forward_projection", sum.forward * per},
                                           {"estimation", sum.estimation * per},
                                           {"mapping", sum.mapping * per}}},
                           {"cpu_ms_per_set", {{"projection", sum.projection_cpu * per},
                                               {"forward_projection", sum.forward_cpu * per},
                                               {"estimation_and_mapping", sum.estimate_cpu * per},
                                               {"of_which_refinement", sum.refine_cpu * per}}},
                           {"cheapest_cpu_ms", {{"projection_per_frame", 1e3 * min_proj},
                                                {"forward_projection", 1e3 * min_fwd},
                                                {"estimation_and_mapping", 1e3 * min_est}}},
                           {"passes", passes}, {"refine_iterations", refine_iterations},
                           {"accepted_pixel_fraction", accepted},
                           {"grid_fallback_fraction", fallback},
                           {"registered_pixel_fraction",
                            static_cast<double>(sum.registered) / (static_cast<double>(sum.sets) * gw * gh)},
                           {"grid_step_px", rc.grid_step_px}});
      }
    }
  }
  if (!json_path.empty()) {
    nlohmann::json doc = {{"cpu", cpu_name()}, {"hardware_threads", std::thread::hardware_concurrency()},
                          {"set_size", sim::SensorConfig{}.ring.count}, {"field", field_arg}, {"cone_solver", solver_arg},
                          {"sets_per_round", sets},
                          {"camera", "default sensor, fx = fy = 1.25 * width, stand-off 0.15 m"},
                          {"path", "sim::plan_path coverage at 0.1 m/s, 125 fps from 45 % of the path"},
                          {"threads_model", "independent pipelines, alternate sets"},
                          {"results", results}};
    std::ofstream out(json_path);
    if (!out) {
      std::fprintf(stderr, "cfrp-bench register: cannot write %s\n", json_path.c_str());
      return 2;
    }
    out << doc.dump(2) << "\n";
  }
  return 0;
}

}  // namespace cfrp::bench
