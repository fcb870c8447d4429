#include "daemon/pipeline.h"

#include <readerwriterqueue/readerwriterqueue.h>

#include <algorithm>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <map>
#include <mutex>
#include <opencv2/core.hpp>
#include <thread>
#include <unordered_set>

#include "geometry/validation.h"
#include "mapping/coverage.h"

namespace cfrp::daemon {
namespace {

using moodycamel::ReaderWriterQueue;
using Clock = geometry::HostClock;

std::int64_t to_ns(geometry::HostTime t) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

struct Counter {
  std::atomic<std::uint64_t> v{0};
  void add(std::uint64_t n = 1) { v.fetch_add(n, std::memory_order_relaxed); }
  std::uint64_t get() const { return v.load(std::memory_order_relaxed); }
};

// A frame's pixels, copied once by sync and shared by every worker (refcount = workers that
// still have to read it).
struct FrameSlot {
  cv::Mat image;  // CV_16UC1
  std::atomic<int> refs{0};
};

struct PosedFrameMsg {
  int slot = -1;
  geometry::Pose3 T_part_camera;
  int led = 0;
  std::uint64_t frame_id = 0;
  std::int64_t exposure_host_ns = 0;
};

// One set's worth of results, cycled between a worker and fusion (no allocation per set once
// warm: the vectors keep their capacity).
struct SetResult {
  mapping::RegisteredSet set;
  mapping::FibreMeasurements fibres;
  std::int64_t exposure_host_ns = 0;
};

struct Worker {
  int index = 0;
  std::unique_ptr<mapping::Registration> registration;
  std::unique_ptr<mapping::RegistrationRefiner> refiner;  // docs/registration.md "Shift refinement"
  std::unique_ptr<ReaderWriterQueue<PosedFrameMsg>> in;
  std::unique_ptr<ReaderWriterQueue<SetResult*>> out, free;
  std::vector<std::unique_ptr<SetResult>> results;
  std::thread thread;
  int heartbeat = -1;
};

}  // namespace

std::vector<std::string> PipelineConfig::validate() const {
  std::vector<std::string> p;
  if (workers < 1 || workers > 16) p.push_back("pipeline.workers must be in [1, 16]");
  if (frame_queue < 4) p.push_back("pipeline.frame_queue must be ≥ 4");
  if (pose_queue < 16) p.push_back("pipeline.pose_queue must be ≥ 16");
  if (worker_queue < 2) p.push_back("pipeline.worker_queue must be ≥ 2");
  if (frame_slots < 2 * worker_queue + 8)
    p.push_back("pipeline.frame_slots must be ≥ 2 × worker_queue + 8");
  if (results_per_worker < 1) p.push_back("pipeline.results_per_worker must be ≥ 1");
  if (max_frame_age < geometry::Duration::zero())
    p.push_back("pipeline.max_frame_age must be ≥ 0");
  if (live_update_period <= geometry::Duration::zero())
    p.push_back("pipeline.live_update_period must be > 0");
  if (snapshot_period <= geometry::Duration::zero())
    p.push_back("pipeline.snapshot_period must be > 0");
  if (checkpoint_period <= geometry::Duration::zero() ||
      checkpoint_period > std::chrono::seconds(1))
    p.push_back("pipeline.checkpoint_period must be in (0, 1 s] (≤ 1 s of data at risk)");
  if (led_offset < 0) p.push_back("pipeline.led_offset must be ≥ 0");
  for (int led : led_order) {
    if (led < 0 || led >= static_cast<int>(led_order.size())) {
      p.push_back("pipeline.led_order entries must be LED indices in [0, N)");
      break;
    }
  }
  return p;
}

std::vector<DropCounter> PipelineCounters::dropped() const {
  std::vector<DropCounter> d;
  auto add = [&](const char* name, std::uint64_t n) {
    if (n) d.push_back({name, n});
  };
  add("frame_queue_full", frame_queue_full);
  add("pose_queue_full", pose_queue_full);
  add("frame_bad_size", frame_bad_size);
  add("no_pose_gap", sync_pose_gap);
  add("no_pose_too_old", sync_too_old);
  add("no_pose_timeout", sync_timeout);
  add("clock_not_ready", sync_clock_not_ready);
  add("sync_queue_full", sync_queue_full);
  add("frame_ring_full", frame_ring_full);
  add("worker_queue_full", worker_queue_full);
  add("window_gap", window_gap);
  add("stale_frame", stale_frame);
  add("set_rejected", set_rejected);
  add("fusion_backlog", result_pool_empty);
  add("checkpoint_failures", checkpoint_failures);
  add("publish_failures", publish_failures);
  return d;
}

struct Pipeline::Impl {
  Impl(const PipelineConfig& c, const SynchronizerConfig& s, drivers::Camera& cam,
       drivers::PoseSource& p, Publisher& pub, store::ScanStore* st, Heartbeats& hb)
      : config(c),
        sync_config(s),
        camera(cam),
        poses(p),
        publisher(pub),
        store(st),
        heartbeats(hb),
        synchronizer(s),
        frames(static_cast<std::size_t>(c.frame_queue)),
        pose_queue(static_cast<std::size_t>(c.pose_queue)),
        slots(static_cast<std::size_t>(c.frame_slots)) {
    geometry::throw_if_invalid(c.validate(), "pipeline configuration");
  }

