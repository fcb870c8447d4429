// Wire formats of the robot pose streams (docs/protocols.md): decoders used by UdpPoseSource and
// encoders used by the simulated robot (sim/pose_streamer.h) and the tests.
//
//   binary  our own stream: 88 bytes little-endian, magic "CFPS", version 1, seq, controller
//           time (ns), position (m), quaternion (w x y z), status bits, CRC-32
//   rsi     KUKA RSI XML: <Rob Type="KUKA"> with <RIst X Y Z A B C/> (mm, deg, A/B/C = Z-Y'-X'')
//           and <IPOC> (controller time stamp, ms); the reply <Sen Type="..."> echoes the IPOC
//   egm     ABB EGM protobuf (proto2, package abb.egm, drivers/egm.proto): EgmRobot header
//           seqno/tm (ms), feedBack.cartesian pos (mm) + orient u0..u3 (w x y z), feedBack.time
//           sec/usec (controller clock)
//
// Decoders never throw and never read outside the given bytes: every malformed input yields a
// DecodeStatus other than kOk. They do not allocate for binary and RSI; EGM uses protobuf's
// parser (one arena-free message per decoder instance). Thread-compatible.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "geometry/pose.h"
#include "geometry/time.h"

namespace cfrp::drivers {

enum class PoseProtocol { kBinary, kRsi, kEgm };
PoseProtocol parse_pose_protocol(const std::string& name);  // "binary"|"rsi"|"egm"; throws
const char* to_string(PoseProtocol p);

enum class DecodeStatus {
  kOk,
  kTooShort,
  kBadMagic,
  kBadVersion,
  kBadLength,
  kBadChecksum,
  kBadSyntax,     // XML / protobuf does not parse
  kMissingField,  // a required element / field is absent
  kBadValue,      // non-finite or out-of-range number, non-unit quaternion
};
const char* to_string(DecodeStatus s);

struct DecodedPose {
  geometry::Pose3 T_base_flange = geometry::Pose3::Identity();
  geometry::ControllerTime controller_time{};
  std::uint64_t seq = 0;     // binary: seq; RSI: IPOC; EGM: header.seqno
  std::uint32_t status = 0;  // binary only
  bool new_session = false;  // EGM: seqno 0
};

// --- binary ---------------------------------------------------------------------------------
inline constexpr std::size_t kBinaryPoseSize = 88;
inline constexpr std::uint32_t kBinaryPoseMagic = 0x53504643;  // bytes "CFPS" little-endian
inline constexpr std::uint16_t kBinaryPoseVersion = 1;
// Status bits of the binary stream.
inline constexpr std::uint32_t kStatusPoseValid = 1u << 0;
inline constexpr std::uint32_t kStatusMoving = 1u << 1;
inline constexpr std::uint32_t kStatusProgramRunning = 1u << 2;

DecodeStatus decode_binary_pose(std::span<const std::byte> bytes, DecodedPose& out);
// Writes exactly kBinaryPoseSize bytes to out (which must hold that many).
void encode_binary_pose(const DecodedPose& pose, std::span<std::byte, kBinaryPoseSize> out);

// --- KUKA RSI -------------------------------------------------------------------------------
// Parses a <Rob ...> message. Requires RIst with all of X Y Z A B C and IPOC (unsigned decimal).
// Other elements (RSol, AIPos, Delay, ...) are accepted and ignored. seq = IPOC,
// controller_time = IPOC ms.
DecodeStatus decode_rsi(std::string_view xml, DecodedPose& out);
// Builds the controller's message (simulator, tests): <Rob Type="KUKA"><RIst .../>
// <IPOC>n</IPOC></Rob>, numbers with 4 decimals (0.1 µm, 0.1 mdeg).
std::string encode_rsi(const geometry::Pose3& T_base_flange, std::uint64_t ipoc);
// The reply to a controller message: exactly
//   <Sen Type="TYPE"><IPOC>n</IPOC></Sen>
// Returns the number of bytes written, 0 if `out` is too small. No allocation.
std::size_t encode_rsi_reply(std::uint64_t ipoc, std::string_view sen_type, std::span<char> out);

// --- ABB EGM --------------------------------------------------------------------------------
// Holds a reusable protobuf message; construct once per stream.
class EgmDecoder {
 public:
  EgmDecoder();
  ~EgmDecoder();
  EgmDecoder(const EgmDecoder&) = delete;
  EgmDecoder& operator=(const EgmDecoder&) = delete;
  // Requires header.seqno and feedBack.cartesian.{pos, orient}; controller time from
  // feedBack.time (sec, usec) when present, else header.tm (ms).
  DecodeStatus decode(std::span<const std::byte> bytes, DecodedPose& out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};
// Builds an EgmRobot message (simulator, tests). seq -> header.seqno (32 bits), controller time
// -> header.tm (ms, 32 bits, wraps) and feedBack.time (sec, usec).
std::string encode_egm(const geometry::Pose3& T_base_flange, geometry::ControllerTime t,
                       std::uint32_t seqno);

}  // namespace cfrp::drivers
