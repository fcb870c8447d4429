// `cfrp-inspect sim cell`: the live simulated work-cell on 127.0.0.1 — the sensor's camera as a
// GigE Vision device (Aravis fake GV camera serving the pre-rendered scan with device
// timestamps), the illumination controller as a libmodbus TCP server (its frame counter driven by
// the camera's exposures), the robot motion server, and (with --pose-port) the robot's pose
// stream in the chosen protocol with its faults (sim/pose_streamer.h), whose start is the sim
// clock's zero for the camera too. Runs in real time (the fake camera paces
// itself on the wall clock) until --seconds have passed or SIGINT/SIGTERM. The camera serves
// the pre-rendered --prerender-s and then stops (the pose stream goes on); --loop-path instead
// shuttles over the segment for ever, frames and poses together.
// --width/--height render at another resolution with the same field of view (fast cells for
// tests); --truth-out writes every served exposure's true flange pose (fault tests check the
// daemon's frame/pose pairing against it).
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "drivers/host_clock.h"
#include "sim/gv_camera_server.h"
#include "sim/illumination_server.h"
#include "sim/pose_streamer.h"
#include "sim/ray_caster.h"
#include "sim/recording.h"
#include "sim/renderer.h"
#include "sim/robot_motion_server.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"
#include "tools/commands.h"
#include "tools/part_args.h"

namespace cfrp::tools {
namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop.store(true); }

struct CellArgs {
  std::string part = "three_hills";
  std::string units = "mm";
  std::string field = "weave";
  std::string path = "coverage";
  double speed_mps = 0.1;
  double prerender_s = 1.0;
  double seconds = 0;  // 0: until interrupted
  int robot_port = 0;
  int modbus_port = 0;
  std::string camera_serial = "CFRP-SIM-0";
  std::string camera_address = "127.0.0.1";
  double camera_packet_loss = 0;
  double camera_stop_after_s = 0;  // 0: never
  double camera_down_s = 1.0;
  double camera_offset_s = 0;
  std::string protocol = "binary";
  int pose_port = 0;  // where the pose stream goes; 0: no pose stream
  double pose_latency_ms = 0, pose_jitter_ms = 0;
  double pose_loss = 0, pose_duplication = 0, pose_reordering = 0;
  double controller_offset_s = 1000.0, controller_drift_ppm = 0;
  int realtime_priority = 20;
  std::uint64_t seed = 1;
  int threads = 2;
  std::string sensor_out;  // write the nominal sensor model here (what the daemon loads)
  int width = 800, height = 400;  // image size; the field of view is kept (focal length scaled)
  // The cell runs until stopped, shuttling forward and back over the pre-rendered segment:
  // frames and poses follow the same motion (soak runs; see loop_segment_s).
  bool loop_path = false;
  std::string truth_out;  // CSV of every served frame with the true flange pose at exposure
};

// The served frames' ground truth (--truth-out): one row per exposure served, written at exit.
struct TruthLog {
  struct Row {
    std::uint16_t device_frame_id;
    std::int64_t index, device_ts_ns;
    geometry::Pose3 T_base_flange;  // true, at the exposure midpoint
  };
  std::mutex mutex;
  std::vector<Row> rows;
};

// --loop-path: the pre-rendered frames are one period of the shuttle, forward over the first half
// of their duration and back (sim::looped_path_time), so the camera's loop of the frames and the
// pose stream's loop of the path are the same motion.
double loop_segment_s(std::size_t frames, double fps) {
  return 0.5 * static_cast<double>(frames) / fps;
}

