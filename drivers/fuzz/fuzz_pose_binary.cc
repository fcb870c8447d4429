// libFuzzer target: the binary pose stream decoder must reject or accept any input without
// crashing, and what it accepts must re-encode to a message that decodes the same. Each input
// is decoded twice: as given, and with a valid CRC patched in (so the fuzzer reaches the field
// checks behind the checksum).
#include <zlib.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "drivers/protocols/pose_protocols.h"

namespace {

void check(std::span<const std::byte> bytes) {
  using namespace cfrp::drivers;
  DecodedPose d;
  if (decode_binary_pose(bytes, d) != DecodeStatus::kOk) return;
  if (!cfrp::geometry::is_valid_pose(d.T_base_flange, 1e-6)) std::abort();
  std::byte again[kBinaryPoseSize];
  encode_binary_pose(d, std::span<std::byte, kBinaryPoseSize>(again));
  DecodedPose e;
  if (decode_binary_pose({again, kBinaryPoseSize}, e) != DecodeStatus::kOk || e.seq != d.seq ||
      e.controller_time != d.controller_time || e.status != d.status) {
    std::abort();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const auto* bytes = reinterpret_cast<const std::byte*>(data);
  check({bytes, size});
  if (size >= 88) {
    std::vector<std::byte> patched(bytes, bytes + size);
    const auto crc =
        static_cast<std::uint32_t>(crc32(0L, reinterpret_cast<const Bytef*>(patched.data()), 84));
    std::memcpy(patched.data() + 84, &crc, 4);
    check(patched);
  }
  return 0;
}
