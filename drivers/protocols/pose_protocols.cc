#include "drivers/protocols/pose_protocols.h"

#include <zlib.h>

#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "drivers/egm.pb.h"
#include "drivers/protocols/internal/xml_lite.h"

namespace cfrp::drivers {
namespace {

static_assert(std::endian::native == std::endian::little,
              "the binary pose stream codec assumes a little-endian host");

// Largest coordinate we accept from any robot (m): far outside every cell, inside double's
// exact range for the mm conversions.
constexpr double kMaxCoordinateM = 1000.0;
constexpr double kMaxQuaternionNormError = 1e-3;

template <typename T>
T load(const std::byte* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}
template <typename T>
void store(std::byte* p, T v) {
  std::memcpy(p, &v, sizeof(T));
}

std::uint32_t crc32_of(const std::byte* p, std::size_t n) {
  return static_cast<std::uint32_t>(
      crc32(0L, reinterpret_cast<const Bytef*>(p), static_cast<uInt>(n)));
}

// Pose from a position (m) and a quaternion that must already be (nearly) unit.
bool make_pose(const Eigen::Vector3d& t, const Eigen::Quaterniond& q, geometry::Pose3& out) {
  if (!t.allFinite() || !q.coeffs().allFinite()) return false;
  if (t.cwiseAbs().maxCoeff() > kMaxCoordinateM) return false;
  if (std::abs(q.norm() - 1.0) > kMaxQuaternionNormError) return false;
  out = geometry::from_translation_quaternion(t, q);
  return true;
}

bool parse_double(std::string_view s, double& out) {
  if (s.empty()) return false;
  const char* end = s.data() + s.size();
  auto [ptr, ec] = std::from_chars(s.data(), end, out);
  return ec == std::errc() && ptr == end && std::isfinite(out);
}

bool parse_u64(std::string_view s, std::uint64_t& out) {
  if (s.empty()) return false;
  const char* end = s.data() + s.size();
  auto [ptr, ec] = std::from_chars(s.data(), end, out);
  return ec == std::errc() && ptr == end;
}

}  // namespace

PoseProtocol parse_pose_protocol(const std::string& name) {
  if (name == "binary") return PoseProtocol::kBinary;
  if (name == "rsi") return PoseProtocol::kRsi;
  if (name == "egm") return PoseProtocol::kEgm;
  throw std::invalid_argument("unknown pose protocol '" + name + "' (binary, rsi, egm)");
}

const char* to_string(PoseProtocol p) {
  switch (p) {
    case PoseProtocol::kBinary:
      return "binary";
    case PoseProtocol::kRsi:
      return "rsi";
    case PoseProtocol::kEgm:
      return "egm";
  }
  return "?";
}

const char* to_string(DecodeStatus s) {
  switch (s) {
    case DecodeStatus::kOk:
      return "ok";
    case DecodeStatus::kTooShort:
      return "too short";
    case DecodeStatus::kBadMagic:
      return "bad magic";
    case DecodeStatus::kBadVersion:
      return "bad version";
    case DecodeStatus::kBadLength:
      return "bad length";
    case DecodeStatus::kBadChecksum:
      return "bad checksum";
    case DecodeStatus::kBadSyntax:
      return "bad syntax";
    case DecodeStatus::kMissingField:
      return "missing field";
    case DecodeStatus::kBadValue:
      return "bad value";
  }
  return "?";
}

// --- binary ---------------------------------------------------------------------------------
// Layout (docs/protocols.md), little-endian:
//   0 u32 magic  4 u16 version  6 u16 length (=88)  8 u64 seq  16 i64 controller time ns
//   24 f64 x y z (m)  48 f64 qw qx qy qz  80 u32 status  84 u32 CRC-32 (zlib) of bytes 0..83

DecodeStatus decode_binary_pose(std::span<const std::byte> bytes, DecodedPose& out) {
  if (bytes.size() < kBinaryPoseSize) return DecodeStatus::kTooShort;
  const std::byte* p = bytes.data();
  if (load<std::uint32_t>(p) != kBinaryPoseMagic) return DecodeStatus::kBadMagic;
  if (load<std::uint16_t>(p + 4) != kBinaryPoseVersion) return DecodeStatus::kBadVersion;
  if (load<std::uint16_t>(p + 6) != kBinaryPoseSize || bytes.size() != kBinaryPoseSize) {
    return DecodeStatus::kBadLength;
  }
  if (load<std::uint32_t>(p + 84) != crc32_of(p, 84)) return DecodeStatus::kBadChecksum;
  DecodedPose d;
  d.seq = load<std::uint64_t>(p + 8);
  d.controller_time = geometry::ControllerTime(geometry::Duration(load<std::int64_t>(p + 16)));
  const Eigen::Vector3d t(load<double>(p + 24), load<double>(p + 32), load<double>(p + 40));
  const Eigen::Quaterniond q(load<double>(p + 48), load<double>(p + 56), load<double>(p + 64),
                             load<double>(p + 72));
  if (!make_pose(t, q, d.T_base_flange)) return DecodeStatus::kBadValue;
  d.status = load<std::uint32_t>(p + 80);
  out = d;
  return DecodeStatus::kOk;
}

void encode_binary_pose(const DecodedPose& pose, std::span<std::byte, kBinaryPoseSize> out) {
  std::byte* p = out.data();
  store<std::uint32_t>(p, kBinaryPoseMagic);
  store<std::uint16_t>(p + 4, kBinaryPoseVersion);
  store<std::uint16_t>(p + 6, static_cast<std::uint16_t>(kBinaryPoseSize));
  store<std::uint64_t>(p + 8, pose.seq);
  store<std::int64_t>(p + 16, pose.controller_time.time_since_epoch().count());
  const Eigen::Vector3d t = pose.T_base_flange.translation();
  Eigen::Quaterniond q(pose.T_base_flange.rotation());
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  store<double>(p + 24, t.x());
  store<double>(p + 32, t.y());
  store<double>(p + 40, t.z());
  store<double>(p + 48, q.w());
  store<double>(p + 56, q.x());
  store<double>(p + 64, q.y());
  store<double>(p + 72, q.z());
  store<std::uint32_t>(p + 80, pose.status);
  store<std::uint32_t>(p + 84, crc32_of(p, 84));
}

// --- KUKA RSI -------------------------------------------------------------------------------

DecodeStatus decode_rsi(std::string_view xml, DecodedPose& out) {
  internal::XmlLite doc;
  if (!doc.parse(xml)) return DecodeStatus::kBadSyntax;
  if (doc.element(0).name != "Rob") return DecodeStatus::kMissingField;
  const int rist = doc.child(0, "RIst");
  const int ipoc = doc.child(0, "IPOC");
  if (rist < 0 || ipoc < 0) return DecodeStatus::kMissingField;
  geometry::KukaXyzAbc k;
  double* fields[6] = {&k.x_mm, &k.y_mm, &k.z_mm, &k.a_deg, &k.b_deg, &k.c_deg};
  const char* names[6] = {"X", "Y", "Z", "A", "B", "C"};
  for (int i = 0; i < 6; ++i) {
    const std::string_view* v = doc.attribute(rist, names[i]);
    if (v == nullptr) return DecodeStatus::kMissingField;
    if (!parse_double(*v, *fields[i])) return DecodeStatus::kBadValue;
  }
  if (std::abs(k.x_mm) > kMaxCoordinateM * 1e3 || std::abs(k.y_mm) > kMaxCoordinateM * 1e3 ||
      std::abs(k.z_mm) > kMaxCoordinateM * 1e3 || std::abs(k.a_deg) > 720 ||
      std::abs(k.b_deg) > 720 || std::abs(k.c_deg) > 720) {
    return DecodeStatus::kBadValue;
  }
  std::uint64_t ipoc_value = 0;
  if (!parse_u64(doc.element(ipoc).text, ipoc_value)) return DecodeStatus::kBadValue;
  if (ipoc_value > static_cast<std::uint64_t>(INT64_MAX / 1'000'000)) {
    return DecodeStatus::kBadValue;
  }
  DecodedPose d;
  d.T_base_flange = geometry::from_kuka(k);
  d.seq = ipoc_value;
  d.controller_time =
      geometry::ControllerTime(std::chrono::milliseconds(static_cast<std::int64_t>(ipoc_value)));
  out = d;
  return DecodeStatus::kOk;
}

std::string encode_rsi(const geometry::Pose3& T_base_flange, std::uint64_t ipoc) {
  const geometry::KukaXyzAbc k = geometry::to_kuka(T_base_flange);
  char buf[512];
  const int n = std::snprintf(buf, sizeof buf,
                              "<Rob Type=\"KUKA\"><RIst X=\"%.4f\" Y=\"%.4f\" Z=\"%.4f\" "
                              "A=\"%.4f\" B=\"%.4f\" C=\"%.4f\"/><Delay D=\"0\"/>"
                              "<IPOC>%llu</IPOC></Rob>",
                              k.x_mm, k.y_mm, k.z_mm, k.a_deg, k.b_deg, k.c_deg,
                              static_cast<unsigned long long>(ipoc));
  return std::string(buf, static_cast<std::size_t>(n));
}

std::size_t encode_rsi_reply(std::uint64_t ipoc, std::string_view sen_type, std::span<char> out) {
  constexpr std::string_view kA = "<Sen Type=\"";
  constexpr std::string_view kB = "\"><IPOC>";
  constexpr std::string_view kC = "</IPOC></Sen>";
  char digits[24];
  auto [end, ec] = std::to_chars(digits, digits + sizeof digits, ipoc);
  if (ec != std::errc()) return 0;
  const std::size_t nd = static_cast<std::size_t>(end - digits);
  const std::size_t n = kA.size() + sen_type.size() + kB.size() + nd + kC.size();
  if (n > out.size()) return 0;
  char* p = out.data();
  for (std::string_view part : {kA, sen_type, kB, std::string_view(digits, nd), kC}) {
    std::memcpy(p, part.data(), part.size());
    p += part.size();
  }
  return n;
}

// --- ABB EGM --------------------------------------------------------------------------------

struct EgmDecoder::Impl {
  abb::egm::EgmRobot message;
};

EgmDecoder::EgmDecoder() : impl_(std::make_unique<Impl>()) {}
EgmDecoder::~EgmDecoder() = default;

DecodeStatus EgmDecoder::decode(std::span<const std::byte> bytes, DecodedPose& out) {
  if (bytes.empty()) return DecodeStatus::kTooShort;
  if (bytes.size() > 65535) return DecodeStatus::kBadLength;
  abb::egm::EgmRobot& m = impl_->message;
  if (!m.ParseFromArray(bytes.data(), static_cast<int>(bytes.size()))) {
    return DecodeStatus::kBadSyntax;
  }
  if (!m.has_header() || !m.header().has_seqno() || !m.has_feedback() ||
      !m.feedback().has_cartesian() || !m.feedback().cartesian().has_pos() ||
      !m.feedback().cartesian().has_orient()) {
    return DecodeStatus::kMissingField;
  }
  DecodedPose d;
  d.seq = m.header().seqno();
  d.new_session = d.seq == 0;
  if (m.feedback().has_time()) {
    const std::uint64_t sec = m.feedback().time().sec();
    const std::uint64_t usec = m.feedback().time().usec();
    if (sec > 9'000'000'000ull || usec >= 1'000'000ull) return DecodeStatus::kBadValue;
    d.controller_time =
        geometry::ControllerTime(std::chrono::seconds(sec) + std::chrono::microseconds(usec));
  } else if (m.header().has_tm()) {
    d.controller_time = geometry::ControllerTime(std::chrono::milliseconds(m.header().tm()));
  } else {
    return DecodeStatus::kMissingField;
  }
  const auto& pos = m.feedback().cartesian().pos();
  const auto& q = m.feedback().cartesian().orient();
  const Eigen::Vector3d t(pos.x() * geometry::kMmToM, pos.y() * geometry::kMmToM,
                          pos.z() * geometry::kMmToM);
  if (!make_pose(t, Eigen::Quaterniond(q.u0(), q.u1(), q.u2(), q.u3()), d.T_base_flange)) {
    return DecodeStatus::kBadValue;
  }
  out = d;
  return DecodeStatus::kOk;
}

std::string encode_egm(const geometry::Pose3& T_base_flange, geometry::ControllerTime t,
                       std::uint32_t seqno) {
  abb::egm::EgmRobot m;
  const std::int64_t ns = t.time_since_epoch().count();
  m.mutable_header()->set_seqno(seqno);
  m.mutable_header()->set_tm(static_cast<std::uint32_t>(ns / 1'000'000));
  m.mutable_header()->set_mtype(abb::egm::EgmHeader::MSGTYPE_DATA);
  auto* fb = m.mutable_feedback();
  const Eigen::Vector3d p = T_base_flange.translation() / geometry::kMmToM;
  fb->mutable_cartesian()->mutable_pos()->set_x(p.x());
  fb->mutable_cartesian()->mutable_pos()->set_y(p.y());
  fb->mutable_cartesian()->mutable_pos()->set_z(p.z());
  Eigen::Quaterniond q(T_base_flange.rotation());
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  fb->mutable_cartesian()->mutable_orient()->set_u0(q.w());
  fb->mutable_cartesian()->mutable_orient()->set_u1(q.x());
  fb->mutable_cartesian()->mutable_orient()->set_u2(q.y());
  fb->mutable_cartesian()->mutable_orient()->set_u3(q.z());
  fb->mutable_time()->set_sec(static_cast<std::uint64_t>(ns / 1'000'000'000));
  fb->mutable_time()->set_usec(static_cast<std::uint64_t>((ns / 1000) % 1'000'000));
  m.mutable_motorstate()->set_state(abb::egm::EgmMotorState::MOTORS_ON);
  return m.SerializeAsString();
}

}  // namespace cfrp::drivers
