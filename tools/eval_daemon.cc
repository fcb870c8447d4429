// `cfrp-inspect eval daemon`: cfrp-inspectd against the live simulated cell on loopback for
// --seconds, observed as an operator would (DDS status/health/map in this process) and from
// /proc (RSS, CPU time of the daemon and of the cell). Writes JSON:
//   fps_in, sets_per_s, frames_in, pairs, sets, dropped {reason: n}, latency_ms {p50, p99} (the
//   daemon's last-second window, median over the run's samples), coverage, peak_rss_mb,
//   rss_growth_after_first_minute (max RSS after 60 s vs RSS at 60 s, fraction), samples [every
//   --sample-s: t, rss_mb, frames_in, pairs, sets, dropped total, voxels, daemon/cell CPU s],
//   cpu_s {daemon, cell}, the daemon's scan report (report.json) and the command lines.
// The cell pre-renders --prerender-s of the scan as one period of a shuttle (`sim cell
// --loop-path`: forward over the first half of the path's --prerender-s segment, then back,
// repeated), frames and poses on the same motion: the map saturates once the segment is covered,
// so a long run is a steady state (memory, rates) with right frame/pose pairs throughout.
// The soak of acceptance 6 is `eval daemon --seconds 1800 --json soak.json` (docs/daemon.md).
// --in-process: the Pipeline alone in this process, frames injected at --fps (capacity).
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "daemon/daemon_config.h"
#include "daemon/dds_bus.h"
#include "daemon/pipeline.h"
#include "daemon/publisher.h"
#include "drivers/camera.h"
#include "drivers/pose_source.h"
#include "sim/pose_streamer.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"
#include "store/scan_store.h"
#include "tools/commands.h"
#include "tools/part_args.h"

extern char** environ;

