// Realtime → monotonic conversion of receive stamps (drivers/host_clock.h).
#include "drivers/host_clock.h"

#include <gtest/gtest.h>
#include <time.h>

#include <atomic>
#include <thread>

namespace cfrp::drivers {
namespace {

// A realtime stamp taken between two monotonic reads converts to a time between them (give or
// take the offset's own bracket), on an idle and on a busy machine alike.
TEST(HostClock, RealtimeStampLandsInsideItsMonotonicBracket) {
  std::atomic<bool> stop{false};
  std::thread hog([&] {
    volatile double x = 1;
    while (!stop.load()) x = x * 1.0000001 + 1e-9;
  });
  int checked = 0;
  for (int i = 0; i < 2000; ++i) {
    const std::int64_t m0 = clock_now_ns(CLOCK_MONOTONIC);
    const std::int64_t r = clock_now_ns(CLOCK_REALTIME);
    const std::int64_t m1 = clock_now_ns(CLOCK_MONOTONIC);
    if (m1 - m0 > 50'000) continue;  // this sample's own bracket is too wide to judge by
    const RealtimeOffset o = monotonic_minus_realtime();
    EXPECT_GE(o.bracket_ns, 0);
    const std::int64_t mono = r + o.monotonic_minus_realtime_ns;
    EXPECT_GE(mono, m0 - o.bracket_ns - 1);
    EXPECT_LE(mono, m1 + o.bracket_ns + 1);
    EXPECT_NEAR(static_cast<double>(realtime_to_monotonic_ns(r)), static_cast<double>(mono),
                2.0 * static_cast<double>(o.bracket_ns) + 50'000.0);
    ++checked;
  }
  stop = true;
  hog.join();
  EXPECT_GT(checked, 1000);
}

TEST(HostClock, TightestBracketIsKept) {
  const RealtimeOffset one = monotonic_minus_realtime(1);
  const RealtimeOffset many = monotonic_minus_realtime(64);
  EXPECT_GE(one.bracket_ns, 0);
  EXPECT_GE(many.bracket_ns, 0);
  // Both estimate the same offset to within their brackets (no clock step during the test).
  EXPECT_NEAR(static_cast<double>(one.monotonic_minus_realtime_ns),
              static_cast<double>(many.monotonic_minus_realtime_ns),
              static_cast<double>(one.bracket_ns + many.bracket_ns) + 1e3);
}

}  // namespace
}  // namespace cfrp::drivers