  PipelineConfig config;
  SynchronizerConfig sync_config;
  drivers::Camera& camera;
  drivers::PoseSource& poses;
  Publisher& publisher;
  store::ScanStore* store;
  Heartbeats& heartbeats;

  // --- long-lived stages ---
  std::atomic<bool> running{false};
  std::thread acquisition_thread, pose_thread, sync_thread;
  Synchronizer synchronizer;  // owned by the sync thread while running
  mutable std::mutex sync_stats_mutex, pose_stats_mutex;
  drivers::PoseSourceStats pose_stats_copy;
  std::optional<drivers::PoseSample> last_pose;  // under pose_stats_mutex
  SynchronizerStats sync_stats_copy;
  ReaderWriterQueue<drivers::Frame> frames;
  ReaderWriterQueue<drivers::PoseSample> pose_queue;
  std::vector<FrameSlot> slots;
  std::size_t next_slot = 0;
  int frame_width = 0, frame_height = 0;

  // --- per scan ---
  std::mutex scan_mutex;  // control thread vs sync thread's view of the scan
  std::atomic<bool> scan_active{false};
  std::atomic<bool> scan_draining{false};
  ScanSetup setup;
  int set_size = 8;
  std::vector<std::unique_ptr<Worker>> workers;
  std::thread fusion_thread, store_thread;
  std::atomic<int> workers_running{0};
  mapping::FusionMap map;
  std::atomic<std::size_t> voxel_count{0};
  std::atomic<double> coverage_fraction{0};

  // fusion → store
  std::mutex store_mutex;
  std::condition_variable store_cv;
  std::map<std::int64_t, std::vector<std::uint8_t>> store_pending;
  bool store_stop = false;
  bool store_flush_requested = false;
  std::uint64_t store_flushes_done = 0;

  // latency ring (fusion writes, counters() reads)
  mutable std::mutex latency_mutex;
  std::vector<double> latency_ms;
  std::size_t latency_next = 0;

  Counter frames_in, poses_in, frames_paired, frames_idle, sets_registered, sets_refined, sets_fused,
      measurements_fused, frame_queue_full, pose_queue_full, frame_bad_size, frame_ring_full,
      worker_queue_full, window_gap, stale_frame, set_rejected, result_pool_empty, checkpoints,
      checkpoint_failures, bricks_checkpointed, live_updates, snapshots, publish_failures,
      camera_open_failures;

  // ------------------------------------------------------------------------------------------
  // The camera is opened here, not in start(): a missing camera is a state the daemon reports
  // (camera_error) and keeps retrying, not a reason to stop.
  std::atomic<bool> camera_started{false};
  mutable std::mutex camera_error_mutex;
  std::string camera_error;

  void acquisition_loop(int hb) {
    auto backoff = std::chrono::milliseconds(100);
    while (running.load()) {
      heartbeats.beat(hb);
      if (!camera_started.load()) {
        try {
          camera.start();
          camera_started = true;
          std::lock_guard lock(camera_error_mutex);
          camera_error.clear();
        } catch (const std::exception& e) {
          {
            std::lock_guard lock(camera_error_mutex);
            camera_error = e.what();
          }
          camera_open_failures.add();
          for (auto waited = std::chrono::milliseconds(0); waited < backoff && running.load();
               waited += std::chrono::milliseconds(50)) {
            heartbeats.beat(hb);
            std::this_thread::sleep_for(std::chrono::milliseconds(50));
          }
          backoff = std::min(backoff * 2, std::chrono::milliseconds(2000));
          continue;
        }
      }
      auto frame = camera.next_frame(std::chrono::milliseconds(50));
      if (!frame) continue;
      frames_in.add();
      if (!frames.try_enqueue(std::move(*frame))) frame_queue_full.add();
    }
    heartbeats.retire(hb);
  }

