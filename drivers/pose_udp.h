// UdpPoseSource: the robot's pose stream over UDP in one of three protocols (binary, KUKA RSI,
// ABB EGM; drivers/protocols/pose_protocols.h, docs/protocols.md).
//
// * Batch receive (recvmmsg) with kernel receive stamps (SO_TIMESTAMPNS, CLOCK_REALTIME,
//   converted to the host monotonic clock at each batch).
// * Only datagrams from the configured robot address (and port, if given) are accepted; all
//   others are counted (foreign_dropped) and dropped before decoding.
// * Sequence gaps, duplicates and reordering counted (drivers/pose_sequence.h); duplicates and
//   datagrams too old for the window are dropped, late ones delivered (the synchronizer sorts).
// * Malformed datagrams are counted and dropped; nothing on this path throws or allocates in
//   steady state.
// * RSI: every decoded controller message is answered at once with <Sen Type="..."> echoing its
//   IPOC, to the sender's address (the controller counts replies that miss the cycle).
//
// Construction throws std::runtime_error naming the address when the socket cannot be set up,
// and std::invalid_argument listing every config violation. Thread-compatible: one thread polls.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "drivers/pose_source.h"
#include "drivers/protocols/pose_protocols.h"

namespace cfrp::drivers {

struct UdpPoseSourceConfig {
  PoseProtocol protocol = PoseProtocol::kBinary;
  std::string bind_address = "0.0.0.0";
  int bind_port = 0;                        // 0: ephemeral (read back with local_port())
  std::string robot_address = "127.0.0.1";  // the only accepted sender
  int robot_port = 0;                       // 0: any port of robot_address
  int batch_size = 32;                      // datagrams per recvmmsg
  int max_datagram_bytes = 4096;            // larger datagrams are counted as truncated
  int receive_buffer_bytes = 1 << 20;       // SO_RCVBUF
  std::string rsi_sen_type = "CFRP";        // Type attribute of the RSI reply
  int rsi_cycle_ms = 4;                     // IPOC step per message (4 or 12)

  std::vector<std::string> validate() const;  // every violation, empty when valid
};

class UdpPoseSource final : public PoseSource {
 public:
  explicit UdpPoseSource(const UdpPoseSourceConfig& config);
  ~UdpPoseSource() override;
  UdpPoseSource(const UdpPoseSource&) = delete;
  UdpPoseSource& operator=(const UdpPoseSource&) = delete;

  std::size_t poll(std::vector<PoseSample>& out, geometry::Duration timeout) override;
  PoseSourceStats stats() const override;
  int local_port() const;  // the bound UDP port

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::drivers