// Renders the first `seconds` of the scan at the sensor's frame rate, LED k mod N on frame k.
std::vector<std::vector<std::uint16_t>> prerender(const CellArgs& a, const sim::Sensor& sensor,
                                                  const sim::Trajectory& traj,
                                                  const geometry::TriangleMesh& mesh,
                                                  const sim::FibreField& field) {
  const double fps = sensor.nominal.fps_hz;
  const double path_s = geometry::to_seconds(traj.duration());
  int frames = std::max(
      1, static_cast<int>(std::min(a.prerender_s, path_s - sensor.nominal.exposure_s) * fps));
  // The camera serves frame k as image k mod frames, while the strobe follows the camera clock
  // (LED k mod N, `led_index = "device-time"`): a whole number of LED cycles keeps the LEDs of
  // the looped frames right (375 frames with 8 LEDs put every looped frame one LED off: a 45°
  // fibre angle error in whatever the daemon fused after the loop).
  const int leds = sensor.nominal.ring.count;
  if (frames >= leds) frames -= frames % leds;
  const sim::RayCaster caster(mesh);
  const sim::Renderer renderer(caster, field, sensor);
  sim::RenderOptions opts;
  opts.threads = a.threads;
  opts.want_truth = false;
  std::vector<std::vector<std::uint16_t>> out(static_cast<std::size_t>(frames));
  cv::Mat image;
  const auto t0 = std::chrono::steady_clock::now();
  for (int k = 0; k < frames; ++k) {
    double t_mid = k / fps + 0.5 * sensor.nominal.exposure_s;
    if (a.loop_path) t_mid = sim::looped_path_time(t_mid, path_s, loop_segment_s(static_cast<std::size_t>(frames), fps));
    renderer.render(traj.at(geometry::from_seconds(t_mid)), k % sensor.nominal.ring.count,
                    static_cast<std::uint64_t>(k), opts, image, nullptr);
    auto& f = out[static_cast<std::size_t>(k)];
    f.assign(image.ptr<std::uint16_t>(0), image.ptr<std::uint16_t>(0) + image.total());
    if (k % 16 == 0 || k + 1 == frames) std::fprintf(stderr, "\r  pre-rendering %d / %d", k + 1, frames);
  }
  std::fprintf(stderr, "\n");
  std::printf("pre-rendered %d frames (%.2f s of scan) in %.1f s\n", frames, frames / fps,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return out;
}

void run_cell(const CellArgs& a) {
  if (a.prerender_s <= 0) throw UsageError("--prerender-s must be > 0");
  if (a.seconds < 0) throw UsageError("--seconds must be >= 0");
  if (a.width < 16 || a.height < 16 || a.width > 4096 || a.height > 4096)
    throw UsageError("--width and --height must be in [16, 4096]");
  if (a.camera_packet_loss < 0 || a.camera_packet_loss >= 1)
    throw UsageError("--camera-packet-loss must be in [0, 1)");
  if (a.camera_stop_after_s < 0 || a.camera_down_s < 0)
    throw UsageError("--camera-stop-after-s and --camera-down-s must be >= 0");
  for (int p : {a.robot_port, a.modbus_port})
    if (p < 0 || p > 65535) throw UsageError("ports must be in [0, 65535] (0: any free port)");

  PartArg part = load_part(a.part, a.units);
  const auto field = load_field(a.field, part.mesh);
  sim::SensorConfig sensor_config;
  sensor_config.seed = a.seed;
  if (a.width != 800 || a.height != 400) {
    // Same field of view at another resolution: focal length scales with the width.
    const double s = a.width / 800.0;
    auto& k = sensor_config.camera;
    k.width = a.width;
    k.height = a.height;
    k.fx *= s;
    k.fy *= s;
    k.cx = 0.5 * (a.width - 1);
    k.cy = 0.5 * (a.height - 1);
  }
  const sim::Sensor sensor = sim::make_sensor(sensor_config);
  if (!a.sensor_out.empty()) sim::write_sensor_nominal(sensor.nominal, a.sensor_out);
  sim::ScanPathConfig path;
  try {
    path.kind = sim::parse_path_kind(a.path);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--path: ") + e.what());
  }
  path.speed_mps = a.speed_mps;
  const sim::Trajectory traj = sim::plan_path(part.mesh, sensor.nominal.camera, path);
  auto frames = prerender(a, sensor, traj, part.mesh, *field);

  sim::IlluminationModel illumination;
  drivers::LedSequence seq;
  seq.led_count = sensor.nominal.ring.count;
  seq.strobe_s = sensor.nominal.exposure_s;
  illumination.arm(seq);  // powered-up default: the renderer's order, LED k mod N

  // The pose stream's start is the sim clock's zero for every device of the cell.
  std::unique_ptr<sim::PoseStreamer> poses;
  if (a.pose_port > 0) {
    sim::PoseStreamerConfig pc;
    try {
      pc.protocol = drivers::parse_pose_protocol(a.protocol);
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--protocol: ") + e.what());
    }
    pc.target_port = a.pose_port;
    pc.latency_s = a.pose_latency_ms * 1e-3;
    pc.jitter_s = a.pose_jitter_ms * 1e-3;
    pc.loss = a.pose_loss;
    pc.duplication = a.pose_duplication;
    pc.reordering = a.pose_reordering;
    pc.controller_offset_s = a.controller_offset_s;
    pc.controller_drift_ppm = a.controller_drift_ppm;
    pc.seed = a.seed;
    pc.loop_path = a.loop_path;
    pc.loop_segment_s = loop_segment_s(frames.size(), sensor.nominal.fps_hz);
    const auto problems = pc.validate();
    if (!problems.empty()) {
      std::string m = "pose stream options:";
      for (const auto& p : problems) m += "\n  " + p;
      throw UsageError(m);
    }
    poses = std::make_unique<sim::PoseStreamer>(traj, sim::CellConfig{}, pc);
  }
  const geometry::HostTime epoch = geometry::HostClock::now();

  sim::GvCameraServerConfig cc;
  cc.address = a.camera_address;
  cc.serial = a.camera_serial;
  cc.width = sensor.nominal.camera.width;
  cc.height = sensor.nominal.camera.height;
  cc.frame_rate_hz = sensor.nominal.fps_hz;
  cc.packet_loss = a.camera_packet_loss;
  cc.exposure_s = sensor.nominal.exposure_s;
  cc.camera_offset = geometry::from_seconds(a.camera_offset_s);
  cc.thread_priority = a.realtime_priority;
  cc.sim_epoch = epoch;
  TruthLog truth;
  const sim::CellConfig cell_geometry;
  const double exposure_s = sensor.nominal.exposure_s;
  const bool want_truth = !a.truth_out.empty();
  const double loop_segment = loop_segment_s(frames.size(), sensor.nominal.fps_hz);
  // Without --loop-path the pre-rendered frames are the scan's first seconds only: the camera
  // would serve frame k as image k mod N while the pose stream goes on along the path, so the
  // camera stops after its last pre-rendered frame (a looped frame would pair the start of the
  // scan's images with later poses). Frames served past that anyway are counted and reported.
  const auto rendered = static_cast<std::int64_t>(frames.size());
  std::atomic<std::uint64_t> served_past_end{0};
  if (want_truth) truth.rows.reserve(1 << 16);
  sim::GvCameraServer camera(cc, std::move(frames), [&](const sim::ServedFrame& f) {
    illumination.frame();
    if (!a.loop_path && f.index >= rendered) served_past_end.fetch_add(1);
    if (!want_truth) return;
    double t_mid = geometry::to_seconds(f.exposure.time_since_epoch()) + 0.5 * exposure_s;
    if (a.loop_path) t_mid = sim::looped_path_time(t_mid, 0, loop_segment);
    const geometry::Pose3 T = cell_geometry.T_base_part *
                              traj.at(geometry::from_seconds(std::max(0.0, t_mid))) *
                              cell_geometry.T_flange_camera.inverse();
    std::lock_guard lock(truth.mutex);
    truth.rows.push_back({f.device_frame_id, f.index,
                          std::chrono::duration_cast<std::chrono::nanoseconds>(
                              f.device_ts.time_since_epoch())
                              .count(),
                          T});
  });

  sim::ModbusIlluminationServer modbus(illumination, a.modbus_port);
  sim::RobotMotionServerConfig rc;
  rc.port = a.robot_port;
  rc.seed = a.seed;
  rc.T_base_flange_initial = sim::CellConfig::default_T_base_part() * traj.at({}) *
                             sim::CellConfig::default_T_flange_camera().inverse();
  sim::RobotMotionServer robot(rc);

  modbus.start();
  robot.start();
  // Aravis's fake GV camera (0.8) wakes on multiples of its frame period of CLOCK_REALTIME and
  // the server then serves the exposure that ended last. Put sim time 0 (every exposure's start)
  // so that each exposure ends kReadout before a wake-up: frames then leave the camera a
  // constant, short time after their exposure, as a real camera's do (otherwise the delay would
  // be an arbitrary phase of up to one period, which no receiver can observe or remove).
  {
    constexpr double kReadout_s = 0.0003;
    const auto period_ns = static_cast<std::int64_t>(std::llround(1e9 / sensor.nominal.fps_hz));
    const auto lead_ns = static_cast<std::int64_t>(
                             std::llround((sensor.nominal.exposure_s + kReadout_s) * 1e9)) %
                         period_ns;
    const std::int64_t real_now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                      std::chrono::system_clock::now().time_since_epoch())
                                      .count();
    std::int64_t target = (real_now / period_ns + 1) * period_ns - lead_ns;
    while (target <= real_now + 1'000'000) target += period_ns;
    const geometry::HostTime at(geometry::Duration(drivers::realtime_to_monotonic_ns(target)));
    // One timeline for the camera and the robot, fixed here: not the time this thread wakes
    // (late by scheduling delay on a busy machine, which would put the exposures' ends after
    // the camera's wake-ups and serve each frame a period late).
    camera.reset_sim_epoch(at);
    if (poses) poses->start(at);
    std::this_thread::sleep_until(at);
  }
  camera.start();
  std::printf("live cell on 127.0.0.1 (sim time 0 = now):\n");
  std::printf("  sim epoch     %lld ns of the host monotonic clock\n",
              static_cast<long long>(camera.sim_epoch().time_since_epoch().count()));
  std::printf("  camera        GigE Vision %s, serial %s (open \"%s\" or \"Aravis-%s\"), "
              "%dx%d Mono16 at %.0f fps, packet loss %.3f\n",
              cc.address.c_str(), cc.serial.c_str(), cc.address.c_str(), cc.serial.c_str(),
              cc.width, cc.height, cc.frame_rate_hz, cc.packet_loss);
  std::printf("  illumination  Modbus TCP port %d (unit 1, map: docs/protocols.md)\n", modbus.port());
  std::printf("  robot motion  TCP port %d (docs/protocols.md)\n", robot.port());
  if (poses) {
    std::printf("  pose stream   %s over UDP from 127.0.0.1:%d to 127.0.0.1:%d (%.0f Hz)\n",
                a.protocol.c_str(), poses->local_port(), a.pose_port,
                sim::CellConfig{}.robot_rate_hz);
  } else {
    std::printf("  pose stream   off (give --pose-port)\n");
  }
  std::fflush(stdout);

  g_stop.store(false);
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  const auto start = std::chrono::steady_clock::now();
  bool stopped_once = false, ended = false;
  std::optional<std::chrono::steady_clock::time_point> restart_at;
  // The end of the pre-rendered segment (no --loop-path): half a period after the last frame's
  // serve time (its exposure's end plus the readout), half a period before the next one's.
  const double period_s = 1.0 / sensor.nominal.fps_hz;
  const geometry::HostTime segment_end =
      camera.sim_epoch() +
      std::chrono::duration_cast<geometry::Duration>(std::chrono::duration<double>(
          static_cast<double>(rendered - 1) * period_s + exposure_s + 0.0003 + 0.5 * period_s));
  while (!g_stop.load()) {
    const geometry::HostTime wake = geometry::HostClock::now() + std::chrono::milliseconds(20);
    std::this_thread::sleep_until(!a.loop_path && !ended ? std::min(wake, segment_end) : wake);
    if (!a.loop_path && !ended && geometry::HostClock::now() >= segment_end) {
      camera.stop();
      ended = true;
      restart_at.reset();
      std::printf("end of the pre-rendered scan (%lld frames, %.2f s): the camera stops serving "
                  "(--loop-path loops frames and poses together)\n",
                  static_cast<long long>(rendered), static_cast<double>(rendered) * period_s);
      std::fflush(stdout);
    }
    const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (a.seconds > 0 && t >= a.seconds) break;
    if (ended) continue;
    if (a.camera_stop_after_s > 0 && !stopped_once && t >= a.camera_stop_after_s) {
      camera.stop();
      stopped_once = true;
      restart_at = std::chrono::steady_clock::now() + geometry::from_seconds(a.camera_down_s);
      std::printf("t=%.2f s: camera stopped (fault), back in %.2f s\n", t, a.camera_down_s);
      std::fflush(stdout);
    }
    if (restart_at && std::chrono::steady_clock::now() >= *restart_at) {
      camera.start();
      restart_at.reset();
      std::printf("t=%.2f s: camera restarted (sim time %.4f s)\n", t,
                  std::chrono::duration<double>(geometry::HostClock::now() - camera.sim_epoch())
                      .count());
      std::fflush(stdout);
    }
  }
  if (poses) poses->stop();
  robot.stop();
  modbus.stop();
  camera.stop();
  if (poses) {
    const auto ps = poses->stats();
    std::printf("pose stream: %llu cycles, %llu datagrams, %llu lost, %llu duplicated, %llu "
                "reordered\n",
                static_cast<unsigned long long>(ps.generated),
                static_cast<unsigned long long>(ps.datagrams),
                static_cast<unsigned long long>(ps.lost),
                static_cast<unsigned long long>(ps.duplicated),
                static_cast<unsigned long long>(ps.reordered));
  }
  if (want_truth) {
    std::ofstream out(a.truth_out);
    out << "device_frame_id,index,device_ts_ns,x_m,y_m,z_m,qw,qx,qy,qz\n";
    std::lock_guard lock(truth.mutex);
    char line[256];
    for (const auto& r : truth.rows) {
      const Eigen::Quaterniond q(r.T_base_flange.rotation());
      const Eigen::Vector3d p = r.T_base_flange.translation();
      std::snprintf(line, sizeof line, "%u,%lld,%lld,%.9f,%.9f,%.9f,%.12f,%.12f,%.12f,%.12f\n",
                    r.device_frame_id, static_cast<long long>(r.index),
                    static_cast<long long>(r.device_ts_ns), p.x(), p.y(), p.z(), q.w(), q.x(),
                    q.y(), q.z());
      out << line;
    }
    std::printf("truth: %zu served frames written to %s\n", truth.rows.size(), a.truth_out.c_str());
  }
  if (served_past_end.load() > 0) {
    std::fprintf(stderr,
                 "warning: %llu frame(s) served past the pre-rendered scan (the camera's stop came "
                 "late): their images repeat the scan's start and do not match their poses\n",
                 static_cast<unsigned long long>(served_past_end.load()));
  }
  const auto st = illumination.status();
  std::printf("served %llu camera frames, %llu Modbus requests, %llu robot moves; illumination "
              "frames %u, flashes %u\n",
              static_cast<unsigned long long>(camera.frames_served()),
              static_cast<unsigned long long>(modbus.requests()),
              static_cast<unsigned long long>(robot.moves()), st.frames, st.flashes);
}

}  // namespace

