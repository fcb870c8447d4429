// UdpPoseSource over loopback: the three protocols, kernel receive stamps, the robot-address
// filter (a second local address, 127.0.0.2), malformed datagrams, sequence faults and the RSI
// echo as the sender receives it.
#include "drivers/pose_udp.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <vector>

namespace cfrp::drivers {
namespace {

using namespace std::chrono_literals;

// A UDP socket bound to `address`:0 that sends to 127.0.0.1:port.
class Sender {
 public:
  Sender(const char* address, int port) {
    fd_ = socket(AF_INET, SOCK_DGRAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    inet_pton(AF_INET, address, &a.sin_addr);
    ok_ = bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    to_.sin_family = AF_INET;
    to_.sin_port = htons(static_cast<std::uint16_t>(port));
    inet_pton(AF_INET, "127.0.0.1", &to_.sin_addr);
  }
  ~Sender() { close(fd_); }
  bool ok() const { return ok_; }
  int port() const {
    sockaddr_in a{};
    socklen_t n = sizeof a;
    getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &n);
    return ntohs(a.sin_port);
  }
  void send(const void* p, std::size_t n) {
    ASSERT_EQ(sendto(fd_, p, n, 0, reinterpret_cast<const sockaddr*>(&to_), sizeof to_),
              static_cast<ssize_t>(n));
  }
  void send(const std::string& s) { send(s.data(), s.size()); }
  // Waits up to 2 s for one datagram.
  std::string receive() {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, 2000) <= 0) return {};
    char buf[2048];
    const ssize_t n = recv(fd_, buf, sizeof buf, 0);
    return n > 0 ? std::string(buf, static_cast<std::size_t>(n)) : std::string();
  }

 private:
  int fd_ = -1;
  bool ok_ = false;
  sockaddr_in to_{};
};

std::string binary_message(std::uint64_t seq, std::uint32_t status = kStatusPoseValid) {
  DecodedPose d;
  d.seq = seq;
  d.status = status;
  d.controller_time = geometry::ControllerTime(std::chrono::milliseconds(4 * seq));
  d.T_base_flange.translation() = Eigen::Vector3d(0.5, 0.001 * static_cast<double>(seq), 0.8);
  std::string s(kBinaryPoseSize, '\0');
  encode_binary_pose(d, std::span<std::byte, kBinaryPoseSize>(
                            reinterpret_cast<std::byte*>(s.data()), kBinaryPoseSize));
  return s;
}

// Polls until `want` samples arrived or the stats show `packets` datagrams (2 s bound).
std::vector<PoseSample> drain(UdpPoseSource& src, std::size_t packets) {
  std::vector<PoseSample> out;
  const auto deadline = std::chrono::steady_clock::now() + 2s;
  while (src.stats().packets < packets && std::chrono::steady_clock::now() < deadline) {
    src.poll(out, 50ms);
  }
  return out;
}

UdpPoseSourceConfig loopback(PoseProtocol p) {
  UdpPoseSourceConfig c;
  c.protocol = p;
  c.bind_address = "127.0.0.1";
  c.bind_port = 0;
  c.robot_address = "127.0.0.1";
  return c;
}

TEST(UdpPoseSource, BinaryStreamWithKernelTimestamps) {
  UdpPoseSource src(loopback(PoseProtocol::kBinary));
  Sender robot("127.0.0.1", src.local_port());
  const auto before = std::chrono::steady_clock::now();
  for (std::uint64_t k = 1; k <= 50; ++k) robot.send(binary_message(k));
  const auto sent = std::chrono::steady_clock::now();
  const auto got = drain(src, 50);
  ASSERT_EQ(got.size(), 50u);
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].seq, i + 1);
    EXPECT_NEAR(got[i].T_base_flange.translation().y(), 0.001 * static_cast<double>(i + 1), 1e-12);
    // The kernel stamp lies between the first send and the end of sending (it is taken on
    // arrival in the socket, not when poll() ran).
    EXPECT_GE(got[i].host_receive_time, before - 1ms);
    EXPECT_LE(got[i].host_receive_time, sent + 1ms);
    if (i > 0) {
      EXPECT_GE(got[i].host_receive_time, got[i - 1].host_receive_time);
    }
  }
  const PoseSourceStats s = src.stats();
  EXPECT_EQ(s.accepted, 50u);
  EXPECT_EQ(s.no_kernel_timestamp, 0u);
  EXPECT_EQ(s.missing, 0u);
  EXPECT_GE(s.batches, 1u);
  EXPECT_LE(s.batches, 50u);
}

TEST(UdpPoseSource, DropsAndCountsOtherSourceAddresses) {
  auto cfg = loopback(PoseProtocol::kBinary);
  UdpPoseSource src(cfg);
  Sender robot("127.0.0.1", src.local_port());
  Sender intruder("127.0.0.2", src.local_port());  // 127.0.0.0/8 is all loopback
  ASSERT_TRUE(intruder.ok()) << "cannot bind 127.0.0.2";
  for (std::uint64_t k = 1; k <= 10; ++k) {
    robot.send(binary_message(k));
    intruder.send(binary_message(1000 + k));
  }
  const auto got = drain(src, 20);
  const PoseSourceStats s = src.stats();
  EXPECT_EQ(s.packets, 20u);
  EXPECT_EQ(s.foreign_dropped, 10u);
  ASSERT_EQ(got.size(), 10u);
  for (const auto& p : got) EXPECT_LE(p.seq, 10u);
}

