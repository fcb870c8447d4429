// Sequence bookkeeping of a pose stream: gaps, duplicates and reordering, with a sliding window
// of the last 64 sequence indices (the anti-replay window of IPsec, RFC 4303 §3.4.3).
//
// Sequences advance by `step` per message (1 for the binary stream and EGM seqno, the cycle in ms
// for the KUKA IPOC). A jump larger than `max_jump` steps either way starts a new session (a
// controller restart), as does force_new_session (EGM seqno 0). Thread-compatible.
#pragma once

#include <cstdint>

namespace cfrp::drivers {

enum class SequenceVerdict {
  kInOrder,     // newer than anything seen (possibly after a gap)
  kNewSession,  // first message of a session
  kReordered,   // older than the newest, not seen before: deliver
  kDuplicate,   // seen before: drop
  kTooOld,      // older than the window: drop
};

class SequenceTracker {
 public:
  explicit SequenceTracker(std::uint64_t step = 1, std::uint64_t max_jump = 100000);
  SequenceVerdict observe(std::uint64_t seq, bool force_new_session = false);

  std::uint64_t missing() const { return missing_; }  // gaps not (yet) filled by late arrivals
  std::uint64_t duplicates() const { return duplicates_; }
  std::uint64_t reordered() const { return reordered_; }
  std::uint64_t too_old() const { return too_old_; }
  std::uint64_t sessions() const { return sessions_; }

 private:
  std::uint64_t step_, max_jump_;
  bool started_ = false;
  std::uint64_t base_ = 0;    // sequence of the session's first message
  std::int64_t newest_ = 0;   // index (in steps from base_) of the newest message
  std::uint64_t window_ = 0;  // bit k: index newest_ - k seen
  std::uint64_t missing_ = 0, duplicates_ = 0, reordered_ = 0, too_old_ = 0, sessions_ = 0;
};

}  // namespace cfrp::drivers
