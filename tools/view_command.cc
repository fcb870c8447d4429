// `cfrp-inspect view`: the operators' DDS subscriber of a running cfrp-inspectd. Shows one live
// status line (state, coverage progress bar, frames, pairs, sets, rate, drops, latency, voxels)
// and writes the live map — the latched snapshot plus every update after it
// (daemon::DdsMapSubscriber) — to a PLY point cloud (--ply) and an azimuth picture of the part
// (--png, needs the part's mesh: --part or the daemon config's part) with the project's
// exporters (mapping/exporters.h). The files are written on SIGUSR1 (on request) and once on
// exit (SIGINT/SIGTERM, or after --seconds). The DDS settings come from the daemon's config file
// (--config, its [dds] table) or from the options.
//
// Normals are not on the wire (cfrp/map topics carry point, fibre axis, azimuth, inclination,
// confidence): the PLY's normal columns are +Z.
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <csignal>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "daemon/daemon_config.h"
#include "daemon/dds_bus.h"
#include "daemon/publisher.h"
#include "mapping/exporters.h"
#include "sim/parts.h"
#include "tools/commands.h"
#include "tools/part_args.h"

namespace cfrp::tools {
namespace {

std::atomic<int> g_view_signal{0};
extern "C" void on_view_signal(int sig) { g_view_signal.store(sig); }

struct ViewArgs {
  std::string config;  // daemon config file: [dds] and the part table
  int domain_id = -1;
  std::string partition, interface_address, tag;
  std::vector<std::string> peers;
  bool no_multicast = false;
  std::string ply, png;
  std::string part, units = "mm";
  double seconds = 0;  // 0: until interrupted
  double period_s = 0.5;
};

std::string bar(double fraction, int width) {
  const int n = static_cast<int>(std::clamp(fraction, 0.0, 1.0) * width + 0.5);
  return std::string(static_cast<std::size_t>(n), '#') +
         std::string(static_cast<std::size_t>(width - n), '-');
}

std::string status_line(const daemon::DdsMapSubscriber& sub) {
  char line[512];
  const auto s = sub.last_status();
  if (!s) {
    std::snprintf(line, sizeof line, "waiting for cfrp-inspectd ... map %zu voxels",
                  sub.map().size());
    return line;
  }
  std::uint64_t drops = 0;
  for (const auto& d : s->dropped) drops += d.count;
  const std::string id = s->scan_id.empty() ? "-" : s->scan_id;
  std::snprintf(line, sizeof line,
                "%s %-11s [%s] %5.1f %% | frames %llu pairs %llu sets %llu | %.0f fps | drops %llu "
                "| p50 %.0f p99 %.0f ms | map %zu voxels",
                id.c_str(), store::to_string(s->state), bar(s->coverage, 20).c_str(),
                100 * s->coverage, static_cast<unsigned long long>(s->frames_in),
                static_cast<unsigned long long>(s->pairs),
                static_cast<unsigned long long>(s->sets), s->fps_in,
                static_cast<unsigned long long>(drops), s->latency_p50_ms, s->latency_p99_ms,
                sub.map().size());
  return line;
}

std::vector<mapping::ExportPoint> to_points(const std::vector<daemon::LiveVoxel>& map) {
  std::vector<mapping::ExportPoint> out;
  out.reserve(map.size());
  for (const auto& v : map) {
    mapping::ExportPoint p;
    p.point = v.p_part;
    p.direction = v.direction;
    p.azimuth_deg = v.azimuth_deg;
    p.inclination_deg = v.inclination_deg;
    p.confidence = v.confidence;
    out.push_back(p);
  }
  return out;
}

void write_outputs(const ViewArgs& a, const daemon::DdsMapSubscriber& sub,
                   const geometry::TriangleMesh* mesh) {
  const auto points = to_points(sub.map());
  if (!a.ply.empty()) {
    mapping::write_fused_ply(a.ply, points);
    std::fprintf(stderr, "\nview: %zu voxels written to %s\n", points.size(), a.ply.c_str());
  }
  if (!a.png.empty() && mesh) {
    namespace fs = std::filesystem;
    const fs::path png(a.png);
    const fs::path tmp = (png.parent_path().empty() ? fs::path(".") : png.parent_path()) /
                         (".view-" + std::to_string(getpid()));
    mapping::PictureInput in;
    in.mesh = mesh;
    in.points = points;
    const mapping::PictureLayer layers[] = {mapping::PictureLayer::kAzimuth};
    const auto views = mapping::default_views();
    mapping::PictureConfig pc;
    pc.title = sub.scan_id().empty() ? "live map" : sub.scan_id() + " (live)";
    const auto files = mapping::write_pictures(tmp, in, layers, std::span(views).first(1), pc);
    if (!files.empty()) fs::rename(files.front(), png);
    fs::remove_all(tmp);
    std::fprintf(stderr, "view: picture written to %s\n", a.png.c_str());
  }
}

int run_view(const ViewArgs& a) {
  if (!a.png.empty() && a.part.empty() && a.config.empty())
    throw UsageError("--png needs the part's mesh: give --part or --config");
  if (a.period_s <= 0) throw UsageError("--period-s must be > 0");
  daemon::DdsConfig dds;
  std::optional<geometry::TriangleMesh> mesh;
  if (!a.config.empty()) {
    const daemon::DaemonConfig c = daemon::load_daemon_config(a.config);
    dds = c.dds;
    if (a.part.empty() && !c.parts.empty() && !a.png.empty()) {
      const daemon::PartConfig& p = c.parts.front();
      if (!p.procedural.empty()) {
        auto m = sim::make_named_part(p.procedural);
        if (m) mesh = std::move(*m);
      } else {
        geometry::MeshLoadOptions o;
        o.unit_m = p.unit_scale;
        mesh = geometry::load_mesh(p.mesh, o).mesh;
      }
    }
  }
  if (a.domain_id >= 0) dds.domain_id = static_cast<std::uint32_t>(a.domain_id);
  if (!a.partition.empty()) dds.partition = a.partition;
  if (!a.interface_address.empty()) dds.interface_address = a.interface_address;
  if (!a.peers.empty()) dds.peers = a.peers;
  if (a.no_multicast) dds.multicast = false;
  if (!a.tag.empty()) dds.discovery_tag = a.tag;
  const auto problems = dds.validate();
  if (!problems.empty()) {
    std::string m = "DDS settings:";
    for (const auto& p : problems) m += "\n  " + p;
    throw UsageError(m);
  }
  if (!a.part.empty() && !a.png.empty()) mesh = load_part(a.part, a.units).mesh;

  daemon::DdsDomain domain(dds);
  daemon::DdsMapSubscriber sub(domain);
  g_view_signal.store(0);
  std::signal(SIGINT, on_view_signal);
  std::signal(SIGTERM, on_view_signal);
  std::signal(SIGUSR1, on_view_signal);
  const bool tty = isatty(STDOUT_FILENO);
  const auto start = std::chrono::steady_clock::now();
  auto last_line = start - std::chrono::hours(1);
  const auto period = std::chrono::duration<double>(a.period_s);
  while (true) {
    sub.wait_and_poll(50'000'000);
    const auto now = std::chrono::steady_clock::now();
    const int sig = g_view_signal.exchange(0);
    if (sig == SIGUSR1) write_outputs(a, sub, mesh ? &*mesh : nullptr);
    if (sig == SIGINT || sig == SIGTERM) break;
    if (a.seconds > 0 && now - start >= std::chrono::duration<double>(a.seconds)) break;
    if (now - last_line >= period) {
      const std::string line = status_line(sub);
      if (tty) {
        std::printf("\r%-160s", line.c_str());
      } else {
        std::printf("%s\n", line.c_str());
      }
      std::fflush(stdout);
      last_line = now;
    }
  }
  sub.poll();
  if (tty) std::printf("\n");
  write_outputs(a, sub, mesh ? &*mesh : nullptr);
  return 0;
}

}  // namespace

void add_view_command(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "view", "live status and map of a running cfrp-inspectd (DDS); PLY/PNG of the live map");
  auto a = std::make_shared<ViewArgs>();
  cmd->add_option("--config", a->config, "the daemon's config file (its [dds] and parts)");
  cmd->add_option("--domain-id", a->domain_id, "DDS domain (overrides the config)");
  cmd->add_option("--partition", a->partition, "DDS partition of the cell");
  cmd->add_option("--interface", a->interface_address, "IPv4 address of the interface");
  cmd->add_option("--peer", a->peers, "unicast discovery peer (repeatable)");
  cmd->add_flag("--no-multicast", a->no_multicast, "unicast discovery to --peer only");
  cmd->add_option("--tag", a->tag, "DDS discovery tag");
  cmd->add_option("--ply", a->ply, "write the live map to this PLY (on SIGUSR1 and on exit)");
  cmd->add_option("--png", a->png, "write an azimuth picture of the live map (needs the mesh)");
  cmd->add_option("--part", a->part, "procedural part name or mesh file (for --png)");
  cmd->add_option("--units", a->units, "unit of a mesh file")->capture_default_str();
  cmd->add_option("--seconds", a->seconds, "exit after this long (0: until Ctrl-C)")
      ->capture_default_str();
  cmd->add_option("--period-s", a->period_s, "status line period")->capture_default_str();
  cmd->callback([a] {
    const int rc = run_view(*a);
    if (rc != 0) throw std::runtime_error("view failed");
  });
}

}  // namespace cfrp::tools
