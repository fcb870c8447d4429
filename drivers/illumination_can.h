// IlluminationController over CAN: the protocol runs on any file descriptor that carries one
// `struct can_frame` per read/write (a SocketCAN CAN_RAW socket, or a SOCK_SEQPACKET socketpair in
// tests). CAN-id map (11-bit ids, base configurable): docs/protocols.md "Illumination: CAN id map".
//
// Every command is answered by the controller (ACK or STATUS frame); the client waits at most
// response_timeout_s, ignoring (and counting) frames with other ids. Thread-compatible; the
// descriptor is borrowed (not closed).
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "drivers/illumination.h"

namespace cfrp::drivers {

namespace can_ids {
constexpr std::uint32_t kDefaultBase = 0x300;
// Host → controller (offsets from base).
constexpr std::uint32_t kArmSequence = 0x00;  // [N, strobe_us LE16, delay_us LE16]: apply, arm
constexpr std::uint32_t kOrder = 0x01;        // [first slot, LED, LED, …] up to 7 slots
constexpr std::uint32_t kArm = 0x02;          // [1 arm | 0 disarm]
constexpr std::uint32_t kFlash = 0x03;        // [duration_us LE32]
constexpr std::uint32_t kStatusRequest = 0x04;  // no data
// Controller → host.
constexpr std::uint32_t kAck = 0x80;     // [command offset, result: 0 ok, 1 bad arguments]
constexpr std::uint32_t kStatus = 0x81;  // [flags, next LED, frames LE32, flashes LE16]
}  // namespace can_ids

struct CanConfig {
  std::uint32_t base_id = can_ids::kDefaultBase;  // base + 0x81 must stay ≤ 0x7FF
  double response_timeout_s = 0.1;
};

class CanIllumination final : public IlluminationController {
 public:
  CanIllumination(int fd, const CanConfig& config = {});
  bool set_sequence(const LedSequence& sequence) override;
  bool set_armed(bool armed) override;
  bool flash(double duration_s) override;
  std::optional<IlluminationStatus> status() override;
  IlluminationStats stats() const override { return stats_; }
  std::uint64_t ignored_frames() const { return ignored_; }

 private:
  bool command(std::uint32_t offset, const std::uint8_t* data, int len);
  bool send(std::uint32_t offset, const std::uint8_t* data, int len);
  // Waits for a reply with id base + reply_offset (ACK: for command `cmd`); fills `payload`.
  bool await(std::uint32_t reply_offset, int cmd, std::uint8_t (&payload)[8]);

  int fd_;
  CanConfig config_;
  IlluminationStats stats_;
  std::uint64_t ignored_ = 0;
};

// Opens and binds a CAN_RAW socket on `interface` (e.g. "can0", "vcan0"). Throws
// std::system_error carrying errno (EAFNOSUPPORT: the kernel has no CAN support; ENODEV: no such
// interface).
int open_can_socket(const std::string& interface);

// A CanIllumination that owns its descriptor and closes it when destroyed: adopt_… takes an open
// one (a socketpair in tests), open_… opens a CAN_RAW socket on `interface` (throws like
// open_can_socket).
std::unique_ptr<IlluminationController> adopt_can_illumination(int fd, const CanConfig& config = {});
std::unique_ptr<IlluminationController> open_can_illumination(const std::string& interface,
                                                              const CanConfig& config = {});

}  // namespace cfrp::drivers
