#include "drivers/host_clock.h"

namespace cfrp::drivers {

std::int64_t clock_now_ns(clockid_t id) {
  timespec ts{};
  clock_gettime(id, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

RealtimeOffset monotonic_minus_realtime(int tries) {
  RealtimeOffset best{0, -1};
  for (int i = 0; i < tries || best.bracket_ns < 0; ++i) {
    const std::int64_t m0 = clock_now_ns(CLOCK_MONOTONIC);
    const std::int64_t r = clock_now_ns(CLOCK_REALTIME);
    const std::int64_t m1 = clock_now_ns(CLOCK_MONOTONIC);
    const std::int64_t width = m1 - m0;
    if (best.bracket_ns < 0 || width < best.bracket_ns) {
      best.bracket_ns = width;
      best.monotonic_minus_realtime_ns = m0 + width / 2 - r;
    }
    if (best.bracket_ns < 2'000) break;
  }
  return best;
}

std::int64_t realtime_to_monotonic_ns(std::int64_t realtime_ns) {
  return realtime_ns + monotonic_minus_realtime().monotonic_minus_realtime_ns;
}

}  // namespace cfrp::drivers