void add_sim_cell_command(CLI::App& sim) {
  auto* cell = sim.add_subcommand("cell", "serve the live simulated cell on 127.0.0.1");
  auto a = std::make_shared<CellArgs>();
  cell->add_option("--part", a->part, "procedural part name or mesh file")->capture_default_str();
  cell->add_option("--units", a->units, "unit of a mesh file: m, mm, cm, in")->capture_default_str();
  cell->add_option("--field", a->field, "fibre field preset or file")->capture_default_str();
  cell->add_option("--path", a->path, "coverage | rotate | 6dof")->capture_default_str();
  cell->add_option("--speed-mps", a->speed_mps, "sensor speed along the path")->capture_default_str();
  cell->add_option("--prerender-s", a->prerender_s,
                   "seconds of scan rendered up front and served (looped) from memory")
      ->capture_default_str();
  cell->add_option("--seconds", a->seconds, "run this long (0: until Ctrl-C)")->capture_default_str();
  cell->add_option("--robot-port", a->robot_port, "robot motion TCP port (0: any free)")
      ->capture_default_str();
  cell->add_option("--modbus-port", a->modbus_port, "illumination Modbus TCP port (0: any free)")
      ->capture_default_str();
  cell->add_option("--camera-serial", a->camera_serial, "GigE Vision serial number")
      ->capture_default_str();
  cell->add_option("--camera-address", a->camera_address, "IPv4 address of the GV camera")
      ->capture_default_str();
  cell->add_option("--camera-packet-loss", a->camera_packet_loss, "fraction of GVSP packets dropped")
      ->capture_default_str();
  cell->add_option("--camera-stop-after-s", a->camera_stop_after_s,
                   "fault: stop the camera after T s (0: never)")
      ->capture_default_str();
  cell->add_option("--camera-down-s", a->camera_down_s, "fault: camera stays away this long")
      ->capture_default_str();
  cell->add_option("--camera-offset-s", a->camera_offset_s, "camera device clock − sim clock")
      ->capture_default_str();
  cell->add_option("--protocol", a->protocol, "pose stream protocol: binary | rsi | egm")
      ->capture_default_str();
  cell->add_option("--pose-port", a->pose_port, "UDP port the pose stream is sent to (0: off)")
      ->capture_default_str();
  cell->add_option("--pose-latency-ms", a->pose_latency_ms, "fault: pose latency")
      ->capture_default_str();
  cell->add_option("--pose-jitter-ms", a->pose_jitter_ms, "fault: extra delay U(0, J)")
      ->capture_default_str();
  cell->add_option("--pose-loss", a->pose_loss, "fault: datagram loss probability")
      ->capture_default_str();
  cell->add_option("--pose-duplication", a->pose_duplication, "fault: duplication probability")
      ->capture_default_str();
  cell->add_option("--pose-reordering", a->pose_reordering, "fault: reordering probability")
      ->capture_default_str();
  cell->add_option("--controller-offset-s", a->controller_offset_s, "controller clock offset")
      ->capture_default_str();
  cell->add_option("--controller-drift-ppm", a->controller_drift_ppm, "controller clock drift")
      ->capture_default_str();
  cell->add_option("--realtime-priority", a->realtime_priority,
                   "SCHED_FIFO priority of the camera sender (0: normal; needs root)")
      ->capture_default_str();
  cell->add_option("--seed", a->seed, "random seed")->capture_default_str();
  cell->add_option("--sensor-out", a->sensor_out,
                   "write the sensor's nominal model (sensor.toml: camera + LED ring) to FILE");
  cell->add_option("--threads", a->threads, "render threads")->capture_default_str();
  cell->add_option("--width", a->width, "image width (px; the field of view is kept)")
      ->capture_default_str();
  cell->add_option("--height", a->height, "image height (px)")->capture_default_str();
  cell->add_flag("--loop-path", a->loop_path,
                 "run until stopped, shuttling forward and back over the first half of the "
                 "--prerender-s segment: frames and poses follow the same motion (soak runs)");
  cell->add_option("--truth-out", a->truth_out,
                   "write every served frame's true flange pose at its exposure midpoint (CSV)");
  cell->callback([a] { run_cell(*a); });
}

}  // namespace cfrp::tools