  void pose_loop(int hb) {
    std::vector<drivers::PoseSample> batch;
    batch.reserve(256);
    while (running.load()) {
      heartbeats.beat(hb);
      batch.clear();
      poses.poll(batch, std::chrono::milliseconds(20));
      for (const auto& p : batch) {
        poses_in.add();
        if (!pose_queue.try_enqueue(p)) pose_queue_full.add();
      }
      std::lock_guard lock(pose_stats_mutex);
      pose_stats_copy = poses.stats();
      if (!batch.empty()) last_pose = batch.back();
    }
    heartbeats.retire(hb);
  }

  // Pending frames: (frame id, slot) of frames handed to the synchronizer, not yet resolved.
  std::vector<std::pair<std::uint64_t, int>> pending;

  int take_slot() {
    for (std::size_t k = 0; k < slots.size(); ++k) {
      const std::size_t i = (next_slot + k) % slots.size();
      if (slots[i].refs.load(std::memory_order_acquire) == 0) {
        next_slot = (i + 1) % slots.size();
        return static_cast<int>(i);
      }
    }
    return -1;
  }

  // Copies the frame into a slot (CV_16UC1). Returns the slot or −1 (dropped, counted).
  int store_frame(const drivers::Frame& f) {
    if (frame_width == 0) {
      frame_width = f.width;
      frame_height = f.height;
    }
    const std::size_t bpp = static_cast<std::size_t>(drivers::bytes_per_pixel(f.format));
    if (f.width != frame_width || f.height != frame_height || f.pixels.empty() ||
        f.pixels.size() < static_cast<std::size_t>(f.width) * f.height * bpp) {
      frame_bad_size.add();
      return -1;
    }
    const int s = take_slot();
    if (s < 0) {
      frame_ring_full.add();
      return -1;
    }
    cv::Mat& m = slots[static_cast<std::size_t>(s)].image;
    m.create(f.height, f.width, CV_16UC1);  // allocates only the first time
    if (bpp == 2) {
      std::memcpy(m.data, f.pixels.data(), static_cast<std::size_t>(f.width) * f.height * 2);
    } else {
      cv::Mat src(f.height, f.width, CV_8UC1, const_cast<std::uint8_t*>(f.pixels.data()));
      src.convertTo(m, CV_16UC1);
    }
    slots[static_cast<std::size_t>(s)].refs.store(1, std::memory_order_release);  // sync's ref
    return s;
  }

  void release(int slot, int n = 1) {
    slots[static_cast<std::size_t>(slot)].refs.fetch_sub(n, std::memory_order_acq_rel);
  }

  void dispatch(const SyncedFrame& sf, int slot) {
    // Under scan_mutex: end_scan() flips scan_draining under it, so no frame is handed to a
    // worker that has already finished.
    std::lock_guard lock(scan_mutex);
    if (!scan_active.load(std::memory_order_acquire) || scan_draining.load()) {
      frames_idle.add();
      release(slot);
      return;
    }
    const geometry::Pose3 T_part_camera =
        setup.T_base_part.inverse() * sf.T_base_flange * setup.T_flange_camera;
    PosedFrameMsg msg;
    msg.slot = slot;
    msg.T_part_camera = T_part_camera;
    msg.frame_id = sf.frame.frame_id;
    std::uint64_t index = sf.frame.frame_id;
    if (config.led_index == PipelineConfig::LedIndex::kDeviceTime) {
      const double t = geometry::to_seconds(sf.frame.exposure_start.time_since_epoch());
      index = static_cast<std::uint64_t>(std::llround(std::max(0.0, t) * config.frame_rate_hz));
    }
    const auto k = static_cast<std::size_t>(
        (index + static_cast<std::uint64_t>(config.led_offset)) %
        static_cast<std::uint64_t>(set_size));
    msg.led = config.led_order.empty() ? static_cast<int>(k) : config.led_order[k];
    msg.exposure_host_ns = to_ns(sf.exposure_mid_host);
    const int n = static_cast<int>(workers.size());
    slots[static_cast<std::size_t>(slot)].refs.fetch_add(n, std::memory_order_acq_rel);
    for (auto& w : workers) {
      if (!w->in->try_enqueue(msg)) {
        worker_queue_full.add();
        release(slot);
      }
    }
    release(slot);  // sync's own reference
  }

  std::FILE* pair_log = nullptr;
  std::vector<char> pair_log_buffer;

