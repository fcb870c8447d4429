#include "daemon/clock_model.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace cfrp::daemon {

std::vector<std::string> ClockModelConfig::validate(const std::string& prefix) const {
  std::vector<std::string> p;
  if (window <= geometry::Duration::zero()) p.push_back(prefix + "window must be > 0");
  if (fixed_latency < geometry::Duration::zero())
    p.push_back(prefix + "fixed_latency must be >= 0");
  if (min_samples < 2) p.push_back(prefix + "min_samples must be >= 2");
  if (capacity < min_samples) p.push_back(prefix + "capacity must be >= min_samples");
  if (!(max_drift_ppm >= 0 && max_drift_ppm < 1e5))
    p.push_back(prefix + "max_drift_ppm must be in [0, 1e5)");
  return p;
}

ClockModel::ClockModel(const ClockModelConfig& config)
    : config_(config),
      ring_(static_cast<std::size_t>(std::max(config.capacity, 2))),
      hull_(static_cast<std::size_t>(std::max(config.capacity, 2))) {}

void ClockModel::add(std::int64_t device_ns, geometry::HostTime host_receive) {
  const std::int64_t host_ns = host_receive.time_since_epoch().count();
  if (!have_ref_) {
    have_ref_ = true;
    device0_ = device_ns;
    y0_ns_ = host_ns - device_ns;
  } else if (device_ns <= last_device_) {
    ++stats_.out_of_order;
    return;
  }
  last_device_ = device_ns;
  const Point p{static_cast<double>(device_ns - device0_) * 1e-9,
                static_cast<double>(host_ns - device_ns - y0_ns_) * 1e-9};
  if (size_ == ring_.size()) {
    head_ = (head_ + 1) % ring_.size();
    --size_;
  }
  ring_[(head_ + size_) % ring_.size()] = p;
  ++size_;
  const double window_s = geometry::to_seconds(config_.window);
  while (size_ > 2 && p.x - ring_[head_].x > window_s) {
    head_ = (head_ + 1) % ring_.size();
    --size_;
  }
  ++stats_.samples;
  refit();
  ready_ = size_ >= static_cast<std::size_t>(config_.min_samples);
}

void ClockModel::refit() {
  // Lower convex hull (Andrew's monotone chain; the points are sorted by x already).
  std::size_t h = 0;
  double sum_x = 0;
  for (std::size_t k = 0; k < size_; ++k) {
    const Point& p = ring_[(head_ + k) % ring_.size()];
    sum_x += p.x;
    while (h >= 2) {
      const Point& o = hull_[h - 2];
      const Point& a = hull_[h - 1];
      const double cross = (a.x - o.x) * (p.y - o.y) - (a.y - o.y) * (p.x - o.x);
      if (cross > 0) break;  // left turn: keep
      --h;
    }
    hull_[h++] = p;
  }
  const double mean_x = sum_x / static_cast<double>(size_);
  double b = 0;
  if (h >= 2) {
    std::size_t e = 0;
    while (e + 2 < h && hull_[e + 1].x < mean_x) ++e;
    b = (hull_[e + 1].y - hull_[e].y) / (hull_[e + 1].x - hull_[e].x);
  }
  const double max_b = config_.max_drift_ppm * 1e-6;
  if (std::abs(b) > max_b) {
    b = std::clamp(b, -max_b, max_b);
    ++stats_.drift_clamped;
  }
  // Highest line of slope b below every sample (for the unclamped hull edge this is the edge).
  double a = std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k < h; ++k) a = std::min(a, hull_[k].y - b * hull_[k].x);
  a_ = a;
  b_ = b;
}

geometry::HostTime ClockModel::to_host(std::int64_t device_ns) const {
  const double x = static_cast<double>(device_ns - device0_) * 1e-9;
  const double y_ns = (a_ + b_ * x) * 1e9;
  const std::int64_t host_ns =
      device_ns + y0_ns_ + std::llround(y_ns) - config_.fixed_latency.count();
  return geometry::HostTime(geometry::Duration(host_ns));
}

std::int64_t ClockModel::to_device(geometry::HostTime host) const {
  // host = d + y0 + 1e9·(a + b·(d − d0)·1e-9) − L  ⇒  d − d0 = (host + L − y0 − d0 − 1e9·a) / (1 +
  // b)
  const std::int64_t rhs =
      host.time_since_epoch().count() + config_.fixed_latency.count() - y0_ns_ - device0_;
  const double dx_ns = (static_cast<double>(rhs) - a_ * 1e9) / (1.0 + b_);
  return device0_ + std::llround(dx_ns);
}

ClockModelStats ClockModel::stats() const {
  ClockModelStats s = stats_;
  s.ready = ready_;
  s.drift_ppm = b_ * 1e6;
  const double x = static_cast<double>(last_device_ - device0_) * 1e-9;
  s.offset_s = (static_cast<double>(y0_ns_) + (a_ + b_ * x) * 1e9 -
                static_cast<double>(config_.fixed_latency.count())) *
               1e-9;
  return s;
}

}  // namespace cfrp::daemon
