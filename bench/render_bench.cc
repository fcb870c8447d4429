// cfrp-bench render: throughput of the simulator's renderer (frames/s, with and without the
// per-pixel truth) for each procedural part at the default sensor, 1 and 2 threads.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <vector>

#include "bench/benches.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"

namespace cfrp::bench {

int run_render(int argc, char** argv) {
  CLI::App app{"cfrp-bench render: simulator render throughput"};
  std::string json_path;
  int frames = 24;
  std::vector<std::string> parts = sim::part_names();
  app.add_option("--json", json_path, "write results as JSON");
  app.add_option("--frames", frames, "frames per measurement")->capture_default_str();
  app.add_option("--parts", parts, "parts to render")->delimiter(',');
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  nlohmann::json results = nlohmann::json::array();
  std::printf("%-16s %8s %8s %7s %12s\n", "part", "width", "height", "threads", "frames/s");
  const sim::SensorConfig sensor_config;
  const sim::Sensor sensor = sim::make_sensor(sensor_config);
  for (const auto& name : parts) {
    const auto mesh = sim::make_named_part(name);
    if (!mesh) {
      std::fprintf(stderr, "cfrp-bench render: unknown part '%s'\n", name.c_str());
      return 2;
    }
    const sim::RayCaster caster(*mesh);
    const auto field = sim::make_fibre_field(sim::fibre_field_preset("weave"));
    const sim::Renderer renderer(caster, *field, sensor);
    const auto traj = sim::plan_path(*mesh, sensor.nominal.camera, sim::ScanPathConfig{});
    for (int threads : {1, 2}) {
      for (bool truth : {false, true}) {
        sim::RenderOptions opt;
        opt.threads = threads;
        opt.want_truth = truth;
        cv::Mat image;
        sim::FrameTruth ft;
        const auto t0 = std::chrono::steady_clock::now();
        for (int k = 0; k < frames; ++k) {
          const auto t = traj.duration() * (k + 1) / (frames + 1);
          renderer.render(traj.at(t), k % sensor.nominal.ring.count, static_cast<std::uint64_t>(k),
                          opt, image, truth ? &ft : nullptr);
        }
        const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        const double fps = frames / s;
        std::printf("%-16s %8d %8d %7d %12.1f%s\n", name.c_str(), sensor.nominal.camera.width,
                    sensor.nominal.camera.height, threads, fps, truth ? "  (with truth)" : "");
        results.push_back({{"part", name},
                           {"faces", mesh->num_faces()},
                           {"width", sensor.nominal.camera.width},
                           {"height", sensor.nominal.camera.height},
                           {"threads", threads},
                           {"with_truth", truth},
                           {"frames", frames},
                           {"fps", fps}});
      }
    }
  }
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << std::setw(2) << nlohmann::json{{"cpu", cpu_name()}, {"results", results}} << "\n";
    if (!out) {
      std::fprintf(stderr, "cfrp-bench render: cannot write %s\n", json_path.c_str());
      return 1;
    }
  }
  return 0;
}

}  // namespace cfrp::bench
