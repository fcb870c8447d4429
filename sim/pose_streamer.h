// PoseStreamer: the simulated robot controller's pose stream. Sends the reported flange poses of
// a trajectory over UDP in one protocol (binary, KUKA RSI, ABB EGM; docs/protocols.md) at the
// robot rate, in real time or faster, with injected faults, and keeps the ground truth of what it
// sent.
//
// Clocks: the simulated world's true time t starts at 0 at start() and runs at `speed` × the
// host clock (host = start + t / speed). The controller clock is
//   controller(t) = controller_offset_s + t · (1 + controller_drift_ppm·1e-6),
// and the controller samples and sends on its own ticks (multiples of 1/rate_hz in controller
// time). Each datagram leaves at t_sample + latency + U(0, jitter) (true time); loss drops it,
// duplication sends a second copy 0.1 ms later, reordering holds it back by 1.5 cycles.
// Reported pose = T_base_part · T_part_camera(t) · T_flange_camera⁻¹, perturbed by pose noise.
// For RSI the streamer reads the <Sen> echoes and counts those that miss the cycle (arrive more
// than one cycle after their message was sent) or never arrive.
//
// Thread-safe: start()/stop() from the owner; stats(), sent() and the clock helpers from any
// thread. Throws std::runtime_error when the socket cannot be set up, std::invalid_argument for
// an invalid config (every violation listed).
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "drivers/protocols/pose_protocols.h"
#include "geometry/pose.h"
#include "geometry/time.h"
#include "sim/recording.h"
#include "sim/scan_path.h"

namespace cfrp::sim {

struct PoseStreamerConfig {
  drivers::PoseProtocol protocol = drivers::PoseProtocol::kBinary;
  std::string source_address = "127.0.0.1";  // the "controller" binds here
  int source_port = 0;                       // 0: ephemeral
  std::string target_address = "127.0.0.1";
  int target_port = 0;                 // required
  double speed = 1.0;                  // true seconds per host second
  double duration_s = 0;               // 0: the trajectory's duration
  bool loop_path = false;              // run until stopped, the path repeated (soak runs)
  // With loop_path: > 0 shuttles over the path's first loop_segment_s seconds, forward then
  // back (period 2 × loop_segment_s; the motion stays continuous, the part of the surface seen
  // stays the same: a soak's map saturates); 0 repeats the whole path forward.
  double loop_segment_s = 0;
  double latency_s = 0, jitter_s = 0;  // one-sided: delay in [latency, latency + jitter]
  double loss = 0, duplication = 0, reordering = 0;  // probabilities per datagram
  double controller_offset_s = 1000.0;
  double controller_drift_ppm = 0;
  double pose_noise_m = 0, pose_noise_deg = 0;  // reported vs true (CellConfig has the recorder's)
  std::string rsi_sen_type = "CFRP";
  std::uint64_t seed = 1;

  std::vector<std::string> validate() const;
};

// The path time of true time `true_s` when the path is looped (PoseStreamerConfig::loop_path):
// segment_s > 0: forward over [0, segment_s] and back, repeated; otherwise t mod path_s.
double looped_path_time(double true_s, double path_s, double segment_s);

struct PoseStreamerStats {
  std::uint64_t generated = 0;  // controller cycles sampled
  std::uint64_t datagrams = 0;  // sent (duplicates included)
  std::uint64_t lost = 0, duplicated = 0, reordered = 0;
  std::uint64_t send_errors = 0;
  std::uint64_t max_send_lateness_us = 0;  // worst delay of a send behind its schedule
  std::uint64_t rsi_replies = 0, rsi_late_replies = 0, rsi_bad_replies = 0;
  std::uint64_t rsi_missing_replies = 0;  // messages sent whose echo never came (final at stop)
};

// Ground truth of one controller cycle.
struct SentPose {
  std::uint64_t seq = 0;  // binary seq / EGM seqno / RSI IPOC
  geometry::ControllerTime controller_time{};
  double true_time_s = 0;
  geometry::Pose3 T_base_flange_true = geometry::Pose3::Identity();
  geometry::Pose3 T_base_flange_reported = geometry::Pose3::Identity();
  bool lost = false;
};

class PoseStreamer {
 public:
  // `trajectory` (T_part_camera(t)) is copied; `cell` gives T_base_part, T_flange_camera and the
  // robot rate.
  PoseStreamer(const Trajectory& trajectory, const CellConfig& cell,
               const PoseStreamerConfig& config);
  ~PoseStreamer();  // stops
  PoseStreamer(const PoseStreamer&) = delete;
  PoseStreamer& operator=(const PoseStreamer&) = delete;

  void start() { start(geometry::HostClock::now()); }  // true time 0 = now
  // True time 0 = `true_zero` (e.g. the camera's sim epoch, so both share one timeline however
  // late this thread runs; cycles already due are streamed at once).
  void start(geometry::HostTime true_zero);
  void stop();
  bool finished() const { return finished_.load(); }  // the duration has been streamed
  int local_port() const;

  // Clock relations (valid after start()).
  geometry::HostTime start_host_time() const { return start_; }
  geometry::HostTime host_time_of(double true_s) const;
  double true_time_of(geometry::HostTime host) const;
  geometry::ControllerTime controller_time_of(double true_s) const;
  geometry::Pose3 true_T_base_flange(double true_s) const;
  double duration_s() const { return duration_s_; }

  PoseStreamerStats stats() const;
  std::vector<SentPose> sent() const;

 private:
  void run();
  struct Impl;
  std::unique_ptr<Impl> impl_;
  Trajectory trajectory_;
  CellConfig cell_;
  PoseStreamerConfig config_;
  double duration_s_ = 0;
  geometry::HostTime start_{};
  std::atomic<bool> stop_{false}, finished_{false};
  std::thread thread_;
  mutable std::mutex mutex_;
  PoseStreamerStats stats_;
  std::vector<SentPose> sent_;
};

}  // namespace cfrp::sim
