// libFuzzer target: the ABB EGM decoder (protobuf EgmRobot + field checks) on arbitrary bytes.
#include <cstdint>
#include <cstdlib>

#include "drivers/protocols/pose_protocols.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace cfrp::drivers;
  static EgmDecoder decoder;
  DecodedPose d;
  const auto* bytes = reinterpret_cast<const std::byte*>(data);
  if (decoder.decode({bytes, size}, d) == DecodeStatus::kOk) {
    if (!cfrp::geometry::is_valid_pose(d.T_base_flange, 1e-6)) std::abort();
  }
  return 0;
}
