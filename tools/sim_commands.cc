// `cfrp-inspect sim parts` and `cfrp-inspect sim render`.
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include "geometry/mesh.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/recording.h"
#include "sim/sim_config.h"
#include "tools/commands.h"
#include "tools/part_args.h"

namespace cfrp::tools {
namespace {

namespace fs = std::filesystem;

void run_parts(const std::string& out) {
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw std::runtime_error("cannot create " + out + ": " + ec.message());
  for (const auto& name : sim::part_names()) {
    const auto mesh = *sim::make_named_part(name);
    geometry::write_stl(mesh, fs::path(out) / (name + ".stl"), 1e-3);
    geometry::write_ply(mesh, fs::path(out) / (name + ".ply"), 1e-3);
    const Eigen::Vector3d s = mesh.bounds().size() * 1e3;
    std::printf("%-16s %7zu faces  %6.1f x %6.1f x %6.1f mm  -> %s/%s.{stl,ply} (mm)\n",
                name.c_str(), mesh.num_faces(), s.x(), s.y(), s.z(), out.c_str(), name.c_str());
  }
}

struct RenderArgs {
  std::string part = "three_hills";
  std::string units = "mm";
  std::string field = "ud0";
  std::string config;  // sim.toml; flags given on the command line override it
  std::optional<std::string> path;
  std::optional<double> speed_mps, standoff_mm, lobe_sigma_rad, pose_noise_mm, pose_noise_deg;
  std::optional<int> side, leds;
  int frames = 0;
  double seconds = 0;
  double start_s = 0;
  std::uint64_t seed = 1;
  int truth_stride = 1;
  int threads = 2;
  std::string out;
};

// Defaults ← sim.toml (if given) ← command-line flags.
sim::SimConfig resolve_config(const RenderArgs& a) {
  sim::SimConfig c;
  if (!a.config.empty()) c = sim::load_sim_config(a.config, c);
  if (a.path) {
    try {
      c.path.kind = sim::parse_path_kind(*a.path);
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--path: ") + e.what());
    }
  }
  if (a.speed_mps) c.path.speed_mps = *a.speed_mps;
  if (a.side) c.path.side = *a.side;
  if (a.standoff_mm) {
    // Moving the working distance keeps the LED zenith angle: the ring scales with it.
    const double zenith = std::atan2(c.sensor.ring.radius_m, c.sensor.standoff_m);
    c.path.standoff_m = c.sensor.standoff_m = *a.standoff_mm * 1e-3;
    c.sensor.ring.radius_m = c.sensor.standoff_m * std::tan(zenith);
  }
  if (a.lobe_sigma_rad) c.sensor.lobe_sigma_rad = *a.lobe_sigma_rad;
  if (a.leds) c.sensor.ring.count = *a.leds;
  if (a.pose_noise_mm) c.cell.pose_noise_m = *a.pose_noise_mm * 1e-3;
  if (a.pose_noise_deg) c.cell.pose_noise_deg = *a.pose_noise_deg;
  return c;
}

void run_render(const RenderArgs& a) {
  if (a.frames < 0 || a.seconds < 0) throw UsageError("--frames and --seconds must be >= 0");
  if (a.frames > 0 && a.seconds > 0) throw UsageError("give --frames or --seconds, not both");
  if (a.threads < 1 || a.threads > 64) throw UsageError("--threads must be in [1, 64]");
  if (a.truth_stride < 0) throw UsageError("--truth-stride must be >= 0");
  const sim::SimConfig config = resolve_config(a);
  PartArg part = load_part(a.part, a.units);
  const auto field = load_field(a.field, part.mesh);
  sim::RecordingRequest req;
  req.part_label = part.label;
  req.mesh = &part.mesh;
  req.field = field.get();
  req.field_label = a.field;
  req.sensor = config.sensor;
  req.path = config.path;
  req.cell = config.cell;
  req.seed = a.seed;
  req.truth_stride = a.truth_stride;
  req.threads = a.threads;
  req.start_s = a.start_s;
  const double fps = req.sensor.fps_hz;
  const int leds = req.sensor.ring.count;
  req.frames = a.frames > 0 ? a.frames
               : a.seconds > 0 ? std::max(1, static_cast<int>(std::floor(a.seconds * fps)))
                               : 2 * leds;
  std::printf("rendering %d frames of %s (%zu faces), field %s, path %s at %.3f m/s ...\n",
              req.frames, part.label.c_str(), part.mesh.num_faces(), a.field.c_str(),
              a.path.value_or("coverage").c_str(), req.path.speed_mps);
  std::fflush(stdout);
  const auto sum = sim::record_scan(req, a.out, [](int done, int total) {
    if (done % 16 == 0 || done == total) {
      std::fprintf(stderr, "\r  %d / %d frames", done, total);
      if (done == total) std::fprintf(stderr, "\n");
    }
  });
  std::printf("recorded scan in %s\n", a.out.c_str());
  std::printf("  frames        %d (%.0f fps, %d LEDs), ground truth for %d\n", sum.frames, fps,
              leds, sum.truth_frames);
  std::printf("  scan span     %.3f s of a %.1f s path; %zu robot poses\n", sum.scan_seconds,
              sum.path_seconds, sum.poses);
  std::printf("  part in view  %.1f %% of pixels (mean)\n", 100.0 * sum.hit_fraction);
  std::printf("  intensity     mean %.0f DN, max %.0f DN of %d\n", sum.mean_dn, sum.max_dn,
              (1 << req.sensor.bit_depth) - 1);
  std::printf("  render        %.2f s (%.1f frames/s)\n", sum.render_seconds,
              sum.frames / std::max(1e-9, sum.render_seconds));
  std::printf("  files         recording.json sensor.toml calibration.json part.ply frames.csv "
              "poses.csv frames/ truth/\n");
}

}  // namespace

void add_sim_commands(CLI::App& app) {
  auto* sim = app.add_subcommand("sim", "the simulated work-cell");
  sim->require_subcommand(1);

  auto* parts = sim->add_subcommand("parts", "write the procedural parts as STL and PLY (mm)");
  auto parts_out = std::make_shared<std::string>();
  parts->add_option("--out", *parts_out, "output directory")->required();
  parts->callback([parts_out] { run_parts(*parts_out); });

  auto* render = sim->add_subcommand("render", "render a recorded scan (frames, poses, truth)");
  auto a = std::make_shared<RenderArgs>();
  render->add_option("--part", a->part, "procedural part name or mesh file")->capture_default_str();
  render->add_option("--units", a->units, "unit of a mesh file: m, mm, cm, in")->capture_default_str();
  render->add_option("--field", a->field, "fibre field preset (ud0, ud45, weave, twill, ...) or file")
      ->capture_default_str();
  render->add_option("--config", a->config, "sim.toml: sensor, hidden truth, path, cell (docs/sim-config.md)");
  render->add_option("--path", a->path, "coverage | rotate | 6dof (default coverage)");
  render->add_option("--speed-mps", a->speed_mps, "sensor speed along the path (default 0.1)");
  render->add_option("--standoff-mm", a->standoff_mm, "working distance (default 150)");
  auto* frames = render->add_option("--frames", a->frames, "frames to render (default 2 sets)");
  render->add_option("--seconds", a->seconds, "seconds of scan to render")->excludes(frames);
  render->add_option("--start-s", a->start_s, "path time of the first exposure")->capture_default_str();
  render->add_option("--side", a->side, "+1 or -1: side of the thin axis to scan (default +1)");
  render->add_option("--seed", a->seed, "random seed")->capture_default_str();
  render->add_option("--truth-stride", a->truth_stride, "ground truth every k-th frame (0: none)")
      ->capture_default_str();
  render->add_option("--threads", a->threads, "render threads")->capture_default_str();
  render->add_option("--lobe-sigma-rad", a->lobe_sigma_rad, "specular lobe width (default 0.2)");
  render->add_option("--leds", a->leds, "LEDs in the ring (default 8)");
  render->add_option("--pose-noise-mm", a->pose_noise_mm, "reported pose noise (default 0.05)");
  render->add_option("--pose-noise-deg", a->pose_noise_deg, "reported pose noise (default 0.01)");
  render->add_option("--out", a->out, "output directory")->required();
  render->callback([a] { run_render(*a); });

  // The field as the per-face file the daemon and `report --nominal` read (docs/fibre-field.md).
  auto* field = sim->add_subcommand("field", "write a fibre field onto a part as a per-face file");
  auto fa = std::make_shared<std::array<std::string, 4>>();  // part, units, field, out
  (*fa)[1] = "mm";
  field->add_option("--part", (*fa)[0], "procedural part name or mesh file")->required();
  field->add_option("--units", (*fa)[1], "unit of a mesh file")->capture_default_str();
  field->add_option("--field", (*fa)[2], "fibre field preset or file")->required();
  field->add_option("--out", (*fa)[3], "PLY file to write")->required();
  field->callback([fa] {
    const PartArg part = load_part((*fa)[0], (*fa)[1]);
    sim::write_fibre_field((*fa)[3], part.mesh, *load_field((*fa)[2], part.mesh));
    std::printf("wrote %s: %s on %s (%zu faces)\n", (*fa)[3].c_str(), (*fa)[2].c_str(),
                part.label.c_str(), part.mesh.faces().size());
  });

  add_sim_cell_command(*sim);
}

}  // namespace cfrp::tools
