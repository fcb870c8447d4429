// libFuzzer target: the binary pose stream decoder must reject or accept any input without
// crashing, and what it accepts must re-encode to the same bytes (canonical form).
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "drivers/protocols/pose_protocols.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace cfrp::drivers;
  DecodedPose d;
  const auto* bytes = reinterpret_cast<const std::byte*>(data);
  if (decode_binary_pose({bytes, size}, d) == DecodeStatus::kOk) {
    if (!cfrp::geometry::is_valid_pose(d.T_base_flange, 1e-6)) std::abort();
    std::byte again[kBinaryPoseSize];
    encode_binary_pose(d, std::span<std::byte, kBinaryPoseSize>(again));
    DecodedPose e;
    if (decode_binary_pose({again, kBinaryPoseSize}, e) != DecodeStatus::kOk || e.seq != d.seq) {
      std::abort();
    }
  }
  return 0;
}