  void open_pair_log() {
    if (config.pair_log.empty() || pair_log) return;
    pair_log = std::fopen(config.pair_log.c_str(), "a");  // appended across device restarts
    if (!pair_log) throw std::runtime_error("cannot write the pair log " + config.pair_log);
    pair_log_buffer.resize(1 << 20);
    std::setvbuf(pair_log, pair_log_buffer.data(), _IOFBF, pair_log_buffer.size());
    if (std::ftell(pair_log) == 0)
      std::fputs("frame_id,device_ts_ns,outcome,exposure_mid_host_ns,x_m,y_m,z_m,qw,qx,qy,qz\n",
               pair_log);
  }

  void log_pair(const SyncedFrame& sf) {
    const long long dev = static_cast<long long>(
        std::chrono::duration_cast<std::chrono::nanoseconds>(
            sf.frame.exposure_start.time_since_epoch())
            .count());
    if (sf.outcome != FrameOutcome::kPaired) {
      std::fprintf(pair_log, "%llu,%lld,%s,%lld,,,,,,,\n",
                   static_cast<unsigned long long>(sf.frame.frame_id), dev, to_string(sf.outcome),
                   static_cast<long long>(to_ns(sf.exposure_mid_host)));
      return;
    }
    const Eigen::Quaterniond q(sf.T_base_flange.rotation());
    const Eigen::Vector3d p = sf.T_base_flange.translation();
    std::fprintf(pair_log, "%llu,%lld,paired,%lld,%.9f,%.9f,%.9f,%.12f,%.12f,%.12f,%.12f\n",
                 static_cast<unsigned long long>(sf.frame.frame_id), dev,
                 static_cast<long long>(to_ns(sf.exposure_mid_host)), p.x(), p.y(), p.z(), q.w(),
                 q.x(), q.y(), q.z());
  }

