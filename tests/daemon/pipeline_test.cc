// The daemon's pipeline in-process: frames rendered by the simulator come from a FakeCamera with
// device timestamps on their own clock, poses from a FakePoseSource on the controller's clock;
// the pipeline pairs, registers, estimates, fuses and checkpoints. Checked: every set whose N
// frames were all paired is fused and no set spans a gap, the fused fibre angle is right (the
// poses were paired correctly), and the store holds exactly the map's bricks.
#include "daemon/pipeline.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <thread>

#include "daemon/daemon_config.h"
#include "daemon/publisher.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"

namespace cfrp::daemon {
namespace {

using geometry::Pose3;
using namespace std::chrono_literals;

constexpr int kFrames = 40;
constexpr double kFps = 125;

struct World {
  std::shared_ptr<geometry::TriangleMesh> mesh =
      std::make_shared<geometry::TriangleMesh>(sim::make_three_hills());
  std::unique_ptr<sim::FibreField> field = sim::make_fibre_field(sim::fibre_field_preset("ud30"));
  sim::Sensor sensor;
  sim::Trajectory path;
  Pose3 T_base_part = Pose3::Identity(), T_flange_camera = Pose3::Identity();

  World() {
    sim::SensorConfig sc;
    sc.camera = {400, 200, 500.0, 500.0, 199.5, 99.5, {-0.08, 0.01, 0.0005, -0.0003, 0.0}};
    sensor = sim::make_sensor(sc);
    sim::ScanPathConfig pc;
    path = sim::plan_path(*mesh, sensor.nominal.camera, pc);
    T_base_part.translation() = Eigen::Vector3d(0.8, -0.2, 0.3);
    T_flange_camera.translation() = Eigen::Vector3d(0.0, 0.05, 0.12);
    T_flange_camera.linear() =
        Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  }
};

const World& world() {
  static const World w;
  return w;
}

// Feeds the fakes: frames k = 0 … kFrames−1 exposed at t_k = t0 + k / fps, poses at 250 Hz from
// 0.4 s before the first frame, skipping poses in [gap_start, gap_end) (path time). Each frame is
// pushed as soon as it is rendered, or, with `age_s` > 0, all at once after rendering, with every
// host time that far in the past (a pipeline that has fallen behind).
void feed(drivers::FakeCamera& camera, drivers::FakePoseSource& poses, double gap_start,
          double gap_end, double age_s = 0) {
  const World& w = world();
  const sim::RayCaster caster(*w.mesh);
  const sim::Renderer renderer(caster, *w.field, w.sensor);
  const double t0 = 1.0;
  const auto host0 =
      geometry::HostClock::now() -
      (age_s > 0 ? geometry::from_seconds(age_s + t0 + kFrames / kFps) : geometry::Duration{});
  const auto host = [&](double t) {
    return host0 + std::chrono::duration_cast<geometry::Duration>(std::chrono::duration<double>(t));
  };
  const auto ns = [](double t) { return static_cast<std::int64_t>(std::llround(t * 1e9)); };
  const double exposure = w.sensor.nominal.exposure_s;
  const double t_end = t0 + kFrames / kFps + 0.1;
  std::uint64_t seq = 0;
  for (double t = t0 - 0.4; t < t_end; t += 0.004) {
    if (t >= gap_start && t < gap_end) continue;
    drivers::PoseSample p;
    p.T_base_flange =
        w.T_base_part * w.path.at(geometry::from_seconds(t)) * w.T_flange_camera.inverse();
    p.controller_time = geometry::ControllerTime(geometry::Duration(ns(t + 2.0)));
    p.host_receive_time = host(t + 0.0005);
    p.seq = ++seq;
    poses.push(p);
  }
  std::vector<std::vector<std::uint8_t>> frames(kFrames);
  const auto push = [&](int k) {
    const double start = t0 + k / kFps;
    return camera.push(frames[static_cast<std::size_t>(k)],
                       geometry::CameraTime(geometry::Duration(ns(start + 5.0))),
                       host(start + exposure + 0.0003));
  };
  cv::Mat image;
  for (int k = 0; k < kFrames; ++k) {
    const double start = t0 + k / kFps;
    const Pose3 T = w.path.at(geometry::from_seconds(start + 0.5 * exposure));
    // Device frame id k + 1, LED (id + 0) mod 8 as the illumination sequences it.
    renderer.render(T, static_cast<int>((k + 1) % 8), static_cast<std::uint64_t>(k),
                    sim::RenderOptions{true, 2, false}, image, nullptr);
    frames[static_cast<std::size_t>(k)].resize(image.total() * 2);
    std::memcpy(frames[static_cast<std::size_t>(k)].data(), image.data, image.total() * 2);
    if (age_s == 0) {
      ASSERT_TRUE(push(k));
    }
  }
  if (age_s > 0) {
    for (int k = 0; k < kFrames; ++k) ASSERT_TRUE(push(k));
  }
}

ScanSetup make_setup() {
  const World& w = world();
  ScanSetup s;
  s.scan_id = "test-scan";
  s.mesh = w.mesh;
  s.T_base_part = w.T_base_part;
  s.T_flange_camera = w.T_flange_camera;
  s.camera = w.sensor.nominal.camera;
  s.estimation.led_positions_camera = w.sensor.nominal.led_positions_camera;
  return s;
}

SynchronizerConfig sync_config() {
  SynchronizerConfig c;
  c.camera_clock.min_samples = 4;
  c.pose_clock.min_samples = 20;
  return c;
}

PipelineConfig pipeline_config() {
  PipelineConfig c;
  c.exposure = geometry::from_seconds(world().sensor.nominal.exposure_s);
  c.led_offset = 0;  // LED = device frame id mod 8
  // The frames are pushed at once, ahead of real time, and checked one by one: never skipped as
  // stale, however slowly a loaded machine works through them.
  c.max_frame_age = geometry::Duration::zero();
  // Room for every set of the test in flight, so a starved fusion thread (a loaded machine)
  // delays sets instead of dropping them (fusion_backlog): these tests check pairing and fusion,
  // not capacity.
  c.results_per_worker = kFrames;
  return c;
}

template <typename Pred>
void wait_for(Pred done, std::chrono::seconds limit = 120s) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (!done() && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(10ms);
}

// Median of |fused azimuth − 30°| (axial) on the flat top and bottom of the part.
double median_flat_azimuth_error_deg(const mapping::FusionMap& map) {
  std::vector<double> err;
  map.for_each_voxel([&](const mapping::FusedVoxel& v) {
    if (v.normal.z() < std::cos(2.0 * M_PI / 180)) return;
    double az = std::atan2(v.direction.y(), v.direction.x()) * 180 / M_PI;
    double d = std::fmod(std::abs(az - 30.0), 180.0);
    err.push_back(std::min(d, 180.0 - d));
  });
  if (err.empty()) return 1e9;
  std::nth_element(err.begin(), err.begin() + static_cast<std::ptrdiff_t>(err.size() / 2),
                   err.end());
  return err[err.size() / 2];
}

TEST(Pipeline, FusesEveryCompleteSetWithTheRightPoses) {
  drivers::FakeCamera camera(400, 200, drivers::PixelFormat::kMono16, 64);
  drivers::FakePoseSource poses;
  FakePublisher publisher;
  Heartbeats heartbeats;
  const auto db = std::filesystem::temp_directory_path() /
                  ("cfrp-pipeline-" + std::to_string(::getpid()) + ".db");
  std::filesystem::remove(db);
  store::ScanStore store(db);
  const std::int64_t scan = store.create_scan({"three_hills", "", "", ""});
  store.set_state(scan, store::ScanState::kScanning);

  Pipeline pipeline(pipeline_config(), sync_config(), camera, poses, publisher, &store,
                    heartbeats);
  pipeline.start();
  ScanSetup setup = make_setup();
  setup.store_scan_id = scan;
  pipeline.begin_scan(setup, mapping::FusionMap(setup.fusion));
  feed(camera, poses, -1, -1);
  wait_for([&] {
    const auto c = pipeline.counters();
    return c.frames_paired + c.sync_clock_not_ready >= static_cast<std::uint64_t>(kFrames) &&
           c.sets_fused + c.window_gap + c.set_rejected + c.result_pool_empty >=
               c.frames_paired - 7;
  });
  mapping::FusionMap map = pipeline.end_scan();
  pipeline.stop();
  const PipelineCounters c = pipeline.counters();

  EXPECT_EQ(c.frames_in, static_cast<std::uint64_t>(kFrames));
  // The camera clock needs its first samples; every later frame is paired.
  EXPECT_EQ(c.frames_paired + c.sync_clock_not_ready, static_cast<std::uint64_t>(kFrames));
  EXPECT_LE(c.sync_clock_not_ready, 8u);
  EXPECT_EQ(c.sync_pose_gap + c.sync_timeout + c.sync_too_old, 0u);
  // Consecutive paired frames: every frame from the 8th on closes a set.
  EXPECT_EQ(c.sets_fused, c.frames_paired - 7)
      << "fusion_backlog " << c.result_pool_empty << ", rejected " << c.set_rejected;
  EXPECT_EQ(c.window_gap + c.set_rejected + c.worker_queue_full + c.frame_ring_full, 0u);
  EXPECT_EQ(c.stale_frame, 0u);  // max_frame_age 0: never skipped
  ASSERT_GT(map.num_voxels(), 1000u);
  // Uncalibrated sensor (true LED gains ±5 % unknown), 400×200: ≈ 1.7°; a wrong LED assignment
  // gives ≈ 44° (checked by hand with led_offset = 1), mispaired poses scatter the angles.
  EXPECT_LT(median_flat_azimuth_error_deg(map), 3.0);

  // Every brick of the map is in the store, byte for byte.
  EXPECT_GE(c.checkpoints, 1u);
  std::size_t stored = 0;
  store.for_each_brick(scan, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
    ++stored;
    const auto expected = map.encode_brick(key);
    EXPECT_TRUE(std::equal(bytes.begin(), bytes.end(), expected.begin(), expected.end()));
  });
  EXPECT_EQ(stored, map.num_bricks());