namespace cfrp::tools {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

std::atomic<bool> g_eval_stop{false};
extern "C" void on_eval_signal(int) { g_eval_stop.store(true); }

struct EvalDaemonArgs {
  double seconds = 120;
  double sample_s = 5;
  std::string part = "three_hills", field = "ud30";
  double speed_mps = 0.1;
  int width = 800, height = 400;
  double prerender_s = 4;
  std::vector<std::string> cell_options;  // passed to `sim cell` (faults)
  bool in_process = false;  // the pipeline alone, frames injected in-process
  double fps = 125;         // --in-process: input frame rate
  std::string out_dir;                    // default: a temp dir
  std::string json_path;
};

pid_t spawn_logged(const std::vector<std::string>& args, const fs::path& log) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  pid_t pid = -1;
  if (posix_spawn(&pid, args[0].c_str(), &fa, nullptr, argv.data(), environ) != 0)
    throw std::runtime_error("cannot start " + args[0]);
  posix_spawn_file_actions_destroy(&fa);
  return pid;
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// VmRSS / VmHWM in MiB, CPU (utime + stime) in s of a live process.
struct ProcSample {
  double rss_mb = 0, hwm_mb = 0, cpu_s = 0;
};
ProcSample sample_proc(pid_t pid) {
  ProcSample s;
  std::istringstream status(read_file("/proc/" + std::to_string(pid) + "/status"));
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmRSS:", 0) == 0) s.rss_mb = std::stod(line.substr(6)) / 1024;
    if (line.rfind("VmHWM:", 0) == 0) s.hwm_mb = std::stod(line.substr(6)) / 1024;
  }
  const std::string stat = read_file("/proc/" + std::to_string(pid) + "/stat");
  const auto close = stat.rfind(')');
  if (close != std::string::npos) {
    std::istringstream f(stat.substr(close + 2));
    std::string field;
    unsigned long long utime = 0, stime = 0;
    for (int i = 3; i <= 15 && f >> field; ++i) {
      if (i == 14) utime = std::stoull(field);
      if (i == 15) stime = std::stoull(field);
    }
    s.cpu_s = static_cast<double>(utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
  }
  return s;
}

bool wait_for_text(const fs::path& log, const std::string& needle, pid_t pid, double limit_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(limit_s);
  while (Clock::now() < end) {
    if (read_file(log).find(needle) != std::string::npos) return true;
    if (waitpid(pid, nullptr, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

int wait_exit(pid_t pid, double limit_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(limit_s);
  int st = 0;
  while (waitpid(pid, &st, WNOHANG) != pid) {
    if (Clock::now() > end) {
      kill(pid, SIGKILL);
      waitpid(pid, &st, 0);
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
}

// --in-process: the daemon's Pipeline alone (no network, no simulator process): pre-rendered
// frames pushed into a FakeCamera at --fps and poses at 250 Hz into a FakePoseSource, on the
// same shuttle motion as `sim cell --loop-path`; a store in --out; a publisher that only counts
// (the snapshot/update buffers are still built). The world is slowed to --fps: frame k is the
// k-th pre-rendered exposure (sim time k / sensor fps) wherever it is played, and the poses
// follow the same path time, so any rate pairs and registers correctly.
class CountingPublisher final : public daemon::Publisher {
 public:
  bool publish_status(const daemon::StatusReport&) override { return true; }
  bool publish_map_update(const std::string&, std::uint64_t,
                          std::span<const daemon::LiveVoxel> changed) override {
    ++updates;
    voxels_sent += changed.size();
    return true;
  }
  bool publish_map_snapshot(const std::string&, std::uint64_t, float,
                            std::span<const daemon::LiveVoxel> all) override {
    ++snapshots;
    last_snapshot_voxels = all.size();
    return true;
  }
  bool publish_set(const daemon::SetReport&) override { return true; }
  bool publish_health(const daemon::HealthReport&) override { return true; }
  bool publish_defect(const daemon::DefectReport&) override { return true; }
  std::atomic<std::uint64_t> updates{0}, snapshots{0}, voxels_sent{0}, last_snapshot_voxels{0};
};

json counters_json(const daemon::PipelineCounters& c) {
  json dropped = json::object();
  for (const auto& d : c.dropped()) dropped[d.reason] = d.count;
  return {{"frames_in", c.frames_in},         {"pairs", c.frames_paired},
          {"sets", c.sets_fused},             {"dropped", dropped},
          {"latency_p50_ms", c.latency_p50_ms}, {"latency_p99_ms", c.latency_p99_ms},
          {"checkpoints", c.checkpoints}};
}

void run_in_process(const EvalDaemonArgs& a, const fs::path& dir) {
  if (!(a.fps > 0 && a.fps <= 1000)) throw UsageError("--fps must be in (0, 1000]");
  PartArg part = load_part(a.part, "mm");
  const auto field = load_field(a.field, part.mesh);
  sim::SensorConfig sc;
  if (a.width != 800 || a.height != 400) {  // as `sim cell`: same field of view
    const double scale = a.width / 800.0;
    sc.camera.width = a.width;
    sc.camera.height = a.height;
    sc.camera.fx *= scale;
    sc.camera.fy *= scale;
    sc.camera.cx = 0.5 * (a.width - 1);
    sc.camera.cy = 0.5 * (a.height - 1);
  }
  const sim::Sensor sensor = sim::make_sensor(sc);
  sim::write_sensor_nominal(sensor.nominal, dir / "sensor.toml");
  sim::ScanPathConfig pc;
  pc.speed_mps = a.speed_mps;
  const sim::Trajectory traj = sim::plan_path(part.mesh, sensor.nominal.camera, pc);
  const double path_s = geometry::to_seconds(traj.duration());
  const double sensor_fps = sensor.nominal.fps_hz;
  const int leds = sensor.nominal.ring.count;
  int n = static_cast<int>(std::min(a.prerender_s, path_s) * sensor_fps);
  n -= n % (2 * leds);  // whole LED cycles, an even shuttle
  if (n < 2 * leds) throw UsageError("--prerender-s is too short");
  const double segment_s = 0.5 * n / sensor_fps;
  const double exposure_s = sensor.nominal.exposure_s;
  const auto T_of = [&](double sim_s) {  // T_part_camera at sim time sim_s (shuttle)
    return traj.at(geometry::from_seconds(sim::looped_path_time(sim_s, path_s, segment_s)));
  };

  // The daemon's own defaults: a minimal config file through the daemon's loader.
  std::ofstream(dir / "in-process.toml")
      << "[service]\ncell = \"eval\"\n[sensor]\nfile = \"" << (dir / "sensor.toml").string()
      << "\"\n[[part]]\nname = \"" << a.part << "\"\nprocedural = \"" << a.part << "\"\n"
      << "[camera]\nid = \"fake\"\nwidth = " << a.width << "\nheight = " << a.height
      << "\nframe_rate_hz = " << a.fps << "\n[illumination]\nled_index = \"device-time\"\n"
      // The camera clock model wants 50 samples in its 10 s window: fewer at low rates.
      << "[sync]\ncamera_clock_min_samples = "
      << std::clamp(static_cast<int>(a.fps * 5), 4, 50) << "\n";
  const daemon::DaemonConfig config = daemon::load_daemon_config(dir / "in-process.toml");

  std::fprintf(stderr, "eval daemon --in-process: rendering %d frames (%dx%d) ...\n", n, a.width,
               a.height);
  std::vector<std::vector<std::uint8_t>> frames(static_cast<std::size_t>(n));
  {
    const sim::RayCaster caster(part.mesh);
    const sim::Renderer renderer(caster, *field, sensor);
    sim::RenderOptions ro;
    ro.want_truth = false;
    cv::Mat image;
    for (int k = 0; k < n; ++k) {
      renderer.render(T_of(k / sensor_fps + 0.5 * exposure_s), k % leds,
                      static_cast<std::uint64_t>(k), ro, image, nullptr);
      auto& f = frames[static_cast<std::size_t>(k)];
      f.resize(image.total() * image.elemSize());
      std::memcpy(f.data(), image.data, f.size());
    }
  }

  drivers::FakeCamera camera(a.width, a.height, drivers::PixelFormat::kMono16, 64);
  drivers::FakePoseSource poses;
  CountingPublisher publisher;
  daemon::Heartbeats heartbeats;
  fs::remove(dir / "in-process.db");
  store::ScanStore store(dir / "in-process.db");
  const std::int64_t scan_id = store.create_scan({a.part, "procedural:" + a.part, "", ""});
  store.set_state(scan_id, store::ScanState::kScanning);
  daemon::Pipeline pipeline(config.pipeline, config.sync, camera, poses, publisher, &store,
                            heartbeats);
  daemon::ScanSetup setup;
  setup.scan_id = "in-process";
  setup.store_scan_id = scan_id;
  setup.mesh = std::make_shared<const geometry::TriangleMesh>(part.mesh);
  setup.camera = sensor.nominal.camera;
  setup.registration = daemon::registration_for_scan(config, sensor.nominal.standoff_m, sensor.nominal.camera.fx);
  setup.estimation = config.estimation;
  setup.estimation.led_positions_camera = sensor.nominal.led_positions_camera;
  setup.estimation.emission_exponent = sensor.nominal.ring.emission_exponent;
  setup.estimation.standoff_m = sensor.nominal.standoff_m;
  setup.estimation.saturation_dn = std::pow(2.0, sensor.nominal.bit_depth) - 1;
  setup.filter = config.filter;
  setup.fusion = config.fusion;
  pipeline.start();
  pipeline.begin_scan(setup, mapping::FusionMap(setup.fusion));

  // Real time t (s since host0) ↔ sim time t × fps / sensor_fps. Poses at 250 Hz, received
  // 0.5 ms after their sample; frame k exposed at real k / fps, received 0.3 ms after its
  // exposure; each pushed at its reception time.
  const double slow = a.fps / sensor_fps;
  const auto host0 = geometry::HostClock::now() + std::chrono::milliseconds(200);
  const auto host = [&](double t) {
    return host0 + std::chrono::duration_cast<geometry::Duration>(std::chrono::duration<double>(t));
  };
  const auto ns = [](double t) { return static_cast<std::int64_t>(std::llround(t * 1e9)); };
  std::atomic<bool> stop{false};
  std::thread feeder([&] {
    const double pose_period = 1.0 / 250;
    std::int64_t next_pose = 0;
    std::uint64_t pose_seq = 0;
    for (std::int64_t k = 0; !stop.load(); ++k) {
      const double t_frame = static_cast<double>(k) / a.fps;
      // Every pose sampled up to this frame's reception goes first.
      const double t_rx = t_frame + exposure_s / slow + 0.0003;
      while (static_cast<double>(next_pose) * pose_period + 0.0005 <= t_rx) {
        const double tp = static_cast<double>(next_pose) * pose_period;
        std::this_thread::sleep_until(host(tp + 0.0005));
        drivers::PoseSample p;
        p.T_base_flange = T_of(tp * slow);
        p.controller_time = geometry::ControllerTime(geometry::Duration(ns(tp + 1000.0)));
        p.host_receive_time = host(tp + 0.0005);  // as scheduled (a late push: a slow NIC)
        p.seq = ++pose_seq;
        poses.push(p);
        ++next_pose;
      }
      std::this_thread::sleep_until(host(t_rx));
      camera.push(frames[static_cast<std::size_t>(k % n)],
                  geometry::CameraTime(geometry::Duration(ns(t_frame))), host(t_rx));
    }
  });

  const auto t0 = Clock::now();
  json samples = json::array();
  daemon::PipelineCounters prev{};
  double prev_t = 0;
  while (Clock::now() - t0 < std::chrono::duration<double>(a.seconds) && !g_eval_stop.load()) {
    std::this_thread::sleep_for(std::chrono::duration<double>(a.sample_s));
    const double t = std::chrono::duration<double>(Clock::now() - t0).count();
    const daemon::PipelineCounters c = pipeline.counters();
    const ProcSample me = sample_proc(getpid());
    json s = counters_json(c);
    s["t_s"] = t;
    s["rss_mb"] = me.rss_mb;
    s["cpu_s"] = me.cpu_s;
    s["voxels"] = pipeline.voxels();
    s["sets_per_s"] = static_cast<double>(c.sets_fused - prev.sets_fused) / (t - prev_t);
    s["fps_in"] = static_cast<double>(c.frames_in - prev.frames_in) / (t - prev_t);
    samples.push_back(s);
    std::fprintf(stderr, "  t %5.0f s  rss %.0f MB  fps_in %.1f  sets/s %.2f  voxels %zu  p99 %.0f ms\n",
                 t, me.rss_mb, s["fps_in"].get<double>(), s["sets_per_s"].get<double>(),
                 pipeline.voxels(), c.latency_p99_ms);
    prev = c;
    prev_t = t;
  }
  stop = true;
  feeder.join();
  const daemon::PipelineCounters c = pipeline.counters();
  const double t_end = std::chrono::duration<double>(Clock::now() - t0).count();
  const ProcSample me = sample_proc(getpid());
  mapping::FusionMap map = pipeline.end_scan();
  pipeline.stop();

  json out = counters_json(c);
  out["mode"] = "in-process";
  out["seconds"] = t_end;
  out["image"] = {{"width", a.width}, {"height", a.height}};
  out["fps_requested"] = a.fps;
  out["fps_in"] = static_cast<double>(c.frames_in) / t_end;
  out["sets_per_s"] = static_cast<double>(c.sets_fused) / t_end;
  // Steady state: after the first sample (warm-up, clock models).
  if (samples.size() >= 3) {
    const json& first = samples[0];
    const json& last = samples.back();
    const double dt = last["t_s"].get<double>() - first["t_s"].get<double>();
    out["steady_sets_per_s"] =
        static_cast<double>(last["sets"].get<std::uint64_t>() - first["sets"].get<std::uint64_t>()) / dt;
    out["steady_fps_in"] = static_cast<double>(last["frames_in"].get<std::uint64_t>() -
                                               first["frames_in"].get<std::uint64_t>()) / dt;
  }
  out["voxels"] = map.num_voxels();
  out["peak_rss_mb"] = me.hwm_mb;
  out["cpu_s"] = me.cpu_s;
  out["published"] = {{"updates", publisher.updates.load()},
                      {"snapshots", publisher.snapshots.load()},
                      {"voxels_in_updates", publisher.voxels_sent.load()}};
  out["frames_rendered"] = n;
  out["samples"] = samples;
  out["out_dir"] = dir.string();
  const std::string text = out.dump(2);
  if (!a.json_path.empty()) std::ofstream(a.json_path) << text << "\n";
  std::printf("%s\n", text.c_str());
}

void run_eval_daemon(const EvalDaemonArgs& a) {
  if (a.seconds <= 0 || a.sample_s <= 0) throw UsageError("--seconds and --sample-s must be > 0");
  const fs::path self = fs::read_symlink("/proc/self/exe");
  const fs::path inspectd = self.parent_path() / "cfrp-inspectd";
  if (!fs::exists(inspectd)) throw std::runtime_error(inspectd.string() + " not found");
  // Absolute: the daemon resolves the config's paths against the config file's directory.
  const fs::path dir = fs::absolute(
      a.out_dir.empty()
          ? fs::temp_directory_path() / ("cfrp-eval-daemon-" + std::to_string(getpid()))
          : fs::path(a.out_dir));
  fs::remove_all(dir / "scans.db");
  fs::create_directories(dir);
  g_eval_stop.store(false);
  if (a.in_process) {
    std::signal(SIGINT, on_eval_signal);
    std::signal(SIGTERM, on_eval_signal);
    run_in_process(a, dir);
    return;
  }
  const int port = 30000 + getpid() % 20000;
  daemon::DdsConfig dds;
  dds.domain_id = 1 + static_cast<std::uint32_t>(getpid() % 200);
  dds.interface_address = "127.0.0.1";
  dds.multicast = false;
  dds.peers = {"127.0.0.1"};
  dds.discovery_tag = "eval-daemon-" + std::to_string(getpid());
  std::ofstream(dir / "cfrp-inspect.toml")
      << "[service]\ncell = \"eval\"\nstore = \"" << (dir / "scans.db").string()
      << "\"\nreport_dir = \"" << (dir / "reports").string() << "\"\n"
      << "[sensor]\nfile = \"" << (dir / "sensor.toml").string() << "\"\n"
      << "[sensor.T_flange_camera]\nxyz_mm = [0.0, 45.0, 110.0]\n"
      << "q_wxyz = [0.7071067811865476, 0.0, 0.0, -0.7071067811865476]\n"
      << "[[part]]\nname = \"" << a.part << "\"\nprocedural = \"" << a.part << "\"\n"
      << "[part.T_base_part]\nxyz_mm = [1100.0, 0.0, 350.0]\n"
      << "q_wxyz = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]\n"
      << "[camera]\nid = \"127.0.0.1\"\nwidth = " << a.width << "\nheight = " << a.height << "\n"
      << "[pose]\nbind_address = \"127.0.0.1\"\nport = " << port
      << "\nrobot_address = \"127.0.0.1\"\n[illumination]\nled_index = \"device-time\"\n"
      << "[dds]\ndomain_id = " << dds.domain_id
      << "\ninterface_address = \"127.0.0.1\"\nmulticast = false\npeers = [\"127.0.0.1\"]\n"
      << "discovery_tag = \"" << dds.discovery_tag << "\"\n";

  std::vector<std::string> cell_args = {self.string(), "sim", "cell", "--part", a.part,
                                        "--field", a.field, "--speed-mps",
                                        std::to_string(a.speed_mps), "--width",
                                        std::to_string(a.width), "--height",
                                        std::to_string(a.height), "--prerender-s",
                                        std::to_string(a.prerender_s), "--pose-port",
                                        std::to_string(port), "--sensor-out",
                                        (dir / "sensor.toml").string(), "--loop-path"};
  cell_args.insert(cell_args.end(), a.cell_options.begin(), a.cell_options.end());
  std::fprintf(stderr, "eval daemon: pre-rendering %.1f s of the scan (%dx%d) ...\n",
               a.prerender_s, a.width, a.height);
  const pid_t cell = spawn_logged(cell_args, dir / "cell.log");
  if (!wait_for_text(dir / "cell.log", "sim epoch", cell, 3600)) {
    kill(cell, SIGKILL);
    throw std::runtime_error("the simulated cell did not start:\n" + read_file(dir / "cell.log"));
  }
  const double cell_cpu_prerender = sample_proc(cell).cpu_s;
  daemon::DdsDomain domain(dds);
  daemon::DdsMapSubscriber sub(domain);
  const std::vector<std::string> daemon_args = {inspectd.string(), "--config",
                                                (dir / "cfrp-inspect.toml").string(), "--scan",
                                                a.part};
  const pid_t d = spawn_logged(daemon_args, dir / "daemon.log");
  std::fprintf(stderr, "eval daemon: running %.0f s (logs in %s)\n", a.seconds, dir.c_str());

  // SIGINT/SIGTERM end the run early (results so far are still written); the children are
  // always stopped.
  g_eval_stop.store(false);
  std::signal(SIGINT, on_eval_signal);
  std::signal(SIGTERM, on_eval_signal);
  const auto t0 = Clock::now();
  json samples = json::array();
  std::vector<double> p50s, p99s;
  double peak_rss = 0, rss_at_minute = -1, max_after_minute = 0;
  auto next_sample = t0;
  while (Clock::now() - t0 < std::chrono::duration<double>(a.seconds) && !g_eval_stop.load()) {
    sub.wait_and_poll(50'000'000);
    const auto now = Clock::now();
    if (now < next_sample) continue;
    next_sample += std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(a.sample_s));
    const double t = std::chrono::duration<double>(now - t0).count();
    const ProcSample ds = sample_proc(d), cs = sample_proc(cell);
    peak_rss = std::max(peak_rss, ds.hwm_mb);
    if (t >= 60 && rss_at_minute < 0) rss_at_minute = ds.rss_mb;
    if (t >= 60) max_after_minute = std::max(max_after_minute, ds.rss_mb);
    json s = {{"t_s", t}, {"rss_mb", ds.rss_mb}, {"daemon_cpu_s", ds.cpu_s},
              {"cell_cpu_s", cs.cpu_s - cell_cpu_prerender}, {"voxels", sub.map().size()}};
    if (const auto st = sub.last_status()) {
      std::uint64_t dropped = 0;
      for (const auto& x : st->dropped) dropped += x.count;
      s["frames_in"] = st->frames_in;
      s["pairs"] = st->pairs;
      s["sets"] = st->sets;
      s["dropped"] = dropped;
      s["fps_in"] = st->fps_in;
      s["sets_per_s"] = st->sets_per_s;
      s["latency_p50_ms"] = st->latency_p50_ms;
      s["latency_p99_ms"] = st->latency_p99_ms;
      s["coverage"] = st->coverage;
      if (st->latency_p99_ms > 0) {
        p50s.push_back(st->latency_p50_ms);
        p99s.push_back(st->latency_p99_ms);
      }
    }
    samples.push_back(s);
    std::fprintf(stderr, "  t %5.0f s  rss %.0f MB  %s\n", t, ds.rss_mb,
                 s.contains("sets") ? ("sets " + s["sets"].dump()).c_str() : "waiting");
  }
  const ProcSample dend = sample_proc(d), cend = sample_proc(cell);
  const auto last = sub.last_status();
  kill(d, SIGTERM);
  const int rc = wait_exit(d, 120);
  kill(cell, SIGTERM);
  wait_exit(cell, 30);

  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  };
  json out;
  out["seconds"] = a.seconds;
  out["image"] = {{"width", a.width}, {"height", a.height}};
  out["daemon_exit_code"] = rc;
  if (last) {
    out["frames_in"] = last->frames_in;
    out["pairs"] = last->pairs;
    out["sets"] = last->sets;
    out["fps_in"] = static_cast<double>(last->frames_in) / a.seconds;
    out["sets_per_s"] = static_cast<double>(last->sets) / a.seconds;
    json dropped = json::object();
    for (const auto& x : last->dropped) dropped[x.reason] = x.count;
    out["dropped"] = dropped;
    out["coverage"] = last->coverage;
  }
  out["latency_ms"] = {{"p50", median(p50s)}, {"p99", median(p99s)},
                       {"p99_max", p99s.empty() ? 0.0 : *std::max_element(p99s.begin(), p99s.end())}};
  out["peak_rss_mb"] = peak_rss;
  if (rss_at_minute > 0)
    out["rss_growth_after_first_minute"] = (max_after_minute - rss_at_minute) / rss_at_minute;
  out["cpu_s"] = {{"daemon", dend.cpu_s}, {"cell_serving", cend.cpu_s - cell_cpu_prerender},
                  {"cell_prerender", cell_cpu_prerender}};
  out["samples"] = samples;
  const fs::path report = dir / "reports" / "scan-1" / "report.json";
  if (fs::exists(report)) out["scan_report"] = json::parse(read_file(report));
  out["out_dir"] = dir.string();
  const std::string text = out.dump(2);
  if (!a.json_path.empty()) std::ofstream(a.json_path) << text << "\n";
  std::printf("%s\n", text.c_str());
}

}  // namespace

void add_eval_daemon_command(CLI::App& app) {
  CLI::App* eval = app.get_subcommand("eval");
  auto* cmd = eval->add_subcommand(
      "daemon", "cfrp-inspectd against the live simulated cell: rates, drops, latency, memory");
  auto a = std::make_shared<EvalDaemonArgs>();
  cmd->add_option("--seconds", a->seconds, "how long the daemon runs")->capture_default_str();
  cmd->add_option("--sample-s", a->sample_s, "sampling period of RSS and counters")
      ->capture_default_str();
  cmd->add_option("--part", a->part, "procedural part")->capture_default_str();
  cmd->add_option("--field", a->field, "fibre field preset")->capture_default_str();
  cmd->add_option("--speed-mps", a->speed_mps, "sensor speed")->capture_default_str();
  cmd->add_option("--width", a->width, "image width")->capture_default_str();
  cmd->add_option("--height", a->height, "image height")->capture_default_str();
  cmd->add_option("--prerender-s", a->prerender_s, "seconds of scan pre-rendered (looped)")
      ->capture_default_str();
  cmd->add_option("--cell-option", a->cell_options,
                  "extra `sim cell` option, repeatable (e.g. --cell-option=--pose-loss=0.2)");
  cmd->add_flag("--in-process", a->in_process,
                "the pipeline alone with frames injected in-process at --fps (capacity; no "
                "network, no simulator process)");
  cmd->add_option("--fps", a->fps, "--in-process: input frame rate")->capture_default_str();
  cmd->add_option("--out", a->out_dir, "working directory (config, logs, store, report)");
  cmd->add_option("--json", a->json_path, "write the result here");
  cmd->callback([a] { run_eval_daemon(*a); });
}

}  // namespace cfrp::tools
