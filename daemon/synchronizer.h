// Synchronizer: pairs each camera frame with the robot pose at the frame's exposure midpoint.
//
//   exposure midpoint (camera clock) --camera ClockModel--> host time
//                                    --pose ClockModel⁻¹--> controller time t
//   pose(t) = interpolate(p₀, p₁) between the bracketing poses p₀ ≤ t ≤ p₁ (lerp + slerp)
//
// Both clock models (daemon/clock_model.h) are estimated online from the streams themselves:
// poses give (controller time, host receive time), frames (device time of exposure end, host
// receive time). A frame is
//   * paired when bracketing poses exist and are at most max_pose_gap apart;
//   * dropped (pose_gap) when the bracket is wider: never paired with a stale pose;
//   * dropped (too_old) when t is older than every pose still in the ring;
//   * kept waiting while t is newer than the newest pose, until a later pose arrives or max_wait
//     has passed since the frame was received (then dropped, timeout);
//   * dropped (clock_not_ready) while either clock model has too few samples;
//   * dropped (queue_full) when max_pending frames are already waiting (discard-new).
// Poses live in a ring per source (fixed capacity, sorted by controller time; late poses are
// inserted in place, exact duplicates dropped, the oldest overwritten when full). One
// Synchronizer serves one camera and one pose source; more sources = more instances.
//
// No allocation after construction (collect() appends to the caller's vector: reserve it).
// Thread-compatible: the daemon's sync stage owns it and calls it from one thread.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "daemon/clock_model.h"
#include "drivers/pose_source.h"
#include "geometry/pose.h"
#include "geometry/time.h"

namespace cfrp::daemon {

struct SynchronizerConfig {
  int pose_capacity = 1024;  // poses kept (4 s at 250 Hz)
  int max_pending = 64;      // frames waiting for their next pose
  geometry::Duration max_pose_gap = std::chrono::milliseconds(20);  // widest bracket paired
  geometry::Duration max_wait = std::chrono::milliseconds(50);      // wait for a later pose
  ClockModelConfig pose_clock;                                      // controller → host
  ClockModelConfig camera_clock;                                    // camera device → host

  std::vector<std::string> validate() const;  // every violation, empty when valid
};

// A frame as the camera driver reports it.
struct FrameStamp {
  std::uint64_t frame_id = 0;
  geometry::CameraTime exposure_start{};  // device clock
  geometry::Duration exposure{};
  geometry::HostTime host_receive_time{};  // host monotonic, when the frame arrived
};

enum class FrameOutcome { kPaired, kPoseGap, kTooOld, kTimeout, kClockNotReady };
const char* to_string(FrameOutcome o);

struct SyncedFrame {
  FrameStamp frame;
  FrameOutcome outcome = FrameOutcome::kClockNotReady;
  geometry::HostTime exposure_mid_host{};              // estimated (when clocks were ready)
  geometry::ControllerTime exposure_mid_controller{};  // estimated t
  geometry::Pose3 T_base_flange = geometry::Pose3::Identity();  // valid when paired
  geometry::Duration bracket{};  // spacing of the bracketing poses (paired, pose_gap)
};

struct SynchronizerStats {
  std::uint64_t frames = 0;  // add_frame calls
  std::uint64_t paired = 0;
  std::uint64_t dropped_pose_gap = 0;
  std::uint64_t dropped_too_old = 0;
  std::uint64_t dropped_timeout = 0;
  std::uint64_t dropped_clock_not_ready = 0;
  std::uint64_t dropped_queue_full = 0;
  std::uint64_t poses = 0;              // add_pose calls
  std::uint64_t poses_late = 0;         // inserted behind newer poses
  std::uint64_t poses_duplicate = 0;    // same controller time as one in the ring (dropped)
  std::uint64_t poses_overwritten = 0;  // oldest dropped because the ring was full
  std::uint64_t pending = 0;            // frames waiting now
  ClockModelStats pose_clock, camera_clock;
};

class Synchronizer {
 public:
  explicit Synchronizer(const SynchronizerConfig& config);  // throws std::invalid_argument

  void add_pose(const drivers::PoseSample& pose);
  // Queues a frame; false (and counted) when max_pending frames already wait.
  bool add_frame(const FrameStamp& frame);
  // Resolves waiting frames in arrival order and appends their outcomes to `out`. `now` is the
  // host time used for the max_wait timeout. Returns the number appended.
  std::size_t collect(geometry::HostTime now, std::vector<SyncedFrame>& out);

  SynchronizerStats stats() const;

 private:
  enum class Resolve { kDone, kWait };
  Resolve resolve(const FrameStamp& f, geometry::HostTime now, SyncedFrame& out);
  const drivers::PoseSample& pose_at(std::size_t i) const {
    return poses_[(pose_head_ + i) % poses_.size()];
  }
  drivers::PoseSample& pose_at(std::size_t i) { return poses_[(pose_head_ + i) % poses_.size()]; }

  SynchronizerConfig config_;
  ClockModel pose_clock_, camera_clock_;
  std::vector<drivers::PoseSample> poses_;  // ring sorted by controller time
  std::size_t pose_head_ = 0, pose_count_ = 0;
  std::vector<FrameStamp> pending_;  // ring, FIFO
  std::size_t pending_head_ = 0, pending_count_ = 0;
  SynchronizerStats stats_;
};

}  // namespace cfrp::daemon
