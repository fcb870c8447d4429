// The simulated cell's camera as a real GigE Vision device: Aravis's fake GV camera
// (arv_gv_fake_camera_new_full) on an IPv4 address (127.0.0.1 by default, GVCP port 3956 — one
// per address), serving pre-rendered frames from memory.
//
// The client configures it like any GigE camera (ROI, Mono16, frame rate). The fake's own thread
// emits a frame every frame period of the wall clock; for each one the server picks the frame of
// the pre-rendered scan whose exposure has ended most recently (a camera sends a frame only after
// its exposure, so the receive time is never before the exposure end),
//   k = floor((now − sim_epoch − exposure) / period),  image = frames[k mod N],
// and stamps it with the device clock at that exposure start,
//   device_ts = k · period + camera_offset  (ns; the fake's tick frequency is 1 GHz),
// so pixels and timestamp belong to the same true instant (images loop after N frames,
// timestamps do not). Every served frame is logged (ServedFrame) for evaluation.
//
// Faults: packet loss (the fake's gvsp-lost-ratio; it never answers resend requests) and
// stop()/start() (the device disappears and comes back with a fresh frame-id count).
//
// Threading: start/stop/set_packet_loss from one control thread; served() and counters from any
// thread. The fill callback runs in the fake camera's thread.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "geometry/time.h"

namespace cfrp::sim {

struct GvCameraServerConfig {
  std::string address = "127.0.0.1";
  std::string serial = "CFRP-SIM-0";  // the client may open "Aravis-<serial>" or the address
  int width = 800, height = 400;      // size of every pre-rendered frame (Mono16)
  double frame_rate_hz = 125;         // period used for k and device_ts (the client sets the
                                      // device's own rate; configure both alike)
  double packet_loss = 0;             // fraction of GVSP packets dropped, [0, 1)
  double exposure_s = 0.001;          // exposure time (k above)
  geometry::Duration camera_offset{0};  // device clock − sim clock
  geometry::HostTime sim_epoch{};     // sim time 0; default (epoch 0): the first start()
  int thread_priority = 0;            // SCHED_FIFO priority of the fake's thread; 0 = normal
  // true: image k = the number of frames served since start() (mod N) instead of the wall
  // clock's k, so a late fake thread repeats no image and skips none (thermography sequences on
  // a loaded machine); device_ts still k · period.
  bool sequential = false;
};

struct ServedFrame;
// Called in the fake camera's thread for every frame served (must be quick and thread-safe).
using ServedCallback = std::function<void(const ServedFrame&)>;

struct ServedFrame {  // one exposure as served
  std::uint16_t device_frame_id = 0;
  std::int64_t index = 0;         // k: exposure number on the sim clock
  std::size_t image = 0;          // k mod N
  geometry::SimTime exposure{};   // true exposure start
  geometry::CameraTime device_ts{};
  bool format_ok = true;          // false: the client asked for a size/format we do not hold
};

class GvCameraServer {
 public:
  // frames: row-major uint16 images of width × height each (moved in, served from memory).
  GvCameraServer(const GvCameraServerConfig& config, std::vector<std::vector<std::uint16_t>> frames,
                 ServedCallback on_served = {});
  ~GvCameraServer();
  GvCameraServer(const GvCameraServer&) = delete;
  GvCameraServer& operator=(const GvCameraServer&) = delete;

  // Creates the fake GV camera; throws std::runtime_error if it cannot bind (address in use).
  void start();
  void stop();  // the device vanishes: the client sees no answers and no frames
  bool running() const;
  void set_packet_loss(double ratio);
  void reset_sim_epoch(geometry::HostTime epoch);  // before start(): align with other devices

  // The most recent served frame with this device id since the last start(), if still logged.
  std::optional<ServedFrame> served(std::uint16_t device_frame_id) const;
  std::uint64_t frames_served() const { return served_count_.load(); }
  geometry::HostTime sim_epoch() const { return config_.sim_epoch; }
  const std::vector<std::uint16_t>& image(std::size_t i) const { return frames_[i]; }
  std::size_t image_count() const { return frames_.size(); }

 private:
  struct Fake;
  friend struct GvCameraFill;
  void fill_buffer(void* arv_buffer, std::uint32_t pixel_format);

  GvCameraServerConfig config_;
  ServedCallback on_served_;
  std::vector<std::vector<std::uint16_t>> frames_;
  std::unique_ptr<Fake> fake_;
  mutable std::mutex log_mutex_;
  std::vector<ServedFrame> log_;  // indexed by device_frame_id (65536 slots)
  std::vector<bool> logged_;
  std::atomic<std::uint64_t> served_count_{0};
  std::int64_t sequential_k_ = 0;  // GvCameraServerConfig::sequential (fill thread; 0 at start)
};

}  // namespace cfrp::sim
