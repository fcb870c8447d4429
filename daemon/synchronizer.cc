#include "daemon/synchronizer.h"

#include <stdexcept>
#include <utility>

namespace cfrp::daemon {
namespace {

std::int64_t ns(geometry::ControllerTime t) { return t.time_since_epoch().count(); }

}  // namespace

std::vector<std::string> SynchronizerConfig::validate() const {
  std::vector<std::string> p;
  if (pose_capacity < 2) p.push_back("pose_capacity must be >= 2");
  if (max_pending < 1) p.push_back("max_pending must be >= 1");
  if (max_pose_gap <= geometry::Duration::zero()) p.push_back("max_pose_gap must be > 0");
  if (max_wait < geometry::Duration::zero()) p.push_back("max_wait must be >= 0");
  for (auto& s : pose_clock.validate("pose_clock.")) p.push_back(s);
  for (auto& s : camera_clock.validate("camera_clock.")) p.push_back(s);
  return p;
}

const char* to_string(FrameOutcome o) {
  switch (o) {
    case FrameOutcome::kPaired:
      return "paired";
    case FrameOutcome::kPoseGap:
      return "pose_gap";
    case FrameOutcome::kTooOld:
      return "too_old";
    case FrameOutcome::kTimeout:
      return "timeout";
    case FrameOutcome::kClockNotReady:
      return "clock_not_ready";
  }
  return "?";
}

namespace {
const SynchronizerConfig& validated(const SynchronizerConfig& c) {
  const auto problems = c.validate();
  if (!problems.empty()) {
    std::string msg = "invalid synchronizer config:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
  return c;
}
}  // namespace

Synchronizer::Synchronizer(const SynchronizerConfig& config)
    : config_(validated(config)),
      pose_clock_(config.pose_clock),
      camera_clock_(config.camera_clock),
      poses_(static_cast<std::size_t>(config.pose_capacity)),
      pending_(static_cast<std::size_t>(config.max_pending)) {}

void Synchronizer::add_pose(const drivers::PoseSample& pose) {
  ++stats_.poses;
  pose_clock_.add(ns(pose.controller_time), pose.host_receive_time);
  if (pose_count_ == poses_.size()) {
    pose_head_ = (pose_head_ + 1) % poses_.size();
    --pose_count_;
    ++stats_.poses_overwritten;
  }
  std::size_t i = pose_count_++;
  pose_at(i) = pose;
  if (i > 0 && pose_at(i - 1).controller_time > pose.controller_time) ++stats_.poses_late;
  while (i > 0 && pose_at(i - 1).controller_time > pose_at(i).controller_time) {
    std::swap(pose_at(i - 1), pose_at(i));
    --i;
  }
  if (i > 0 && pose_at(i - 1).controller_time == pose_at(i).controller_time) {
    for (std::size_t k = i; k + 1 < pose_count_; ++k) pose_at(k) = pose_at(k + 1);
    --pose_count_;
    ++stats_.poses_duplicate;
  }
}

bool Synchronizer::add_frame(const FrameStamp& frame) {
  ++stats_.frames;
  camera_clock_.add((frame.exposure_start + frame.exposure).time_since_epoch().count(),
                    frame.host_receive_time);
  if (pending_count_ == pending_.size()) {
    ++stats_.dropped_queue_full;
    return false;
  }
  pending_[(pending_head_ + pending_count_) % pending_.size()] = frame;
  ++pending_count_;
  return true;
}

Synchronizer::Resolve Synchronizer::resolve(const FrameStamp& f, geometry::HostTime now,
                                            SyncedFrame& out) {
  out = SyncedFrame{};
  out.frame = f;
  if (!pose_clock_.ready() || !camera_clock_.ready()) {
    out.outcome = FrameOutcome::kClockNotReady;
    return Resolve::kDone;
  }
  const std::int64_t mid_cam = (f.exposure_start + f.exposure / 2).time_since_epoch().count();
  out.exposure_mid_host = camera_clock_.to_host(mid_cam);
  const std::int64_t t = pose_clock_.to_device(out.exposure_mid_host);
  out.exposure_mid_controller = geometry::ControllerTime(geometry::Duration(t));
  // First pose at or after t (binary search over the sorted ring).
  std::size_t lo = 0, hi = pose_count_;
  while (lo < hi) {
    const std::size_t m = (lo + hi) / 2;
    if (ns(pose_at(m).controller_time) < t)
      lo = m + 1;
    else
      hi = m;
  }
  if (lo == pose_count_) {  // no later pose yet
    if (now - f.host_receive_time > config_.max_wait) {
      out.outcome = FrameOutcome::kTimeout;
      return Resolve::kDone;
    }
    return Resolve::kWait;
  }
  const drivers::PoseSample& p1 = pose_at(lo);
  if (ns(p1.controller_time) == t) {
    out.outcome = FrameOutcome::kPaired;
    out.T_base_flange = p1.T_base_flange;
    return Resolve::kDone;
  }
  if (lo == 0) {
    out.outcome = FrameOutcome::kTooOld;
    return Resolve::kDone;
  }
  const drivers::PoseSample& p0 = pose_at(lo - 1);
  out.bracket = p1.controller_time - p0.controller_time;
  if (out.bracket > config_.max_pose_gap) {
    out.outcome = FrameOutcome::kPoseGap;
    return Resolve::kDone;
  }
  const double s =
      static_cast<double>(t - ns(p0.controller_time)) / static_cast<double>(out.bracket.count());
  out.T_base_flange = geometry::interpolate(p0.T_base_flange, p1.T_base_flange, s);
  out.outcome = FrameOutcome::kPaired;
  return Resolve::kDone;
}

std::size_t Synchronizer::collect(geometry::HostTime now, std::vector<SyncedFrame>& out) {
  std::size_t n = 0;
  while (pending_count_ > 0) {
    SyncedFrame r;
    if (resolve(pending_[pending_head_], now, r) == Resolve::kWait) break;
    pending_head_ = (pending_head_ + 1) % pending_.size();
    --pending_count_;
    switch (r.outcome) {
      case FrameOutcome::kPaired:
        ++stats_.paired;
        break;
      case FrameOutcome::kPoseGap:
        ++stats_.dropped_pose_gap;
        break;
      case FrameOutcome::kTooOld:
        ++stats_.dropped_too_old;
        break;
      case FrameOutcome::kTimeout:
        ++stats_.dropped_timeout;
        break;
      case FrameOutcome::kClockNotReady:
        ++stats_.dropped_clock_not_ready;
        break;
    }
    out.push_back(r);
    ++n;
  }
  return n;
}

SynchronizerStats Synchronizer::stats() const {
  SynchronizerStats s = stats_;
  s.pending = pending_count_;
  s.pose_clock = pose_clock_.stats();
  s.camera_clock = camera_clock_.stats();
  return s;
}

}  // namespace cfrp::daemon
