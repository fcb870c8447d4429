#include "drivers/pose_sequence.h"

#include <algorithm>

namespace cfrp::drivers {

SequenceTracker::SequenceTracker(std::uint64_t step, std::uint64_t max_jump)
    : step_(std::max<std::uint64_t>(step, 1)), max_jump_(max_jump) {}

SequenceVerdict SequenceTracker::observe(std::uint64_t seq, bool force_new_session) {
  // Index in steps from the session base, rounded (an IPOC not on the step grid still counts).
  const auto index_of = [this](std::uint64_t s) {
    const double d = static_cast<double>(static_cast<std::int64_t>(s - base_));
    return static_cast<std::int64_t>(d / static_cast<double>(step_) + (d >= 0 ? 0.5 : -0.5));
  };
  std::int64_t index = started_ ? index_of(seq) : 0;
  const auto jump = static_cast<std::uint64_t>(index > newest_ ? index - newest_ : newest_ - index);
  if (!started_ || force_new_session || jump > max_jump_) {
    started_ = true;
    base_ = seq;
    newest_ = 0;
    window_ = 1;
    ++sessions_;
    return SequenceVerdict::kNewSession;
  }
  if (index > newest_) {
    const std::int64_t d = index - newest_;
    missing_ += static_cast<std::uint64_t>(d - 1);
    window_ = d >= 64 ? 1 : (window_ << d) | 1;
    newest_ = index;
    return SequenceVerdict::kInOrder;
  }
  const std::int64_t back = newest_ - index;
  if (back >= 64) {
    ++too_old_;
    return SequenceVerdict::kTooOld;
  }
  const std::uint64_t bit = std::uint64_t{1} << back;
  if (window_ & bit) {
    ++duplicates_;
    return SequenceVerdict::kDuplicate;
  }
  window_ |= bit;
  if (missing_ > 0) --missing_;
  ++reordered_;
  return SequenceVerdict::kReordered;
}

}  // namespace cfrp::drivers
