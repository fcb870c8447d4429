// The simulated robot (sim/pose_streamer.h) against the real UdpPoseSource over loopback, faster
// than real time: every protocol arrives, faults injected by the streamer are the faults the
// source counts, RSI echoes reach the streamer. Fixed seeds.
#include <gtest/gtest.h>

#include <chrono>
#include <vector>

#include "drivers/pose_udp.h"
#include "sim/pose_streamer.h"

namespace cfrp {
namespace {

using namespace std::chrono_literals;

sim::Trajectory line_trajectory() {
  sim::Trajectory t;
  t.dt = std::chrono::milliseconds(10);
  for (int k = 0; k <= 200; ++k) {  // 2 s along x at 0.1 m/s
    geometry::Pose3 T = geometry::Pose3::Identity();
    T.translation() = Eigen::Vector3d(0.01 * k * 0.1, 0, 0.15);
    t.T_part_camera.push_back(T);
  }
  return t;
}

struct StreamRun {
  drivers::PoseSourceStats source;
  sim::PoseStreamerStats streamer;
  std::vector<drivers::PoseSample> samples;
  std::vector<sim::SentPose> sent;
};

StreamRun stream(drivers::PoseProtocol protocol, sim::PoseStreamerConfig sc) {
  drivers::UdpPoseSourceConfig c;
  c.protocol = protocol;
  c.bind_address = "127.0.0.1";
  drivers::UdpPoseSource source(c);
  sc.protocol = protocol;
  sc.target_port = source.local_port();
  sc.speed = 4;  // 2 s of robot time in 0.5 s
  sim::PoseStreamer streamer(line_trajectory(), sim::CellConfig{}, sc);
  StreamRun r;
  streamer.start();
  const auto deadline = std::chrono::steady_clock::now() + 30s;
  while (!streamer.finished() && std::chrono::steady_clock::now() < deadline) {
    source.poll(r.samples, 5ms);
  }
  streamer.stop();
  while (source.poll(r.samples, 20ms) > 0) {
  }
  r.source = source.stats();
  r.streamer = streamer.stats();
  r.sent = streamer.sent();
  return r;
}

class PoseStreamSim : public ::testing::TestWithParam<drivers::PoseProtocol> {};

TEST_P(PoseStreamSim, FaultsInjectedAreFaultsCounted) {
  sim::PoseStreamerConfig sc;
  sc.loss = 0.05;
  sc.duplication = 0.03;
  sc.reordering = 0.03;
  sc.latency_s = 1e-3;
  sc.controller_drift_ppm = 50;
  sc.seed = 11;
  const StreamRun r = stream(GetParam(), sc);
  ASSERT_GT(r.streamer.generated, 450u);  // 2 s at 250 Hz
  EXPECT_GT(r.streamer.lost, 0u);
  EXPECT_EQ(r.streamer.send_errors, 0u);
  EXPECT_EQ(r.source.packets, r.streamer.datagrams);
  EXPECT_EQ(r.source.malformed, 0u);
  EXPECT_EQ(r.source.foreign_dropped, 0u);
  EXPECT_EQ(r.source.duplicates, r.streamer.duplicated);
  EXPECT_EQ(r.source.accepted, r.streamer.generated - r.streamer.lost);
  EXPECT_GT(r.source.reordered, 0u);
  EXPECT_LE(r.source.reordered, r.streamer.reordered);
  EXPECT_EQ(r.source.missing, r.streamer.lost);
  // Delivered poses are the reported ones, stamped with the controller's clock.
  std::size_t matched = 0;
  for (const auto& s : r.samples) {
    for (const auto& g : r.sent) {
      if (g.controller_time == s.controller_time) {
        EXPECT_LT(geometry::translation_distance(s.T_base_flange, g.T_base_flange_reported), 1e-6);
        ++matched;
        break;
      }
    }
  }
  EXPECT_EQ(matched, r.samples.size());
  if (GetParam() == drivers::PoseProtocol::kRsi) {
    EXPECT_EQ(r.source.replies_sent, r.streamer.datagrams);
    EXPECT_GE(r.streamer.rsi_replies, r.streamer.datagrams * 9 / 10);
    EXPECT_EQ(r.streamer.rsi_bad_replies, 0u);
  }
}

INSTANTIATE_TEST_SUITE_P(Protocols, PoseStreamSim,
                         ::testing::Values(drivers::PoseProtocol::kBinary,
                                           drivers::PoseProtocol::kRsi,
                                           drivers::PoseProtocol::kEgm),
                         [](const auto& p) { return std::string(drivers::to_string(p.param)); });

}  // namespace
}  // namespace cfrp
