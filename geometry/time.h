// Typed time. Every timestamp names its clock: the robot controller's, the camera device's, or
// the host's (CLOCK_MONOTONIC for ordering, CLOCK_REALTIME only for records people read). Ticks
// are integer nanoseconds; no double seconds in interfaces.
#pragma once

#include <chrono>
#include <cstdint>

namespace cfrp::geometry {

using Duration = std::chrono::nanoseconds;

// A clock that exists only as a label: its epoch is the device's own and unknown to the host.
template <typename Tag>
struct DeviceClockTag {
  using rep = std::int64_t;
  using period = std::nano;
  using duration = std::chrono::duration<rep, period>;
  using time_point = std::chrono::time_point<DeviceClockTag>;
  static constexpr bool is_steady = true;
};

struct ControllerTag {};
struct CameraTag {};
struct SimTag {};

using ControllerClock = DeviceClockTag<ControllerTag>;  // robot controller
using CameraClock = DeviceClockTag<CameraTag>;          // camera device
using SimClock = DeviceClockTag<SimTag>;                // the simulated world's true time
using HostClock = std::chrono::steady_clock;            // host monotonic

using ControllerTime = ControllerClock::time_point;
using CameraTime = CameraClock::time_point;
using SimTime = SimClock::time_point;
using HostTime = HostClock::time_point;

inline double to_seconds(Duration d) { return std::chrono::duration<double>(d).count(); }
inline Duration from_seconds(double s) {
  return std::chrono::duration_cast<Duration>(std::chrono::duration<double>(s));
}

}  // namespace cfrp::geometry
