// The fibre-mapping pipeline of the daemon (DESIGN.md §1), as stage threads joined by bounded
// single-producer/single-consumer lock-free queues:
//
//   acquisition ─frames─▶ ┐
//                         ├─▶ sync ─posed frames─▶ worker 0 ─sets─▶ ┐
//   pose rx ─────poses──▶ ┘        (every frame to  worker 1 ─sets─▶ ├─▶ fusion ─bricks─▶ store
//                                   every worker)                    ┘      └─▶ live map (Publisher)
//
// * acquisition and pose rx never block: a full queue drops the newest item (counted).
// * sync pairs frames with poses (daemon/synchronizer.h), copies the pixels into a fixed ring of
//   frame slots (the camera's pooled buffer goes back at once) and hands every posed frame to
//   every worker. Worker w registers the sets closed by frames with sequence k ≡ w (mod workers),
//   so the heavy stages use all workers while each worker keeps its own sliding window.
// * a worker registers a set only when its window holds N consecutive frames (no gap from a
//   dropped or unpaired frame), so a frame is never mixed with the wrong pose or LED; otherwise
//   the set is dropped and counted (window_gap).
// * when the machine cannot keep up, whole sets are dropped (worker queue full, no free result
//   buffer): acquisition is never stalled. A worker that has fallen behind skips the frames older
//   than max_frame_age (stale_frame) instead of working through a queue of old ones, so the
//   latency stays bounded and every set it registers is made of fresh, consecutive frames.
// * fusion inserts sets into the FusionMap (one owner), publishes changed voxels at
//   live_update_period and the whole map at snapshot_period, and hands changed bricks to the
//   store stage every checkpoint_period (the store commits them in one transaction; a failed
//   commit is retried with the newer bricks merged in).
//
// Scans: begin_scan() starts the per-scan stages (workers, fusion, store) with a ScanSetup;
// end_scan() drains them, commits the last checkpoint and returns the fused map. Between scans,
// posed frames are consumed and counted as idle.
//
// Threading: Pipeline's public methods are called from one control thread; counters() from any.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "daemon/publisher.h"
#include "daemon/service_notify.h"
#include "daemon/synchronizer.h"
#include "drivers/camera.h"
#include "drivers/pose_source.h"
#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "mapping/angle_lut.h"
#include "mapping/fibre_mapping.h"
#include "mapping/fusion_map.h"
#include "mapping/registration.h"
#include "store/scan_store.h"