  // Subscribers saw updates and a final snapshot of the whole map: its fibre voxels (the
  // "no fibre" ones, seen but without an axis, stay in the store and the coverage).
  EXPECT_FALSE(publisher.updates().empty());
  ASSERT_TRUE(publisher.last_snapshot().has_value());
  std::size_t fibre_voxels = 0, no_fibre_voxels = 0;
  map.for_each_voxel([&](const mapping::FusedVoxel& v) { ++(v.fibre ? fibre_voxels : no_fibre_voxels); });
  EXPECT_EQ(publisher.last_snapshot()->voxels.size(), fibre_voxels);
  EXPECT_GT(no_fibre_voxels, 0u) << "the simulated field has gaps between tows";
  EXPECT_LT(no_fibre_voxels, fibre_voxels / 5);
  std::filesystem::remove(db);
}

TEST(Pipeline, NoSetSpansAPoseGap) {
  drivers::FakeCamera camera(400, 200, drivers::PixelFormat::kMono16, 64);
  drivers::FakePoseSource poses;
  FakePublisher publisher;
  Heartbeats heartbeats;
  Pipeline pipeline(pipeline_config(), sync_config(), camera, poses, publisher, nullptr,
                    heartbeats);
  pipeline.start();
  const ScanSetup setup = make_setup();
  pipeline.begin_scan(setup, mapping::FusionMap(setup.fusion));
  // 60 ms without poses in the middle of the frames (wider than max_pose_gap = 20 ms).
  feed(camera, poses, 1.0 + 16 / kFps, 1.0 + 16 / kFps + 0.06);
  wait_for([&] {
    const auto c = pipeline.counters();
    return c.frames_paired + c.sync_clock_not_ready + c.sync_pose_gap >=
           static_cast<std::uint64_t>(kFrames);
  });
  std::this_thread::sleep_for(300ms);
  pipeline.end_scan();
  pipeline.stop();
  const PipelineCounters c = pipeline.counters();
  // Frames whose exposure falls in the gap (≈ 60 ms × 125 fps) are dropped, never paired.
  EXPECT_GE(c.sync_pose_gap, 5u);
  EXPECT_LE(c.sync_pose_gap, 9u);
  EXPECT_EQ(c.frames_paired + c.sync_clock_not_ready + c.sync_pose_gap,
            static_cast<std::uint64_t>(kFrames));
  // Two runs of consecutive paired frames (≥ 8 each: warm-up ≤ 8 frames before frame 16, and
  // frames ~24…39 after): each run of length L yields L − 7 sets, so P paired frames give
  // P − 14 sets when nothing is registered across the gap.
  ASSERT_LE(c.sync_clock_not_ready, 8u);
  EXPECT_EQ(c.sets_fused, c.frames_paired - 14);
  EXPECT_GT(c.window_gap, 0u);
}

// Overload: frames that are already older than max_frame_age while a whole window of newer ones
// waits behind them are skipped (counted stale_frame) instead of adding their age to every later
// result; the newest window is still fused, with the right poses.
TEST(Pipeline, BehindItSkipsStaleFramesAndFusesTheNewestWindow) {
  drivers::FakeCamera camera(400, 200, drivers::PixelFormat::kMono16, 64);
  drivers::FakePoseSource poses;
  FakePublisher publisher;
  Heartbeats heartbeats;
  PipelineConfig config = pipeline_config();
  config.max_frame_age = std::chrono::milliseconds(100);
  config.workers = 1;        // one worker sees every frame once: the counts add up per frame
  config.worker_queue = 48;  // the whole burst fits: nothing dropped for a full queue
  config.frame_slots = 2 * config.worker_queue + 8;
  Pipeline pipeline(config, sync_config(), camera, poses, publisher, nullptr, heartbeats);
  pipeline.start();
  const ScanSetup setup = make_setup();
  pipeline.begin_scan(setup, mapping::FusionMap(setup.fusion));
  feed(camera, poses, -1, -1, /*age_s=*/2.0);  // every frame arrives 2 s old, all at once
  wait_for([&] {
    const auto c = pipeline.counters();
    return c.frames_paired + c.sync_clock_not_ready >= static_cast<std::uint64_t>(kFrames) &&
           c.sets_fused >= 1;
  });
  std::this_thread::sleep_for(500ms);
  mapping::FusionMap map = pipeline.end_scan();
  pipeline.stop();
  const PipelineCounters c = pipeline.counters();
  EXPECT_EQ(c.frames_paired + c.sync_clock_not_ready, static_cast<std::uint64_t>(kFrames));
  EXPECT_GT(c.stale_frame, 0u);
  EXPECT_GE(c.sets_fused, 1u);
  // A frame is either skipped or registered; a run of L consecutive registered frames closes
  // L − 7 sets, so the skipped frames' sets are never fused.
  EXPECT_LE(c.sets_fused, c.frames_paired - c.stale_frame - 7);
  EXPECT_EQ(c.set_rejected + c.worker_queue_full + c.frame_ring_full, 0u);
  ASSERT_GT(map.num_voxels(), 100u);
  EXPECT_LT(median_flat_azimuth_error_deg(map), 3.0);
}

// [registration] grid_step_px: 0 (the default) takes the coarsest step the fusion voxel allows
// at the sensor's stand-off; a configured step is kept; out of range is a config error.
TEST(PipelineConfig, TheGridStepIsTheVoxelsUnlessConfigured) {
  const DaemonConfig defaults = parse_daemon_config("");
  EXPECT_EQ(defaults.grid_step_px, 0);
  EXPECT_EQ(registration_for_scan(defaults, 0.15, 1000).grid_step_px, 3);  // 0.15 mm px, 0.5 mm voxel
  EXPECT_EQ(registration_for_scan(defaults, 0.15, 500).grid_step_px, 1);   // 0.3 mm px
  const DaemonConfig coarse = parse_daemon_config("[fusion]\nvoxel_mm = 0.3\n");
  EXPECT_EQ(registration_for_scan(coarse, 0.15, 1000).grid_step_px, 2);
  const DaemonConfig fixed = parse_daemon_config("[registration]\ngrid_step_px = 1\n");
  EXPECT_EQ(registration_for_scan(fixed, 0.15, 1000).grid_step_px, 1);
  EXPECT_THROW(parse_daemon_config("[registration]\ngrid_step_px = 5\n"), std::exception);
}

}  // namespace
}  // namespace cfrp::daemon
