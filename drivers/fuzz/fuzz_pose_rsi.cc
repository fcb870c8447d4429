// libFuzzer target: the KUKA RSI decoder (strict XML parser + field checks) on arbitrary bytes;
// accepted messages must yield a valid pose and a reply that fits the reply buffer.
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "drivers/protocols/pose_protocols.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace cfrp::drivers;
  DecodedPose d;
  const std::string_view xml(reinterpret_cast<const char*>(data), size);
  if (decode_rsi(xml, d) == DecodeStatus::kOk) {
    if (!cfrp::geometry::is_valid_pose(d.T_base_flange, 1e-6)) std::abort();
    char reply[160];
    if (encode_rsi_reply(d.seq, "CFRP", reply) == 0) std::abort();
  }
  return 0;
}
