// The simulated hand-eye cell's camera (sim/pattern_cell.h) as a real GigE Vision device:
// Aravis's fake GV camera (arv_gv_fake_camera_new_full) on an IPv4 address (127.0.0.1 by
// default, GVCP port 3956 — one fake per address), so that the automatic calibration reaches it
// through the product's camera driver (drivers/aravis_camera.h) like a camera in a real cell.
//
// Every frame is rendered when the fake fills it: the pattern at the robot's true flange pose
// at that moment (`true_pose`, e.g. sim::RobotMotionServer::pose), through PatternCell::image
// (supersampled, blurred, noisy). With the client in software-trigger mode a frame is filled
// only after a trigger, so a stop-and-go station always sees the pose the robot arrived at.
// The render is 8-bit; Mono8 is served as is, Mono16 as DN × 257. A request for another size or
// pixel format than the cell camera's is served black and counted (format_errors).
//
// Threading: start/stop from one control thread; counters from any thread. The fill callback
// runs in the fake camera's thread and is the only user of the PatternCell while running.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>

#include "geometry/pose.h"
#include "sim/pattern_cell.h"

namespace cfrp::sim {

struct PatternGvCameraConfig {
  std::string address = "127.0.0.1";
  std::string serial = "CFRP-CALIB-0";  // the client may open "Aravis-<serial>" or the address
};

class PatternGvCamera {
 public:
  // Borrows `cell` (it must outlive this object); `true_pose` is called in the fake's thread.
  PatternGvCamera(const PatternGvCameraConfig& config, PatternCell& cell,
                  std::function<geometry::Pose3()> true_pose);
  ~PatternGvCamera();
  PatternGvCamera(const PatternGvCamera&) = delete;
  PatternGvCamera& operator=(const PatternGvCamera&) = delete;

  // Creates the fake GV camera; throws std::runtime_error if it cannot bind (address in use).
  void start();
  void stop();
  bool running() const { return fake_ != nullptr; }
  // The device id a client opens (the address).
  const std::string& address() const { return config_.address; }

  std::uint64_t frames_served() const { return served_.load(); }
  std::uint64_t format_errors() const { return format_errors_.load(); }

 private:
  struct Fake;
  friend struct PatternGvFill;
  void fill_buffer(void* arv_buffer, std::uint32_t pixel_format);

  PatternGvCameraConfig config_;
  PatternCell& cell_;
  std::function<geometry::Pose3()> true_pose_;
  std::unique_ptr<Fake> fake_;
  std::mutex fill_mutex_;
  std::atomic<std::uint64_t> served_{0}, format_errors_{0};
};

}  // namespace cfrp::sim
