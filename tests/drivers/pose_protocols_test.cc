// Pose stream wire formats: binary round trip and rejection, KUKA RSI messages in the published
// layout and the byte-exact IPOC echo, ABB EGM messages built by hand with the published field
// numbers (independent of drivers/egm.proto), sequence bookkeeping.
#include "drivers/protocols/pose_protocols.h"

#include <gtest/gtest.h>
#include <zlib.h>

#include <cstring>
#include <string>
#include <vector>

#include "drivers/pose_sequence.h"

namespace cfrp::drivers {
namespace {

using geometry::Pose3;

Pose3 test_pose() {
  geometry::KukaXyzAbc k{445.5, -120.25, 890.125, 35.0, -20.0, 170.0};
  return geometry::from_kuka(k);
}

std::span<const std::byte> as_bytes(const std::string& s) {
  return {reinterpret_cast<const std::byte*>(s.data()), s.size()};
}

// --- binary -------------------------------------------------------------------------------

TEST(BinaryPose, RoundTrip) {
  DecodedPose in;
  in.T_base_flange = test_pose();
  in.seq = 0x0123456789abcdefull;
  in.controller_time = geometry::ControllerTime(geometry::Duration(-1234567890123ll));
  in.status = kStatusPoseValid | kStatusMoving;
  std::array<std::byte, kBinaryPoseSize> buf{};
  encode_binary_pose(in, buf);
  // Header bytes as documented: "CFPS", version 1, length 88.
  EXPECT_EQ(std::memcmp(buf.data(), "CFPS", 4), 0);
  EXPECT_EQ(static_cast<int>(buf[4]), 1);
  EXPECT_EQ(static_cast<int>(buf[6]), 88);
  DecodedPose out;
  ASSERT_EQ(decode_binary_pose(buf, out), DecodeStatus::kOk);
  EXPECT_EQ(out.seq, in.seq);
  EXPECT_EQ(out.controller_time, in.controller_time);
  EXPECT_EQ(out.status, in.status);
  EXPECT_LT(geometry::translation_distance(out.T_base_flange, in.T_base_flange), 1e-12);
  EXPECT_LT(geometry::rotation_angle_between(out.T_base_flange, in.T_base_flange), 1e-9);
}

TEST(BinaryPose, RejectsCorruption) {
  DecodedPose in;
  in.T_base_flange = test_pose();
  in.status = kStatusPoseValid;
  std::array<std::byte, kBinaryPoseSize> good{};
  encode_binary_pose(in, good);
  DecodedPose out;
  EXPECT_EQ(decode_binary_pose(std::span(good).first(87), out), DecodeStatus::kTooShort);
  std::vector<std::byte> longer(good.begin(), good.end());
  longer.push_back(std::byte{0});
  EXPECT_EQ(decode_binary_pose(longer, out), DecodeStatus::kBadLength);
  auto bad = good;
  bad[0] = std::byte{'X'};
  EXPECT_EQ(decode_binary_pose(bad, out), DecodeStatus::kBadMagic);
  bad = good;
  bad[4] = std::byte{2};
  EXPECT_EQ(decode_binary_pose(bad, out), DecodeStatus::kBadVersion);
  for (std::size_t i = 8; i < 84; i += 7) {  // any flipped payload bit fails the CRC
    bad = good;
    bad[i] ^= std::byte{0x10};
    EXPECT_EQ(decode_binary_pose(bad, out), DecodeStatus::kBadChecksum) << "byte " << i;
  }
}

TEST(BinaryPose, RejectsNonUnitQuaternionWithValidCrc) {
  DecodedPose in;
  in.T_base_flange = test_pose();
  std::array<std::byte, kBinaryPoseSize> buf{};
  encode_binary_pose(in, buf);
  const double two = 2.0;
  std::memcpy(buf.data() + 48, &two, 8);  // qw = 2
  const auto crc =
      static_cast<std::uint32_t>(crc32(0L, reinterpret_cast<const Bytef*>(buf.data()), 84));
  std::memcpy(buf.data() + 84, &crc, 4);
  DecodedPose out;
  EXPECT_EQ(decode_binary_pose(buf, out), DecodeStatus::kBadValue);
}

// --- KUKA RSI -----------------------------------------------------------------------------

// A controller message in the layout of KUKA RSI (ETHERNET object, RSI 3.x): RIst, RSol,
// AIPos, ASPos, Delay, IPOC; numbers as the controller prints them.
constexpr const char* kRsiMessage =
    "<Rob Type=\"KUKA\">\r\n"
    "  <RIst X=\"445.5000\" Y=\"-120.2500\" Z=\"890.1250\" A=\"35.0000\" B=\"-20.0000\" "
    "C=\"170.0000\"/>\r\n"
    "  <RSol X=\"445.5000\" Y=\"-120.2500\" Z=\"890.1250\" A=\"35.0000\" B=\"-20.0000\" "
    "C=\"170.0000\"/>\r\n"
    "  <AIPos A1=\"0.0\" A2=\"-90.0\" A3=\"90.0\" A4=\"0.0\" A5=\"45.0\" A6=\"0.0\"/>\r\n"
    "  <ASPos A1=\"0.0\" A2=\"-90.0\" A3=\"90.0\" A4=\"0.0\" A5=\"45.0\" A6=\"0.0\"/>\r\n"
    "  <Delay D=\"0\"/>\r\n"
    "  <IPOC>4208163</IPOC>\r\n"
    "</Rob>";

TEST(Rsi, DecodesPublishedLayout) {
  DecodedPose d;
  ASSERT_EQ(decode_rsi(kRsiMessage, d), DecodeStatus::kOk);
  EXPECT_EQ(d.seq, 4208163u);
  EXPECT_EQ(d.controller_time, geometry::ControllerTime(std::chrono::milliseconds(4208163)));
  EXPECT_LT(geometry::translation_distance(d.T_base_flange, test_pose()), 1e-12);
  EXPECT_LT(geometry::rotation_angle_between(d.T_base_flange, test_pose()), 1e-12);
  EXPECT_NEAR(d.T_base_flange.translation().x(), 0.4455, 1e-12);  // mm -> m
}

TEST(Rsi, ReplyEchoesIpocByteForByte) {
  char buf[128];
  const std::size_t n = encode_rsi_reply(4208163, "ImFree", buf);
  EXPECT_EQ(std::string(buf, n), "<Sen Type=\"ImFree\"><IPOC>4208163</IPOC></Sen>");
  EXPECT_EQ(encode_rsi_reply(4208163, "ImFree", std::span(buf, 20)), 0u);  // too small
  const std::size_t m = encode_rsi_reply(18446744073709551615ull, "CFRP", buf);
  EXPECT_EQ(std::string(buf, m), "<Sen Type=\"CFRP\"><IPOC>18446744073709551615</IPOC></Sen>");
}

TEST(Rsi, EncoderRoundTrip) {
  const std::string msg = encode_rsi(test_pose(), 1234);
  DecodedPose d;
  ASSERT_EQ(decode_rsi(msg, d), DecodeStatus::kOk) << msg;
  EXPECT_EQ(d.seq, 1234u);
  EXPECT_LT(geometry::translation_distance(d.T_base_flange, test_pose()), 1e-7);  // 0.1 µm
  EXPECT_LT(geometry::rotation_angle_between(d.T_base_flange, test_pose()), 1e-5);
}

TEST(Rsi, RejectsMalformed) {
  const char* cases[] = {
      "",
      "<Rob Type=\"KUKA\"><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/></Rob>",  // no
                                                                                           // IPOC
      "<Rob><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\"/><IPOC>5</IPOC></Rob>",          // no C
      "<Rob><RIst X=\"1x\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOC></Rob>",
      "<Rob><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>-5</IPOC></Rob>",
      "<Rob><RIst X=\"nan\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOC></Rob>",
      "<Rob><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOC>",  // open
      "<Rob><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOX></Rob>",
      "<Rob><RIst X=\"1\" X=\"2\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOC></Rob>",
      "<Rob></Rob><Rob></Rob>",
      "<Sen Type=\"x\"><IPOC>5</IPOC></Sen>",
      "<Rob><RIst X=\"1\" Y=\"2\" Z=\"3\" A=\"0\" B=\"0\" C=\"0\"/><IPOC>5</IPOC></Rob> junk",
  };
  for (const char* c : cases) {
    DecodedPose d;
    EXPECT_NE(decode_rsi(c, d), DecodeStatus::kOk) << c;
  }
}

// --- ABB EGM ------------------------------------------------------------------------------
// A hand-written protobuf wire encoder: varint, fixed64 double and length-delimited fields.

struct Pb {
  std::string bytes;
  void varint(std::uint64_t v) {
    while (v >= 0x80) {
      bytes.push_back(static_cast<char>((v & 0x7f) | 0x80));
      v >>= 7;
    }
    bytes.push_back(static_cast<char>(v));
  }
  Pb& u(int field, std::uint64_t v) {
    varint(static_cast<std::uint64_t>(field) << 3 | 0);
    varint(v);
    return *this;
  }
  Pb& d(int field, double v) {
    varint(static_cast<std::uint64_t>(field) << 3 | 1);
    char b[8];
    std::memcpy(b, &v, 8);
    bytes.append(b, 8);
    return *this;
  }
  Pb& m(int field, const Pb& sub) {
    varint(static_cast<std::uint64_t>(field) << 3 | 2);
    varint(sub.bytes.size());
    bytes += sub.bytes;
    return *this;
  }
};

// EgmRobot{header(1){seqno(1), tm(2), mtype(3)}, feedBack(2){joints(1), cartesian(2){pos(1){x y
// z}, orient(2){u0..u3}}, time(4){sec(1), usec(2)}}, motorState(4){state(1)}}
std::string egm_message(std::uint32_t seqno, std::uint32_t tm, const Eigen::Vector3d& p_mm,
                        const Eigen::Quaterniond& q, bool with_time, bool with_orient = true) {
  Pb pos, orient, cart, time, fb, header, joints, motor, robot;
  pos.d(1, p_mm.x()).d(2, p_mm.y()).d(3, p_mm.z());
  orient.d(1, q.w()).d(2, q.x()).d(3, q.y()).d(4, q.z());
  cart.m(1, pos);
  if (with_orient) cart.m(2, orient);
  for (int j = 0; j < 6; ++j) joints.d(1, 10.0 * j);
  time.u(1, 1700000000).u(2, 123456);
  fb.m(1, joints).m(2, cart);
  if (with_time) fb.m(4, time);
  header.u(1, seqno).u(2, tm).u(3, 2);
  motor.u(1, 1);
  robot.m(1, header).m(2, fb).m(4, motor);
  robot.d(10, 0.5);  // utilizationRate: a field our .proto does not declare
  return robot.bytes;
}

TEST(Egm, DecodesPublishedFieldNumbers) {
  const Eigen::Quaterniond q(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()));
  const Eigen::Vector3d p_mm(445.5, -120.25, 890.125);
  EgmDecoder dec;
  DecodedPose d;
  ASSERT_EQ(dec.decode(as_bytes(egm_message(42, 777, p_mm, q, true)), d), DecodeStatus::kOk);
  EXPECT_EQ(d.seq, 42u);
  EXPECT_FALSE(d.new_session);
  EXPECT_EQ(d.controller_time, geometry::ControllerTime(std::chrono::seconds(1700000000) +
                                                        std::chrono::microseconds(123456)));
  EXPECT_LT((d.T_base_flange.translation() - p_mm * 1e-3).norm(), 1e-12);
  EXPECT_LT(Eigen::Quaterniond(d.T_base_flange.rotation()).angularDistance(q), 1e-9);
  // Without feedBack.time the header's ms stamp is used; seqno 0 starts a session.
  ASSERT_EQ(dec.decode(as_bytes(egm_message(0, 777, p_mm, q, false)), d), DecodeStatus::kOk);
  EXPECT_TRUE(d.new_session);
  EXPECT_EQ(d.controller_time, geometry::ControllerTime(std::chrono::milliseconds(777)));
}

TEST(Egm, EncoderMatchesHandBuiltDecoding) {
  const Pose3 T = test_pose();
  const geometry::ControllerTime t(std::chrono::seconds(12) + std::chrono::microseconds(3456));
  EgmDecoder dec;
  DecodedPose d;
  ASSERT_EQ(dec.decode(as_bytes(encode_egm(T, t, 9)), d), DecodeStatus::kOk);
  EXPECT_EQ(d.seq, 9u);
  EXPECT_EQ(d.controller_time, t);
  EXPECT_LT(geometry::translation_distance(d.T_base_flange, T), 1e-12);
  EXPECT_LT(geometry::rotation_angle_between(d.T_base_flange, T), 1e-9);
}

TEST(Egm, RejectsMalformed) {
  const Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
  const Eigen::Vector3d p(1, 2, 3);
  EgmDecoder dec;
  DecodedPose d;
  EXPECT_EQ(dec.decode(as_bytes(egm_message(1, 2, p, q, true, false)), d),
            DecodeStatus::kMissingField);
  EXPECT_EQ(dec.decode(as_bytes(egm_message(1, 2, p, Eigen::Quaterniond(2, 0, 0, 0), true)), d),
            DecodeStatus::kBadValue);
  std::string truncated = egm_message(1, 2, p, q, true);
  truncated.resize(truncated.size() / 2);
  EXPECT_NE(dec.decode(as_bytes(truncated), d), DecodeStatus::kOk);
  EXPECT_NE(dec.decode(as_bytes(std::string("\xff\xff\xff\xff\xff", 5)), d), DecodeStatus::kOk);
  EXPECT_EQ(dec.decode({}, d), DecodeStatus::kTooShort);
  // A good message after bad ones still decodes (no state leaks between messages).
  EXPECT_EQ(dec.decode(as_bytes(egm_message(5, 2, p, q, true)), d), DecodeStatus::kOk);
  EXPECT_EQ(d.seq, 5u);
}

// --- sequence -----------------------------------------------------------------------------

TEST(SequenceTracker, CountsGapsDuplicatesReordering) {
  SequenceTracker s(4);  // RSI IPOC, 4 ms cycle
  EXPECT_EQ(s.observe(1000), SequenceVerdict::kNewSession);
  EXPECT_EQ(s.observe(1004), SequenceVerdict::kInOrder);
  EXPECT_EQ(s.observe(1016), SequenceVerdict::kInOrder);  // 1008, 1012 missing
  EXPECT_EQ(s.missing(), 2u);
  EXPECT_EQ(s.observe(1008), SequenceVerdict::kReordered);
  EXPECT_EQ(s.missing(), 1u);
  EXPECT_EQ(s.observe(1008), SequenceVerdict::kDuplicate);
  EXPECT_EQ(s.observe(1016), SequenceVerdict::kDuplicate);
  EXPECT_EQ(s.duplicates(), 2u);
  EXPECT_EQ(s.reordered(), 1u);
  EXPECT_EQ(s.observe(1016 + 4 * 100), SequenceVerdict::kInOrder);
  EXPECT_EQ(s.missing(), 1u + 99u);
  EXPECT_EQ(s.observe(1012), SequenceVerdict::kTooOld);
  EXPECT_EQ(s.observe(4'000'000'000ull), SequenceVerdict::kNewSession);  // controller restart
  EXPECT_EQ(s.observe(0, true), SequenceVerdict::kNewSession);
  EXPECT_EQ(s.sessions(), 3u);
}

}  // namespace
}  // namespace cfrp::drivers