namespace cfrp::daemon {

struct PipelineConfig {
  int workers = 2;                 // registration + estimation threads
  int frame_queue = 64;            // acquisition → sync
  int pose_queue = 4096;           // pose rx → sync
  int frame_slots = 96;            // pixel ring shared by the workers
  int worker_queue = 16;           // sync → each worker (posed frames)
  int results_per_worker = 4;      // set buffers in flight per worker (worker → fusion)
  // Overload: a worker skips (counted stale_frame) a frame older than this when it takes it
  // (exposure → dequeue) while at least N newer frames wait behind it, so what it registers is
  // fresh and the latency stays bounded by about a queue of N frames plus one set's processing.
  // Below capacity nothing waits behind and nothing is skipped. 0: never.
  geometry::Duration max_frame_age = std::chrono::milliseconds(100);
  geometry::Duration live_update_period = std::chrono::milliseconds(250);
  geometry::Duration snapshot_period = std::chrono::seconds(5);
  // ≤ 1 s of measurements at risk (kill -9): the period plus a commit must stay under 1 s.
  geometry::Duration checkpoint_period = std::chrono::milliseconds(500);
  // LED that lit frame k (the illumination sequence, drivers::LedSequence): led_order[(k +
  // led_offset) mod N]; empty led_order: LED (k + led_offset) mod N.
  int led_offset = 0;
  std::vector<int> led_order;
  // How k is counted. kFrameId: the driver's frame count (the sequencer is armed when the camera
  // starts, and counts its exposures). kDeviceTime: k = round(device exposure start × frame
  // rate) — a strobe controller phase-locked to the camera's clock, as the simulated cell has.
  enum class LedIndex { kFrameId, kDeviceTime };
  LedIndex led_index = LedIndex::kFrameId;
  double frame_rate_hz = 125;  // for kDeviceTime
  geometry::Duration exposure = std::chrono::milliseconds(1);  // the camera's exposure time
  // Diagnostics (not in the config file; cfrp-inspectd --pair-log): one CSV line per frame the
  // synchronizer resolved — frame_id, device exposure start (ns), outcome, estimated exposure
  // midpoint (host ns) and, when paired, the interpolated T_base_flange (m, quaternion w x y z).
  // Written by the sync thread through a 1 MiB stdio buffer; "" = off.
  std::string pair_log;
  std::vector<std::string> validate() const;
};

// What a scan needs. The mesh is shared with whoever loaded it.
struct ScanSetup {
  std::string scan_id;                 // shown on DDS
  std::int64_t store_scan_id = 0;      // 0: no store
  std::shared_ptr<const geometry::TriangleMesh> mesh;
  geometry::Pose3 T_base_part = geometry::Pose3::Identity();
  geometry::Pose3 T_flange_camera = geometry::Pose3::Identity();
  geometry::CameraIntrinsics camera;  // with distortion
  mapping::RegistrationConfig registration;
  mapping::FibreEstimationConfig estimation;
  mapping::SurfaceFilterConfig filter;
  mapping::AngleLut lut;               // empty: none
  mapping::FusionMapConfig fusion;
};

// Every counter of the pipeline; monotonic since construction.
struct PipelineCounters {
  std::uint64_t frames_in = 0, poses_in = 0;
  std::uint64_t frames_paired = 0, frames_idle = 0;
  std::uint64_t sets_registered = 0, sets_fused = 0, measurements_fused = 0;
  // Sets whose registration the cone-model refinement moved (and estimated again).
  std::uint64_t sets_refined = 0;
  // dropped, by reason
  std::uint64_t frame_queue_full = 0, pose_queue_full = 0, frame_bad_size = 0;
  std::uint64_t sync_pose_gap = 0, sync_too_old = 0, sync_timeout = 0, sync_clock_not_ready = 0,
                sync_queue_full = 0;
  std::uint64_t frame_ring_full = 0, worker_queue_full = 0, window_gap = 0, stale_frame = 0;
  std::uint64_t set_rejected = 0, result_pool_empty = 0;
  std::uint64_t checkpoints = 0, checkpoint_failures = 0, bricks_checkpointed = 0;
  std::uint64_t live_updates = 0, snapshots = 0, publish_failures = 0;
  std::uint64_t camera_open_failures = 0;  // start() attempts that failed (retried with back-off)
  double latency_p50_ms = 0, latency_p99_ms = 0;  // exposure → fused (last second)

  std::vector<DropCounter> dropped() const;  // non-zero drop reasons, named
};

class Pipeline {
 public:
  // `store` may be null (no persistence). All references must outlive the Pipeline.
  Pipeline(const PipelineConfig& config, const SynchronizerConfig& sync, drivers::Camera& camera,
           drivers::PoseSource& poses, Publisher& publisher, store::ScanStore* store,
           Heartbeats& heartbeats);
  ~Pipeline();  // stops everything

  // Starts acquisition, pose reception and sync (idempotent). The camera is opened by the
  // acquisition thread, retried with back-off (up to 2 s) while it cannot be opened.
  void start();
  void stop();

  // Starts a scan; `initial` is the map to continue (resume), or empty. Throws
  // std::invalid_argument for an invalid setup (registration config, camera) and
  // std::logic_error when a scan is running.
  void begin_scan(ScanSetup setup, mapping::FusionMap initial);
  // Drains the per-scan stages, commits the last checkpoint, publishes the final snapshot and
  // returns the fused map. No-op (empty map) without a scan.
  mapping::FusionMap end_scan();
  bool scanning() const;

  PipelineCounters counters() const;
  SynchronizerStats sync_stats() const;
  drivers::CameraStats camera_stats() const;
  drivers::PoseSourceStats pose_stats() const;
  // The newest pose sample received (none yet: nullopt); its host_receive_time says how old.
  std::optional<drivers::PoseSample> latest_pose() const;
  // Occupied voxels of the running scan.
  std::size_t voxels() const;
  // Covered fraction of the running scan's mesh (mapping::compute_coverage sampled every 4
  // voxels), refreshed about once a second by the fusion stage; 0 without a scan.
  double coverage() const;
  bool camera_open() const;
  std::string camera_error() const;  // why the camera could not be opened ("" when open)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::daemon
