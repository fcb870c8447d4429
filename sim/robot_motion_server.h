// The simulated robot's motion server (protocol: drivers/robot_motion.h, docs/protocols.md).
//
// A MOVE takes travel + settle time, travel = max(distance / speed, angle / angular speed), then
// the robot reports ARRIVED at the target perturbed by its repeatability (Gaussian, per axis:
// noise_m on the translation, noise_deg on a rotation vector applied in the base frame; fixed
// seed). time_scale multiplies every wait (1 = real time, 0 = instant). Targets farther than
// reach_m from the base origin are refused with ERROR. One client at a time; a new connection
// replaces the old one.
//
// Threading: one server thread; start/stop from one control thread; pose() from any thread.
#pragma once

#include <atomic>
#include <cstdint>
#include <mutex>
#include <thread>

#include "geometry/pose.h"

namespace cfrp::sim {

struct RobotMotionServerConfig {
  int port = 0;  // 0: the kernel picks (read it back with port())
  double speed_mps = 0.25;
  double angular_speed_deg_s = 45;
  double settle_s = 0.2;
  double noise_m = 0.05e-3;
  double noise_deg = 0.01;
  double reach_m = 2.0;
  double time_scale = 1.0;
  std::uint64_t seed = 1;
  geometry::Pose3 T_base_flange_initial = geometry::Pose3::Identity();
};

class RobotMotionServer {
 public:
  explicit RobotMotionServer(const RobotMotionServerConfig& config);
  ~RobotMotionServer();
  RobotMotionServer(const RobotMotionServer&) = delete;
  RobotMotionServer& operator=(const RobotMotionServer&) = delete;

  void start();  // throws std::runtime_error if it cannot listen
  void stop();
  int port() const { return port_; }
  geometry::Pose3 pose() const;  // the true flange pose
  std::uint64_t moves() const { return moves_.load(); }

 private:
  void run(int listen_fd);
  RobotMotionServerConfig config_;
  int port_;
  mutable std::mutex mutex_;
  geometry::Pose3 pose_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<std::uint64_t> moves_{0};
};

}  // namespace cfrp::sim
