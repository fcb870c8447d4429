// Robot motion client against the simulated robot's motion server over loopback.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>

#include "drivers/robot_motion.h"
#include "sim/robot_motion_server.h"

namespace cfrp {
namespace {

using namespace std::chrono_literals;

geometry::Pose3 target(int i) {
  const double a = 0.3 * i;
  geometry::Pose3 T = geometry::Pose3::Identity();
  T.linear() = (Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(0.1 * std::sin(a), Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.8 + 0.1 * std::cos(a), 0.1 * std::sin(a), 0.5 + 0.001 * (i % 50));
  return T;
}

TEST(RobotMotionWire, PoseRoundTripAndRejects) {
  const auto T = target(3);
  const auto f = drivers::split_fields("X 1 " + drivers::format_pose(T));
  const auto back = drivers::parse_pose(f, 2);
  ASSERT_TRUE(back.has_value());
  EXPECT_LT(geometry::translation_distance(T, *back), 1e-9);
  EXPECT_LT(geometry::rotation_angle_between(T, *back), 1e-9);
  EXPECT_FALSE(drivers::parse_pose(drivers::split_fields("1 2 3 1 0 0"), 0));         // short
  EXPECT_FALSE(drivers::parse_pose(drivers::split_fields("1 2 3 2 0 0 0"), 0));       // not unit
  EXPECT_FALSE(drivers::parse_pose(drivers::split_fields("1 2 x 1 0 0 0"), 0));       // not a number
  EXPECT_FALSE(drivers::parse_pose(drivers::split_fields("1 2 nan 1 0 0 0"), 0));     // non-finite
}

TEST(RobotMotion, MovesArriveWithinRepeatability) {
  sim::RobotMotionServerConfig c;
  c.time_scale = 0;  // instant: the test checks the protocol and the noise, not the waiting
  c.seed = 7;
  sim::RobotMotionServer server(c);
  server.start();
  drivers::RobotMotionClient client("127.0.0.1", server.port());
  double sum_d2 = 0, sum_a2 = 0;
  const int n = 200;
  for (int i = 0; i < n; ++i) {
    const auto T = target(i);
    const auto r = client.move_to(T, 2s);
    ASSERT_TRUE(r.arrived) << r.error;
    const double d = geometry::translation_distance(T, r.T_base_flange);
    const double a = geometry::rotation_angle_between(T, r.T_base_flange);
    EXPECT_LT(d, 6 * 0.05e-3 * std::sqrt(3.0));
    EXPECT_LT(a, geometry::deg_to_rad(6 * 0.01 * std::sqrt(3.0)));
    EXPECT_GT(r.motion_s, 0.2 - 1e-9);  // includes the settle time
    sum_d2 += d * d;
    sum_a2 += a * a;
    const auto now = client.current_pose(1s);
    ASSERT_TRUE(now.has_value());
    EXPECT_LT(geometry::translation_distance(*now, r.T_base_flange), 1e-8);
  }
  // Per-axis σ = 0.05 mm / 0.01° → rms of the 3-D error = σ√3.
  EXPECT_NEAR(std::sqrt(sum_d2 / n), 0.05e-3 * std::sqrt(3.0), 0.02e-3);
  EXPECT_NEAR(geometry::rad_to_deg(std::sqrt(sum_a2 / n)), 0.01 * std::sqrt(3.0), 0.004);
  EXPECT_EQ(client.stats().arrivals, static_cast<std::uint64_t>(n));
  EXPECT_EQ(server.moves(), static_cast<std::uint64_t>(n));
}

TEST(RobotMotion, RefusalTimeoutAndReconnect) {
  sim::RobotMotionServerConfig c;
  c.time_scale = 1.0;
  c.settle_s = 0.05;
  sim::RobotMotionServer server(c);
  server.start();
  drivers::RobotMotionClient client("127.0.0.1", server.port());

  geometry::Pose3 far = geometry::Pose3::Identity();
  far.translation() = Eigen::Vector3d(5, 0, 0);
  auto r = client.move_to(far, 1s);
  EXPECT_FALSE(r.arrived);
  EXPECT_NE(r.error.find("out of reach"), std::string::npos) << r.error;

  // 1 m at 0.25 m/s = 4 s of travel: a 0.3 s timeout expires first.
  geometry::Pose3 away = geometry::Pose3::Identity();
  away.translation() = Eigen::Vector3d(1, 0, 0);
  const auto t0 = std::chrono::steady_clock::now();
  r = client.move_to(away, 300ms);
  EXPECT_FALSE(r.arrived);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 1s);
  EXPECT_EQ(client.stats().timeouts, 1u);

  // Server gone: an error, not a hang; back on the same port: the client reconnects.
  const int port = server.port();
  server.stop();
  EXPECT_FALSE(client.current_pose(200ms).has_value());
  sim::RobotMotionServerConfig c2 = c;
  c2.port = port;
  c2.settle_s = 0.01;
  sim::RobotMotionServer again(c2);
  again.start();
  geometry::Pose3 near = geometry::Pose3::Identity();
  near.translation() = Eigen::Vector3d(0.01, 0, 0);
  r = client.move_to(near, 2s);
  EXPECT_TRUE(r.arrived) << r.error;
  EXPECT_GE(client.stats().reconnects, 1u);
}

TEST(FakeRobotMotion, RecordsTargets) {
  drivers::FakeRobotMotion robot;
  EXPECT_TRUE(robot.move_to(target(1), 1s).arrived);
  robot.set_failing(true);
  EXPECT_FALSE(robot.move_to(target(2), 1s).arrived);
  EXPECT_EQ(robot.targets().size(), 2u);
  EXPECT_EQ(robot.stats().errors, 1u);
}

}  // namespace
}  // namespace cfrp
