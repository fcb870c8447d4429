// Robot motion boundary (used by the calibration procedure): move the flange to a pose in the
// base frame, wait until the robot has settled, and learn the pose it actually reached.
//
// RobotMotionClient speaks the cell's robot motion protocol over TCP: one request per line, ASCII,
// metres and unit quaternions (w, x, y, z), documented in docs/protocols.md "Robot motion":
//   → MOVE <id> x y z qw qx qy qz        ← ACK <id>, then ARRIVED <id> x y z qw qx qy qz <s>
//                                          or ERROR <id> <reason>
//   → POSE <id>                          ← POSE <id> x y z qw qx qy qz
// Calls never throw on transport problems; they return an error and count it, and the next call
// reconnects. Each waits at most its timeout. Thread-compatible (one control thread).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "geometry/pose.h"
#include "geometry/time.h"

namespace cfrp::drivers {

struct MoveResult {
  bool arrived = false;
  geometry::Pose3 T_base_flange = geometry::Pose3::Identity();  // reached (controller's report)
  double motion_s = 0;  // the controller's travel + settle time
  std::string error;    // why not arrived
};

struct RobotMotionStats {
  std::uint64_t moves = 0, arrivals = 0, errors = 0, timeouts = 0, reconnects = 0;
};

class RobotMotion {
 public:
  virtual ~RobotMotion() = default;
  virtual MoveResult move_to(const geometry::Pose3& T_base_flange, geometry::Duration timeout) = 0;
  virtual std::optional<geometry::Pose3> current_pose(geometry::Duration timeout) = 0;
  virtual RobotMotionStats stats() const = 0;
};

// In-memory robot: arrives exactly at every target (or fails while set_failing).
class FakeRobotMotion final : public RobotMotion {
 public:
  MoveResult move_to(const geometry::Pose3& T_base_flange, geometry::Duration timeout) override;
  std::optional<geometry::Pose3> current_pose(geometry::Duration timeout) override;
  RobotMotionStats stats() const override { return stats_; }
  void set_failing(bool f) { failing_ = f; }
  const std::vector<geometry::Pose3>& targets() const { return targets_; }

 private:
  geometry::Pose3 pose_ = geometry::Pose3::Identity();
  std::vector<geometry::Pose3> targets_;
  RobotMotionStats stats_;
  bool failing_ = false;
};

class RobotMotionClient final : public RobotMotion {
 public:
  RobotMotionClient(std::string host, int port);  // connects lazily
  ~RobotMotionClient() override;
  RobotMotionClient(const RobotMotionClient&) = delete;
  RobotMotionClient& operator=(const RobotMotionClient&) = delete;

  MoveResult move_to(const geometry::Pose3& T_base_flange, geometry::Duration timeout) override;
  std::optional<geometry::Pose3> current_pose(geometry::Duration timeout) override;
  RobotMotionStats stats() const override { return stats_; }

 private:
  bool ensure_connected(geometry::Duration timeout);
  bool send_line(const std::string& line);
  // Next line from the server before the deadline; nullopt on timeout or a broken connection.
  std::optional<std::string> read_line(geometry::HostTime deadline, bool& timed_out);
  void drop_connection();

  std::string host_;
  int port_;
  int fd_ = -1;
  bool ever_failed_ = false;
  std::string buffer_;
  std::uint64_t next_id_ = 1;
  RobotMotionStats stats_;
};

// Wire helpers shared with the simulated robot (sim/robot_motion_server.h).
std::string format_pose(const geometry::Pose3& T);  // "x y z qw qx qy qz"
std::optional<geometry::Pose3> parse_pose(const std::vector<std::string>& fields,
                                          std::size_t first);
std::vector<std::string> split_fields(const std::string& line);

}  // namespace cfrp::drivers