TEST(UdpPoseSource, RobotPortFilter) {
  auto cfg = loopback(PoseProtocol::kBinary);
  Sender robot("127.0.0.1", 0);
  cfg.robot_port = robot.port();
  UdpPoseSource src(cfg);
  Sender r2("127.0.0.1", src.local_port());  // same address, other port
  r2.send(binary_message(1));
  const auto got = drain(src, 1);
  EXPECT_TRUE(got.empty());
  EXPECT_EQ(src.stats().foreign_dropped, 1u);
}

TEST(UdpPoseSource, MalformedAndSequenceFaultsAreCountedNeverFatal) {
  UdpPoseSource src(loopback(PoseProtocol::kBinary));
  Sender robot("127.0.0.1", src.local_port());
  robot.send(binary_message(1));
  robot.send(binary_message(2));
  robot.send(std::string("garbage"));
  std::string corrupt = binary_message(3);
  corrupt[30] ^= 1;
  robot.send(corrupt);                 // CRC fails
  robot.send(binary_message(5));       // 3, 4 missing
  robot.send(binary_message(5));       // duplicate
  robot.send(binary_message(4));       // late
  robot.send(binary_message(6, 0));    // pose-valid bit clear
  robot.send(std::string(5000, 'x'));  // larger than max_datagram_bytes
  robot.send(binary_message(7));
  const auto got = drain(src, 10);
  const PoseSourceStats s = src.stats();
  EXPECT_EQ(s.malformed, 2u);
  EXPECT_EQ(s.truncated, 1u);
  EXPECT_EQ(s.invalid_status, 1u);
  EXPECT_EQ(s.duplicates, 1u);
  EXPECT_EQ(s.reordered, 1u);
  EXPECT_EQ(s.missing, 2u);  // 3 (corrupt) and 6 (invalid status) never delivered
  std::vector<std::uint64_t> seqs;
  for (const auto& p : got) seqs.push_back(p.seq);
  EXPECT_EQ(seqs, (std::vector<std::uint64_t>{1, 2, 5, 4, 7}));
}

TEST(UdpPoseSource, RsiAnswersEveryMessageWithItsIpoc) {
  auto cfg = loopback(PoseProtocol::kRsi);
  cfg.rsi_sen_type = "ImFree";
  UdpPoseSource src(cfg);
  Sender robot("127.0.0.1", src.local_port());
  geometry::KukaXyzAbc k{445.0, 0.0, 890.0, 180.0, 0.0, 180.0};
  const geometry::Pose3 T = geometry::from_kuka(k);
  std::vector<PoseSample> got;
  for (std::uint64_t ipoc = 4208163; ipoc < 4208163 + 40; ipoc += 4) {
    robot.send(encode_rsi(T, ipoc));
    const auto deadline = std::chrono::steady_clock::now() + 2s;
    while (got.empty() || got.back().seq != ipoc) {
      src.poll(got, 50ms);
      ASSERT_LT(std::chrono::steady_clock::now(), deadline);
    }
    EXPECT_EQ(robot.receive(),
              "<Sen Type=\"ImFree\"><IPOC>" + std::to_string(ipoc) + "</IPOC></Sen>");
  }
  EXPECT_EQ(got.size(), 10u);
  EXPECT_EQ(src.stats().replies_sent, 10u);
  EXPECT_EQ(src.stats().missing, 0u);
  EXPECT_LT(geometry::translation_distance(got.front().T_base_flange, T), 1e-7);
}

TEST(UdpPoseSource, EgmStream) {
  UdpPoseSource src(loopback(PoseProtocol::kEgm));
  Sender robot("127.0.0.1", src.local_port());
  geometry::Pose3 T = geometry::Pose3::Identity();
  T.translation() = Eigen::Vector3d(0.3, -0.2, 0.9);
  for (std::uint32_t s = 0; s < 20; ++s) {
    if (s == 7) continue;  // lost
    robot.send(encode_egm(T, geometry::ControllerTime(std::chrono::milliseconds(4 * s + 1000)), s));
  }
  robot.send(std::string("\x0a\x05\x08", 3));  // truncated protobuf
  const auto got = drain(src, 20);
  ASSERT_EQ(got.size(), 19u);
  EXPECT_EQ(got[0].controller_time, geometry::ControllerTime(std::chrono::milliseconds(1000)));
  const PoseSourceStats st = src.stats();
  EXPECT_EQ(st.missing, 1u);
  EXPECT_EQ(st.malformed, 1u);
  EXPECT_EQ(st.sessions, 1u);
}

TEST(UdpPoseSource, ConfigErrorsAreReportedTogether) {
  UdpPoseSourceConfig c;
  c.bind_address = "nowhere";
  c.robot_address = "300.1.1.1";
  c.batch_size = 0;
  const auto p = c.validate();
  EXPECT_EQ(p.size(), 3u);
  EXPECT_THROW(UdpPoseSource{c}, std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::drivers
