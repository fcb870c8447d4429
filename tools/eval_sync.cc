// cfrp-inspect eval sync: the simulated robot's pose stream (sim/pose_streamer.h) over loopback
// into the real UdpPoseSource and the Synchronizer, with frames from a camera; errors of the
// pose assigned to each frame against the simulator's ground truth at the true exposure midpoint.
//
// Frames: until the live cell's Aravis path is wired here, a simulated camera clock stands in
// (device clock with its own offset and drift, exposures at a fixed rate, host arrival after a
// fixed readout latency + jitter). It sits behind FrameFeed: the real camera (drivers/camera.h
// frames with device and host timestamps) plugs in as another FrameFeed, with the live cell's
// exposure log as ground truth.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>

#include "daemon/synchronizer.h"
#include "drivers/pose_udp.h"
#include "sim/parts.h"
#include "sim/pose_streamer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"
#include "tools/commands.h"

namespace cfrp::tools {
namespace {

using geometry::Duration;

// Where frames come from, and the ground truth of their exposures.
class FrameFeed {
 public:
  virtual ~FrameFeed() = default;
  // Appends the frames that have arrived by `now`.
  virtual void poll(geometry::HostTime now, std::vector<daemon::FrameStamp>& out) = 0;
  // Host time of the next arrival (for the wait), nullopt when the feed is exhausted.
  virtual std::optional<geometry::HostTime> next_arrival() const = 0;
  // True exposure midpoint (simulator true time, s) of a frame.
  virtual double true_exposure_mid_s(std::uint64_t frame_id) const = 0;
};

struct SimCameraConfig {
  double fps = 125;
  double exposure_s = 1e-3;
  double offset_s = 50;  // camera clock = offset + t·(1 + drift)
  double drift_ppm = -20;
  double latency_s = 1e-3;          // exposure end → host arrival (readout, transfer), fixed part
  double jitter_s = 0.2e-3;         // + U(0, jitter)
  double start_s = 0.1, end_s = 1;  // exposures within [start, end] true time
  std::uint64_t seed = 2;
};

class SimulatedCameraClock final : public FrameFeed {
 public:
  SimulatedCameraClock(const SimCameraConfig& c, const sim::PoseStreamer& clock)
      : c_(c), clock_(clock), rng_(c.seed) {
    const double period = 1.0 / c.fps;
    const double drift = 1 + c.drift_ppm * 1e-6;
    // Exposures on the camera's own ticks.
    double m = std::ceil((c.offset_s + c.start_s * drift) / period) * period;
    std::uniform_real_distribution<double> u(0, 1);
    for (std::uint64_t id = 1;; ++id, m += period) {
      const double t = (m - c.offset_s) / drift;
      if (t + c.exposure_s > c.end_s) break;
      Frame f;
      f.stamp.frame_id = id;
      f.stamp.exposure_start = geometry::CameraTime(Duration(std::llround(m * 1e9)));
      f.stamp.exposure = Duration(std::llround(c.exposure_s * drift * 1e9));
      f.arrival_true_s = t + c.exposure_s + c.latency_s + c.jitter_s * u(rng_);
      f.mid_true_s = t + c.exposure_s / 2;
      frames_.push_back(f);
    }
  }
  void poll(geometry::HostTime now, std::vector<daemon::FrameStamp>& out) override {
    while (next_ < frames_.size() && clock_.host_time_of(frames_[next_].arrival_true_s) <= now) {
      daemon::FrameStamp s = frames_[next_].stamp;
      s.host_receive_time = clock_.host_time_of(frames_[next_].arrival_true_s);
      out.push_back(s);
      ++next_;
    }
  }
  std::optional<geometry::HostTime> next_arrival() const override {
    if (next_ >= frames_.size()) return std::nullopt;
    return clock_.host_time_of(frames_[next_].arrival_true_s);
  }
  double true_exposure_mid_s(std::uint64_t id) const override { return frames_[id - 1].mid_true_s; }
  std::size_t size() const { return frames_.size(); }

