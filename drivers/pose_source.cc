#include "drivers/pose_source.h"

namespace cfrp::drivers {

void FakePoseSource::push(const PoseSample& sample) {
  std::lock_guard lock(mutex_);
  queue_.push_back(sample);
  ++stats_.packets;
}

std::size_t FakePoseSource::poll(std::vector<PoseSample>& out, geometry::Duration /*timeout*/) {
  std::lock_guard lock(mutex_);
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
