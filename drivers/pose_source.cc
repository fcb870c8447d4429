#include "drivers/pose_source.h"

namespace cfrp::drivers {

void FakePoseSource::push(const PoseSample& sample) {
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(sample);
    ++stats_.packets;
  }
  queued_.notify_one();
}

std::size_t FakePoseSource::poll(std::vector<PoseSample>& out, geometry::Duration timeout) {
  std::unique_lock lock(mutex_);
  if (queue_.empty() && timeout > geometry::Duration::zero()) {
    queued_.wait_for(lock, timeout, [&] { return !queue_.empty(); });
  }
  const std::size_t n = queue_.size();
  out.insert(out.end(), queue_.begin(), queue_.end());
  queue_.clear();
  stats_.accepted += n;
  return n;
}

PoseSourceStats FakePoseSource::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

}  // namespace cfrp::drivers