 private:
  struct Frame {
    daemon::FrameStamp stamp;
    double arrival_true_s = 0, mid_true_s = 0;
  };
  SimCameraConfig c_;
  const sim::PoseStreamer& clock_;
  std::mt19937_64 rng_;
  std::vector<Frame> frames_;
  std::size_t next_ = 0;
};

struct Args {
  double latency_ms = 2, jitter_ms = 1, loss = 0.05, drift_ppm = 50, seconds = 20;
  double duplication = 0, reordering = 0, offset_s = 1000;
  double speed = 1;                // real time: the host clock is the true clock (see PoseStreamer)
  double assumed_latency_ms = -1;  // the synchronizer's calibrated latency (default: the true one)
  double max_pose_gap_ms = 20, max_wait_ms = 50;
  double camera_drift_ppm = -20, fps = 125, exposure_ms = 1;
  double speed_mps = 0.1, pose_noise_mm = 0;
  std::string protocol = "binary", part = "three_hills", json;
  std::uint64_t seed = 1;
};

nlohmann::json summary(std::vector<double> v, bool with_max) {
  nlohmann::json j;
  if (v.empty()) return nlohmann::json{{"mean", nullptr}, {"p95", nullptr}};
  std::sort(v.begin(), v.end());
  double sum = 0;
  for (double x : v) sum += x;
  j["mean"] = sum / static_cast<double>(v.size());
  j["p95"] = v[static_cast<std::size_t>(0.95 * static_cast<double>(v.size() - 1))];
  if (with_max) j["max"] = v.back();
  return j;
}

void run(const Args& a) {
  const drivers::PoseProtocol protocol = [&] {
    try {
      return drivers::parse_pose_protocol(a.protocol);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
  }();
  if (!(a.seconds >= 1)) throw UsageError("--seconds must be >= 1");
  const auto mesh = sim::make_named_part(a.part);
  if (!mesh) throw UsageError("--part must be a procedural part name");
  sim::ScanPathConfig pc;
  pc.speed_mps = a.speed_mps;
  pc.max_seconds = a.seconds + 1;
  const sim::Trajectory traj = sim::plan_path(*mesh, sim::SensorConfig{}.camera, pc);
  sim::CellConfig cell;

  drivers::UdpPoseSourceConfig src_cfg;
  src_cfg.protocol = protocol;
  src_cfg.bind_address = "127.0.0.1";
  src_cfg.robot_address = "127.0.0.1";
  src_cfg.rsi_cycle_ms = static_cast<int>(std::lround(1000 / cell.robot_rate_hz));
  drivers::UdpPoseSource source(src_cfg);

  sim::PoseStreamerConfig sc;
  sc.protocol = protocol;
  sc.target_port = source.local_port();
  sc.speed = a.speed;
  sc.duration_s = std::min(a.seconds, geometry::to_seconds(traj.duration()));
  sc.latency_s = a.latency_ms * 1e-3;
  sc.jitter_s = a.jitter_ms * 1e-3;
  sc.loss = a.loss;
  sc.duplication = a.duplication;
  sc.reordering = a.reordering;
  sc.controller_offset_s = a.offset_s;
  sc.controller_drift_ppm = a.drift_ppm;
  sc.pose_noise_m = a.pose_noise_mm * 1e-3;
  sc.seed = a.seed;
  sim::PoseStreamer streamer(traj, cell, sc);

  SimCameraConfig cc;
  cc.fps = a.fps;
  cc.exposure_s = a.exposure_ms * 1e-3;
  cc.drift_ppm = a.camera_drift_ppm;
  cc.end_s = sc.duration_s - 0.05;
  cc.seed = a.seed + 1;

  daemon::SynchronizerConfig syc;
  syc.max_pose_gap = Duration(std::llround(a.max_pose_gap_ms * 1e6));
  syc.max_wait = Duration(std::llround(a.max_wait_ms * 1e6 / a.speed));
  const double assumed = a.assumed_latency_ms >= 0 ? a.assumed_latency_ms : a.latency_ms;
  // Latencies are in true time; the host clock runs `speed` times slower.
  syc.pose_clock.fixed_latency = Duration(std::llround(assumed * 1e6 / a.speed));
  syc.camera_clock.fixed_latency = Duration(std::llround(cc.latency_s * 1e9 / a.speed));
  daemon::Synchronizer sync(syc);

  streamer.start();
  SimulatedCameraClock camera(cc, streamer);
  std::vector<drivers::PoseSample> poses;
  std::vector<daemon::FrameStamp> frames;
  std::vector<daemon::SyncedFrame> out;
  poses.reserve(256);
  out.reserve(camera.size() + 16);
  const auto step = [&](Duration max_wait) {
    Duration wait = max_wait;
    if (auto next = camera.next_arrival()) {
      wait = std::clamp<Duration>(*next - geometry::HostClock::now(), Duration::zero(), wait);
    }
    poses.clear();
    source.poll(poses, wait);
    for (const auto& p : poses) sync.add_pose(p);
    const geometry::HostTime now = geometry::HostClock::now();
    frames.clear();
    camera.poll(now, frames);
    for (const auto& f : frames) sync.add_frame(f);
    sync.collect(now, out);
  };
  while (!streamer.finished()) step(std::chrono::milliseconds(2));
  const auto drain_until = geometry::HostClock::now() + std::chrono::milliseconds(200);
  while (geometry::HostClock::now() < drain_until) step(std::chrono::milliseconds(5));
  streamer.stop();
  sync.collect(geometry::HostClock::now() + std::chrono::seconds(10), out);

  const double cdrift = 1 + a.drift_ppm * 1e-6;
  std::vector<double> time_err_us, pose_err_mm, rot_err_deg;
  double bias_sum = 0;
  for (const auto& f : out) {
    if (f.outcome != daemon::FrameOutcome::kPaired) continue;
    const double t = camera.true_exposure_mid_s(f.frame.frame_id);
    const double err_s =
        static_cast<double>((f.exposure_mid_controller - streamer.controller_time_of(t)).count()) *
        1e-9 / cdrift;
    time_err_us.push_back(std::abs(err_s) * 1e6);
    bias_sum += err_s * 1e6;
    const geometry::Pose3 truth = streamer.true_T_base_flange(t);
    pose_err_mm.push_back(geometry::translation_distance(f.T_base_flange, truth) * 1e3);
    rot_err_deg.push_back(
        geometry::rad_to_deg(geometry::rotation_angle_between(f.T_base_flange, truth)));
  }
  const daemon::SynchronizerStats ss = sync.stats();
  const drivers::PoseSourceStats ps = source.stats();
  const sim::PoseStreamerStats st = streamer.stats();
  nlohmann::json j;
  j["frames"] = ss.frames;
  j["paired"] = ss.paired;
  j["dropped"] = {{"no_pose", ss.dropped_pose_gap + ss.dropped_too_old + ss.dropped_timeout},
                  {"pose_gap", ss.dropped_pose_gap},
                  {"too_old", ss.dropped_too_old},
                  {"timeout", ss.dropped_timeout},
                  {"clock_not_ready", ss.dropped_clock_not_ready},
                  {"queue_full", ss.dropped_queue_full},
                  {"camera", 0}};
  j["time_error_us"] = summary(time_err_us, true);
  j["time_error_us"]["bias"] =
      time_err_us.empty() ? 0.0 : bias_sum / static_cast<double>(time_err_us.size());
  j["pose_error_mm"] = summary(pose_err_mm, false);
  j["rotation_error_deg"] = summary(rot_err_deg, false);
  j["clock"] = {{"controller_drift_ppm_true", a.drift_ppm},
                {"controller_drift_ppm_est", -ss.pose_clock.drift_ppm},
                {"camera_drift_ppm_true", a.camera_drift_ppm},
                {"camera_drift_ppm_est", -ss.camera_clock.drift_ppm}};
  j["pose_stream"] = {{"protocol", a.protocol},
                      {"generated", st.generated},
                      {"datagrams", st.datagrams},
                      {"lost", st.lost},
                      {"duplicated", st.duplicated},
                      {"reordered_sent", st.reordered},
                      {"max_send_lateness_us", st.max_send_lateness_us},
                      {"received", ps.packets},
                      {"accepted", ps.accepted},
                      {"malformed", ps.malformed},
                      {"foreign_dropped", ps.foreign_dropped},
                      {"duplicates", ps.duplicates},
                      {"reordered", ps.reordered},
                      {"missing", ps.missing},
                      {"rsi_replies_sent", ps.replies_sent},
                      {"rsi_replies_received", st.rsi_replies},
                      {"rsi_late_replies", st.rsi_late_replies},
                      {"rsi_missing_replies", st.rsi_missing_replies},
                      {"poses_late_in_sync", ss.poses_late}};
  j["config"] = {{"latency_ms", a.latency_ms},
                 {"jitter_ms", a.jitter_ms},
                 {"loss", a.loss},
                 {"drift_ppm", a.drift_ppm},
                 {"seconds", sc.duration_s},
                 {"speed", a.speed},
                 {"assumed_latency_ms", assumed},
                 {"max_pose_gap_ms", a.max_pose_gap_ms},
                 {"camera",
                  {{"fps", a.fps},
                   {"exposure_ms", a.exposure_ms},
                   {"drift_ppm", a.camera_drift_ppm},
                   {"source", "simulated clock"}}},
                 {"part", a.part},
                 {"speed_mps", a.speed_mps},
                 {"seed", a.seed}};
  const std::string text = j.dump(2);
  std::printf("%s\n", text.c_str());
  if (!a.json.empty()) {
    std::ofstream f(a.json);
    f << text << "\n";
    if (!f) throw std::runtime_error("cannot write " + a.json);
  }
}

}  // namespace

void add_eval_sync_command(CLI::App& eval) {
  auto a = std::make_shared<Args>();
  auto* c = eval.add_subcommand(
      "sync",
      "pose stream (simulated robot over loopback) + UdpPoseSource + synchronizer accuracy");
  c->add_option("--latency-ms", a->latency_ms, "pose stream latency")->capture_default_str();
  c->add_option("--jitter-ms", a->jitter_ms, "extra delay U(0, J)")->capture_default_str();
  c->add_option("--loss", a->loss, "datagram loss probability")->capture_default_str();
  c->add_option("--drift-ppm", a->drift_ppm, "controller clock drift")->capture_default_str();
  c->add_option("--offset-s", a->offset_s, "controller clock offset")->capture_default_str();
  c->add_option("--seconds", a->seconds, "streamed duration")->capture_default_str();
  c->add_option("--protocol", a->protocol, "binary | rsi | egm")->capture_default_str();
  c->add_option("--duplication", a->duplication, "duplication probability")->capture_default_str();
  c->add_option("--reordering", a->reordering, "reordering probability")->capture_default_str();
  c->add_option("--assumed-latency-ms", a->assumed_latency_ms,
                "fixed latency the synchronizer is calibrated with (default: the true one)");
  c->add_option("--max-pose-gap-ms", a->max_pose_gap_ms, "synchronizer")->capture_default_str();
  c->add_option("--max-wait-ms", a->max_wait_ms, "synchronizer")->capture_default_str();
  c->add_option("--camera-drift-ppm", a->camera_drift_ppm, "camera clock drift")
      ->capture_default_str();
  c->add_option("--fps", a->fps, "camera frame rate")->capture_default_str();
  c->add_option("--exposure-ms", a->exposure_ms, "exposure time")->capture_default_str();
  c->add_option("--part", a->part, "procedural part for the path")->capture_default_str();
  c->add_option("--speed-mps", a->speed_mps, "sensor speed")->capture_default_str();
  c->add_option("--pose-noise-mm", a->pose_noise_mm, "reported pose noise")->capture_default_str();
  c->add_option("--seed", a->seed, "random seed")->capture_default_str();
  c->add_option("--json", a->json, "write the report here");
  c->callback([a] { run(*a); });
}

}  // namespace cfrp::tools
