// ClockModel: maps a device's clock (robot controller, camera) to the host monotonic clock,
// estimated online from (device time of an event, host receive time of it) pairs.
//
// The receive delay is one-sided (never less than the transport minimum), so the estimate is the
// lower envelope, not a mean: over a sliding window of samples x = device time, y = host − device,
// the line y = a + b·x below every sample that minimises Σ(y − a − b·x) (the linear programme of
// the convex-hull clock estimators, e.g. Moon, Skelly & Towsley, "Estimation and removal of clock
// skew from network delay measurements", INFOCOM 1999). Its solution is the edge of the points'
// lower convex hull that spans the mean x; receive jitter only lifts points above it. b is the
// drift (clamped to ±max_drift_ppm), a the offset. The known fixed transport latency (a
// calibration value: unobservable from the stream) is subtracted:
//   host(event) = device + a + b·(device − device₀) − fixed_latency.
//
// Samples must arrive in device-time order; older ones are ignored (counted). Fixed capacity, no
// allocation after construction. Thread-compatible.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "geometry/time.h"

namespace cfrp::daemon {

struct ClockModelConfig {
  geometry::Duration window = std::chrono::seconds(10);  // samples older than this are forgotten
  geometry::Duration fixed_latency{0};  // minimum transport delay, event → host receive
  int min_samples = 50;                 // not ready before this many samples
  int capacity = 4096;                  // at most this many samples in the window
  double max_drift_ppm = 500;           // fitted drift is clamped to ±this

  std::vector<std::string> validate(const std::string& prefix) const;
};

struct ClockModelStats {
  std::uint64_t samples = 0;        // accepted observations
  std::uint64_t out_of_order = 0;   // ignored (device time not after the previous one)
  std::uint64_t drift_clamped = 0;  // fits whose drift hit the clamp
  bool ready = false;
  double offset_s = 0;  // host − device at the newest sample's device time (latency removed)
  double drift_ppm = 0;
};

class ClockModel {
 public:
  explicit ClockModel(const ClockModelConfig& config);

  void add(std::int64_t device_ns, geometry::HostTime host_receive);
  bool ready() const { return ready_; }
  // Host time of an event at device time `device_ns` (valid once ready()).
  geometry::HostTime to_host(std::int64_t device_ns) const;
  // Device time at host time `host` (inverse of to_host).
  std::int64_t to_device(geometry::HostTime host) const;
  ClockModelStats stats() const;

 private:
  void refit();
  struct Point {
    double x, y;  // x: device − device₀ (s); y: host − device − y₀ (s)
  };
  ClockModelConfig config_;
  std::vector<Point> ring_;  // circular, capacity config_.capacity
  std::size_t head_ = 0, size_ = 0;
  std::vector<Point> hull_;  // scratch
  bool have_ref_ = false;
  std::int64_t device0_ = 0, y0_ns_ = 0, last_device_ = 0;
  double a_ = 0, b_ = 0;  // fit: y = a + b x
  bool ready_ = false;
  ClockModelStats stats_;
};

}  // namespace cfrp::daemon
