// Receive stamps that arrive in CLOCK_REALTIME (the kernel's SO_TIMESTAMPNS, Aravis's buffer
// system timestamp) converted to the host monotonic clock (geometry::HostClock).
//
// The conversion needs the offset CLOCK_MONOTONIC − CLOCK_REALTIME. Reading the two clocks one
// after the other is biased by whatever runs between the reads: a preemption there of D makes
// every stamp converted with that offset D early. The clock models (daemon/clock_model.h) take
// receive delays as one-sided (never below the transport minimum), so one early stamp becomes
// the new lower envelope and shifts every later frame or pose by D: on a loaded cell PC that
// paired frames with a neighbour's pose. Hence the bracket: the realtime read sits between two
// monotonic reads, and the tightest of a few brackets gives the offset to within its width.
#pragma once

#include <time.h>

#include <cstdint>

namespace cfrp::drivers {

// clock_gettime(id) in ns.
std::int64_t clock_now_ns(clockid_t id);

struct RealtimeOffset {
  std::int64_t monotonic_minus_realtime_ns = 0;
  std::int64_t bracket_ns = 0;  // uncertainty: width of the tightest monotonic bracket
};

// The offset now, from the tightest of `tries` brackets (stops early below 2 µs).
RealtimeOffset monotonic_minus_realtime(int tries = 4);

// A CLOCK_REALTIME stamp (ns since the epoch) on the host monotonic clock (ns), with the offset
// read now.
std::int64_t realtime_to_monotonic_ns(std::int64_t realtime_ns);

}  // namespace cfrp::drivers