  void sync_loop(int hb) {
    std::vector<SyncedFrame> out;
    out.reserve(256);
    pending.reserve(static_cast<std::size_t>(sync_config.max_pending) + 8);
    auto last_stats = Clock::now();
    while (running.load()) {
      heartbeats.beat(hb);
      bool idle = true;
      drivers::PoseSample p;
      while (pose_queue.try_dequeue(p)) {
        synchronizer.add_pose(p);
        idle = false;
      }
      drivers::Frame f;
      while (frames.try_dequeue(f)) {
        idle = false;
        const int slot = store_frame(f);
        if (slot < 0) continue;
        FrameStamp stamp;
        stamp.frame_id = f.frame_id;
        stamp.exposure_start = f.device_ts;
        stamp.exposure = config.exposure;
        stamp.host_receive_time = f.host_ts;
        if (!synchronizer.add_frame(stamp)) {
          release(slot);
          continue;
        }
        pending.emplace_back(f.frame_id, slot);
      }
      out.clear();
      synchronizer.collect(Clock::now(), out);
      for (const SyncedFrame& sf : out) {
        if (pair_log) log_pair(sf);
        auto it = std::find_if(pending.begin(), pending.end(),
                               [&](const auto& e) { return e.first == sf.frame.frame_id; });
        if (it == pending.end()) continue;
        const int slot = it->second;
        pending.erase(it);
        if (sf.outcome == FrameOutcome::kPaired) {
          frames_paired.add();
          dispatch(sf, slot);
        } else {
          release(slot);
        }
      }
      const auto now = Clock::now();
      if (now - last_stats > std::chrono::milliseconds(100)) {
        std::lock_guard lock(sync_stats_mutex);
        sync_stats_copy = synchronizer.stats();
        last_stats = now;
      }
      if (idle && out.empty()) std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    for (const auto& e : pending) release(e.second);
    pending.clear();
    heartbeats.retire(hb);
  }

  // ------------------------------------------------------------------------------------------
  void worker_loop(Worker& w) {
    std::uint64_t last_id = 0;
    int run = 0;
    bool gap_seen = false;
    const std::uint64_t nw = workers.size();
    const std::int64_t max_age_ns =
        std::chrono::duration_cast<std::chrono::nanoseconds>(config.max_frame_age).count();
    PosedFrameMsg msg;
    while (true) {
      heartbeats.beat(w.heartbeat);
      if (!w.in->try_dequeue(msg)) {
        if (scan_draining.load()) break;
        std::this_thread::sleep_for(std::chrono::microseconds(200));
        continue;
      }
      if (max_age_ns > 0 && !scan_draining.load() &&
          w.in->size_approx() >= static_cast<std::size_t>(set_size) &&
          to_ns(Clock::now()) - msg.exposure_host_ns > max_age_ns) {
        // Behind (old, and a whole window of newer frames waits behind it): this frame would only
        // add latency. The window restarts with the fresher frames.
        release(msg.slot);
        stale_frame.add();
        run = 0;
        continue;
      }
      mapping::PosedImage image{slots[static_cast<std::size_t>(msg.slot)].image, msg.T_part_camera,
                                msg.led, msg.frame_id};
      const mapping::SetStatus st = w.registration->add_frame(image);
      release(msg.slot);
      if (msg.frame_id == last_id + 1 && run > 0) {
        ++run;
      } else {
        if (run > 0) gap_seen = true;
        run = 1;
      }
      last_id = msg.frame_id;
      if (st != mapping::SetStatus::kOk) {
        set_rejected.add();
        run = 0;
        continue;
      }
      if (msg.frame_id % nw != static_cast<std::uint64_t>(w.index)) continue;
      if (run < set_size) {
        if (gap_seen) window_gap.add();
        continue;
      }
      SetResult* r = nullptr;
      if (!w.free->try_dequeue(r)) {
        result_pool_empty.add();
        continue;
      }
      if (w.registration->register_latest(r->set) != mapping::SetStatus::kOk) {
        set_rejected.add();
        w.free->try_enqueue(r);
        continue;
      }
      sets_registered.add();
      mapping::ShiftRefinementStats refinement;
      w.refiner->estimate(*w.registration, r->set, setup.estimation, setup.filter, r->fibres, nullptr,
                          &refinement);
      if (refinement.applied) sets_refined.add();
      if (!setup.lut.empty()) mapping::apply_angle_lut(setup.lut, r->set, r->fibres);
      r->exposure_host_ns = msg.exposure_host_ns;
      w.out->try_enqueue(r);  // capacity = pool size: never full
    }
    heartbeats.retire(w.heartbeat);
    workers_running.fetch_sub(1);
  }

  // ------------------------------------------------------------------------------------------
  std::vector<LiveVoxel> live_buffer;
  std::unordered_set<std::int64_t> changed_bricks;

  LiveVoxel to_live(const mapping::FusedVoxel& v) const {
    LiveVoxel o;
    o.key = (static_cast<std::int64_t>(v.key.x()) & 0x1FFFFF) |
            ((static_cast<std::int64_t>(v.key.y()) & 0x1FFFFF) << 21) |
            ((static_cast<std::int64_t>(v.key.z()) & 0x1FFFFF) << 42);
    o.p_part = v.point;
    o.direction = v.direction;
    float az = std::atan2(v.direction.y(), v.direction.x()) * 57.29577951f;
    if (az < 0) az += 180.0f;
    if (az >= 180.0f) az -= 180.0f;
    o.azimuth_deg = az;
    o.inclination_deg = v.inclination_rad * 57.29577951f;
    o.confidence = v.confidence;
    o.count = v.count;
    return o;
  }

  void note_changed(const SetResult& r) {
    const double s = map.config().voxel_size_m;
    for (std::size_t p = 0; p < r.fibres.valid.size(); ++p) {
      if (!r.fibres.valid[p]) continue;
      const Eigen::Vector3f& x = r.set.point[p];
      const Eigen::Vector3i b(static_cast<int>(std::floor(x.x() / s)) >> mapping::kBrickLog2,
                              static_cast<int>(std::floor(x.y() / s)) >> mapping::kBrickLog2,
                              static_cast<int>(std::floor(x.z() / s)) >> mapping::kBrickLog2);
      changed_bricks.insert(mapping::brick_key(b));
    }
  }

  void publish_changes() {
    live_buffer.clear();
    mapping::FusedVoxel v;
    for (std::int64_t key : changed_bricks) {
      const Eigen::Vector3i b = mapping::brick_coords(key);
      for (int z = 0; z < mapping::kBrickDim; ++z)
        for (int y = 0; y < mapping::kBrickDim; ++y)
          for (int x = 0; x < mapping::kBrickDim; ++x) {
            const Eigen::Vector3i k = b * mapping::kBrickDim + Eigen::Vector3i(x, y, z);
            if (map.find(k, v) && v.fibre) live_buffer.push_back(to_live(v));
          }
    }
    changed_bricks.clear();
    if (live_buffer.empty()) return;
    if (publisher.publish_map_update(setup.scan_id, ++update_seq, live_buffer)) {
      live_updates.add();
    } else {
      publish_failures.add();
    }
  }

  void publish_snapshot() {
    live_buffer.clear();
    // The live map carries fibre voxels ("no fibre" ones count in the status' coverage only).
    map.for_each_voxel([&](const mapping::FusedVoxel& v) {
      if (v.fibre) live_buffer.push_back(to_live(v));
    });
    if (publisher.publish_map_snapshot(setup.scan_id, update_seq,
                                       static_cast<float>(map.config().voxel_size_m),
                                       live_buffer)) {
      snapshots.add();
    } else {
      publish_failures.add();
    }
  }
  std::uint64_t update_seq = 0;

  void hand_to_store() {
    if (!store || setup.store_scan_id == 0) {
      map.clear_dirty();
      return;
    }
    auto blobs = map.encode_dirty_bricks(true);
    std::lock_guard lock(store_mutex);
    for (auto& b : blobs) store_pending[b.key] = std::move(b.bytes);
    store_flush_requested = true;
    store_cv.notify_one();
  }

  void record_latency(double ms) {
    std::lock_guard lock(latency_mutex);
    if (latency_ms.size() < 1024) {
      latency_ms.push_back(ms);
    } else {
      latency_ms[latency_next] = ms;
      latency_next = (latency_next + 1) % latency_ms.size();
    }
  }

  void update_coverage() {
    mapping::CoverageConfig cc;
    cc.sample_spacing_m = 4 * map.config().voxel_size_m;  // ~1/16 of the exact cost
    coverage_fraction.store(mapping::compute_coverage(*setup.mesh, map, cc).fraction,
                            std::memory_order_relaxed);
  }

  void fusion_loop(int hb) {
    auto last_live = Clock::now(), last_snapshot = Clock::now(), last_checkpoint = Clock::now();
    auto last_coverage = Clock::now();
    changed_bricks.reserve(1 << 14);
    while (true) {
      heartbeats.beat(hb);
      bool any = false;
      for (auto& w : workers) {
        SetResult* r = nullptr;
        while (w->out->try_dequeue(r)) {
          any = true;
          map.insert_set(r->set, r->fibres, r->exposure_host_ns);
          sets_fused.add();
          measurements_fused.add(r->fibres.accepted);
          note_changed(*r);
          const double ms = static_cast<double>(to_ns(Clock::now()) - r->exposure_host_ns) * 1e-6;
          record_latency(ms);
          w->free->try_enqueue(r);
        }
      }
      voxel_count.store(map.num_voxels(), std::memory_order_relaxed);
      const auto now = Clock::now();
      if (now - last_live >= config.live_update_period) {
        publish_changes();
        last_live = now;
        if (publisher.map_reader_joined()) {  // a late subscriber: the whole map now
          publish_snapshot();
          last_snapshot = now;
        }
      }
      if (now - last_snapshot >= config.snapshot_period) {
        // The snapshot tagged seq S is the map exactly as of update S: what was fused since the
        // last update goes out first as update S (a subscriber applies updates > S on top).
        publish_changes();
        last_live = now;
        publish_snapshot();
        last_snapshot = now;
      }
      if (now - last_checkpoint >= config.checkpoint_period) {
        hand_to_store();
        last_checkpoint = now;
      }
      // The coverage pass holds the fusion thread (a whole-mesh sampling): only when no result
      // is waiting, so it does not exhaust the workers' result buffers (fusion_backlog).
      bool waiting = false;
      for (auto& w : workers) waiting = waiting || w->out->peek() != nullptr;
      if (!waiting && now - last_coverage >= std::chrono::seconds(1)) {
        update_coverage();
        last_coverage = Clock::now();
      }
      if (!any) {
        if (workers_running.load() == 0) {
          // Workers are done: anything left in their queues was taken above.
          bool empty = true;
          for (auto& w : workers) empty = empty && w->out->peek() == nullptr;
          if (empty) break;
        }
        std::this_thread::sleep_for(std::chrono::microseconds(300));
      }
    }
    publish_changes();
    hand_to_store();
    update_coverage();
    heartbeats.retire(hb);
  }

  void store_loop(int hb) {
    std::unique_lock lock(store_mutex);
    while (true) {
      heartbeats.beat(hb);
      store_cv.wait_for(lock, std::chrono::milliseconds(200),
                        [&] { return store_stop || store_flush_requested; });
      if (store_flush_requested && !store_pending.empty()) {
        auto batch = std::move(store_pending);
        store_pending.clear();
        store_flush_requested = false;
        lock.unlock();
        std::vector<store::BrickView> views;
        views.reserve(batch.size());
        for (const auto& [k, bytes] : batch) views.push_back({k, bytes});
        bool ok = true;
        try {
          store->checkpoint(setup.store_scan_id, views);
        } catch (const std::exception&) {
          ok = false;
        }
        lock.lock();
        if (ok) {
          checkpoints.add();
          bricks_checkpointed.add(batch.size());
        } else {
          checkpoint_failures.add();
          // Retry with newer versions of the same bricks taking precedence.
          for (auto& [k, bytes] : batch) store_pending.try_emplace(k, std::move(bytes));
          store_flush_requested = true;
        }
      } else {
        store_flush_requested = false;
      }
      ++store_flushes_done;
      if (store_stop && (store_pending.empty() || !store_flush_requested)) break;
    }
    heartbeats.retire(hb);
  }
};

Pipeline::Pipeline(const PipelineConfig& config, const SynchronizerConfig& sync,
                   drivers::Camera& camera, drivers::PoseSource& poses, Publisher& publisher,
                   store::ScanStore* store, Heartbeats& heartbeats)
    : impl_(std::make_unique<Impl>(config, sync, camera, poses, publisher, store, heartbeats)) {}

Pipeline::~Pipeline() {
  if (scanning()) end_scan();
  stop();
}

void Pipeline::start() {
  Impl& m = *impl_;
  if (m.running.load()) return;
  m.open_pair_log();
  m.running = true;
  const int a = m.heartbeats.add("acquisition");
  const int p = m.heartbeats.add("pose rx");
  const int s = m.heartbeats.add("sync");
  m.acquisition_thread = std::thread([&m, a] { m.acquisition_loop(a); });
  m.pose_thread = std::thread([&m, p] { m.pose_loop(p); });
  m.sync_thread = std::thread([&m, s] { m.sync_loop(s); });
}

void Pipeline::stop() {
  Impl& m = *impl_;
  if (!m.running.exchange(false)) return;
  m.acquisition_thread.join();
  m.pose_thread.join();
  m.sync_thread.join();
  if (m.camera_started.exchange(false)) m.camera.stop();
  if (m.pair_log) {
    std::fclose(m.pair_log);
    m.pair_log = nullptr;
  }
}

bool Pipeline::scanning() const { return impl_->scan_active.load(); }

void Pipeline::begin_scan(ScanSetup setup, mapping::FusionMap initial) {
  Impl& m = *impl_;
  if (m.scan_active.load()) throw std::logic_error("a scan is already running");
  if (!setup.mesh) throw std::invalid_argument("scan setup has no mesh");
  std::vector<std::unique_ptr<Worker>> workers;
  for (int i = 0; i < m.config.workers; ++i) {
    auto w = std::make_unique<Worker>();
    w->index = i;
    w->registration = std::make_unique<mapping::Registration>(*setup.mesh, geometry::PinholeCamera(setup.camera),
                                                              setup.registration);
    w->refiner = std::make_unique<mapping::RegistrationRefiner>();
    w->in = std::make_unique<ReaderWriterQueue<PosedFrameMsg>>(
        static_cast<std::size_t>(m.config.worker_queue));
    const auto n = static_cast<std::size_t>(m.config.results_per_worker);
    w->out = std::make_unique<ReaderWriterQueue<SetResult*>>(n);
    w->free = std::make_unique<ReaderWriterQueue<SetResult*>>(n);
    for (std::size_t k = 0; k < n; ++k) {
      w->results.push_back(std::make_unique<SetResult>());
      w->free->try_enqueue(w->results.back().get());
    }
    workers.push_back(std::move(w));
  }
  m.set_size = setup.registration.set_size;
  if (!m.config.led_order.empty() && static_cast<int>(m.config.led_order.size()) != m.set_size)
    throw std::invalid_argument("the LED order has " + std::to_string(m.config.led_order.size()) +
                                " entries but a set has " + std::to_string(m.set_size) + " frames");
  m.map = std::move(initial);
  m.setup = std::move(setup);
  m.workers = std::move(workers);
  m.update_seq = 0;
  m.store_pending.clear();
  m.store_stop = false;
  m.store_flush_requested = false;
  m.scan_draining = false;
  m.workers_running = static_cast<int>(m.workers.size());
  m.publish_snapshot();  // subscribers learn the new scan (and a resumed map) at once
  for (auto& w : m.workers) {
    w->heartbeat = m.heartbeats.add("worker " + std::to_string(w->index));
    Worker* raw = w.get();
    w->thread = std::thread([&m, raw] { m.worker_loop(*raw); });
  }
  const int f = m.heartbeats.add("fusion");
  const int s = m.heartbeats.add("store");
  m.fusion_thread = std::thread([&m, f] { m.fusion_loop(f); });
  m.store_thread = std::thread([&m, s] { m.store_loop(s); });
  std::lock_guard lock(m.scan_mutex);
  m.scan_active.store(true, std::memory_order_release);
}

mapping::FusionMap Pipeline::end_scan() {
  Impl& m = *impl_;
  if (!m.scan_active.load()) return mapping::FusionMap(m.map.config());
  {
    std::lock_guard lock(m.scan_mutex);
    m.scan_draining = true;  // sync stops dispatching; workers finish their queues
  }
  for (auto& w : m.workers) w->thread.join();
  m.fusion_thread.join();
  {
    std::lock_guard lock(m.store_mutex);
    m.store_stop = true;
    m.store_flush_requested = !m.store_pending.empty();
    m.store_cv.notify_one();
  }
  m.store_thread.join();
  m.publish_snapshot();
  {
    std::lock_guard lock(m.scan_mutex);
    m.scan_active.store(false, std::memory_order_release);
    m.scan_draining = false;
  }
  m.workers.clear();
  mapping::FusionMap out = std::move(m.map);
  m.map = mapping::FusionMap(out.config());
  m.voxel_count = 0;
  m.coverage_fraction = 0;
  return out;
}

PipelineCounters Pipeline::counters() const {
  const Impl& m = *impl_;
  PipelineCounters c;
  c.frames_in = m.frames_in.get();
  c.poses_in = m.poses_in.get();
  c.frames_paired = m.frames_paired.get();
  c.frames_idle = m.frames_idle.get();
  c.sets_registered = m.sets_registered.get();
  c.sets_refined = m.sets_refined.get();
  c.sets_fused = m.sets_fused.get();
  c.measurements_fused = m.measurements_fused.get();
  c.frame_queue_full = m.frame_queue_full.get();
  c.pose_queue_full = m.pose_queue_full.get();
  c.frame_bad_size = m.frame_bad_size.get();
  const SynchronizerStats s = sync_stats();
  c.sync_pose_gap = s.dropped_pose_gap;
  c.sync_too_old = s.dropped_too_old;
  c.sync_timeout = s.dropped_timeout;
  c.sync_clock_not_ready = s.dropped_clock_not_ready;
  c.sync_queue_full = s.dropped_queue_full;
  c.frame_ring_full = m.frame_ring_full.get();
  c.worker_queue_full = m.worker_queue_full.get();
  c.window_gap = m.window_gap.get();
  c.stale_frame = m.stale_frame.get();
  c.set_rejected = m.set_rejected.get();
  c.result_pool_empty = m.result_pool_empty.get();
  c.checkpoints = m.checkpoints.get();
  c.checkpoint_failures = m.checkpoint_failures.get();
  c.bricks_checkpointed = m.bricks_checkpointed.get();
  c.live_updates = m.live_updates.get();
  c.snapshots = m.snapshots.get();
  c.publish_failures = m.publish_failures.get();
  c.camera_open_failures = m.camera_open_failures.get();
  std::vector<double> lat;
  {
    std::lock_guard lock(m.latency_mutex);
    lat = m.latency_ms;
  }
  if (!lat.empty()) {
    std::sort(lat.begin(), lat.end());
    c.latency_p50_ms = lat[lat.size() / 2];
    c.latency_p99_ms = lat[std::min(lat.size() - 1, lat.size() * 99 / 100)];
  }
  return c;
}

SynchronizerStats Pipeline::sync_stats() const {
  std::lock_guard lock(impl_->sync_stats_mutex);
  return impl_->sync_stats_copy;
}
drivers::CameraStats Pipeline::camera_stats() const { return impl_->camera.stats(); }
drivers::PoseSourceStats Pipeline::pose_stats() const {
  std::lock_guard lock(impl_->pose_stats_mutex);
  return impl_->pose_stats_copy;
}
std::optional<drivers::PoseSample> Pipeline::latest_pose() const {
  std::lock_guard lock(impl_->pose_stats_mutex);
  return impl_->last_pose;
}
std::size_t Pipeline::voxels() const { return impl_->voxel_count.load(); }
double Pipeline::coverage() const { return impl_->coverage_fraction.load(); }

bool Pipeline::camera_open() const { return impl_->camera_started.load(); }

std::string Pipeline::camera_error() const {
  std::lock_guard lock(impl_->camera_error_mutex);
  return impl_->camera_error;
}

}  // namespace cfrp::daemon
