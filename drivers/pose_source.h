// Robot pose stream: what a pose source delivers and the interface every source implements.
//
// A PoseSample is one reported flange pose with two stamps: the controller's own time (from the
// packet, the controller's clock) and the host's kernel receive time (CLOCK_MONOTONIC). The
// controller clock is unrelated to the host clock (unknown offset and drift); the synchronizer
// (daemon/synchronizer.h) estimates the relation. Units: metres, radians inside.
//
// Implementations: UdpPoseSource (drivers/pose_udp.h; binary, KUKA RSI, ABB EGM) and
// FakePoseSource below (in-memory, for unit tests).
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <mutex>
#include <vector>

#include "geometry/pose.h"
#include "geometry/time.h"

namespace cfrp::drivers {

struct PoseSample {
  geometry::Pose3 T_base_flange = geometry::Pose3::Identity();
  geometry::ControllerTime controller_time{};  // controller clock, from the packet
  geometry::HostTime host_receive_time{};      // kernel receive stamp, host monotonic clock
  std::uint64_t seq = 0;     // protocol sequence (binary seq, RSI IPOC, EGM seqno)
  std::uint32_t status = 0;  // protocol status bits (binary stream), else 0
};

// Counters of a pose source. Monotonic since construction.
struct PoseSourceStats {
  std::uint64_t packets = 0;              // datagrams received (all sources)
  std::uint64_t accepted = 0;             // samples delivered
  std::uint64_t foreign_dropped = 0;      // from an address other than the configured robot
  std::uint64_t malformed = 0;            // failed to decode (counted, dropped)
  std::uint64_t truncated = 0;            // datagram larger than the receive buffer
  std::uint64_t invalid_status = 0;       // decoded, but the pose-valid status bit was clear
  std::uint64_t duplicates = 0;           // same sequence seen again (dropped)
  std::uint64_t reordered = 0;            // arrived after a later sequence (delivered)
  std::uint64_t too_old = 0;              // older than the reorder window (dropped)
  std::uint64_t missing = 0;              // sequence numbers never seen (gaps minus late arrivals)
  std::uint64_t sessions = 0;             // session starts (first packet, EGM seqno 0, big jumps)
  std::uint64_t replies_sent = 0;         // RSI: <Sen> echoes sent
  std::uint64_t reply_errors = 0;         // RSI: sendto failures
  std::uint64_t no_kernel_timestamp = 0;  // fell back to a user-space receive time
  std::uint64_t batches = 0;              // recvmmsg calls that returned data
};

// A source of robot poses. Thread-compatible: one thread calls poll(); stats() may be called from
// the same thread.
class PoseSource {
 public:
  virtual ~PoseSource() = default;
  // Waits up to `timeout` for samples and appends every available one to `out` (in arrival
  // order). Returns the number appended (0 on timeout). Never throws on bad input: drops + counts.
  virtual std::size_t poll(std::vector<PoseSample>& out, geometry::Duration timeout) = 0;
  virtual PoseSourceStats stats() const = 0;
};

// In-memory source for tests and in-process runs: push() samples (from any thread), poll()
// hands them out, waiting up to its timeout while none is queued (as the UDP source blocks in
// its receive: a caller's poll loop does not spin).
class FakePoseSource final : public PoseSource {
 public:
  void push(const PoseSample& sample);
  std::size_t poll(std::vector<PoseSample>& out, geometry::Duration timeout) override;
  PoseSourceStats stats() const override;

 private:
  mutable std::mutex mutex_;
  std::condition_variable queued_;
  std::deque<PoseSample> queue_;
  PoseSourceStats stats_;
};

}  // namespace cfrp::drivers
