// IlluminationController over Modbus TCP (libmodbus client). Register map: holding registers,
// 16-bit, unit id 1; documented in docs/protocols.md "Illumination: Modbus TCP register map".
//
// Each call is one or two transactions bounded by response_timeout_s. A failure closes the
// connection and counts an error (timeouts also separately); the next call reconnects (no
// sooner than reconnect_backoff_s after the last failed attempt, so a dead controller costs one
// refused connect per back-off period, never a hang). Thread-compatible.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

#include "drivers/illumination.h"

namespace cfrp::drivers {

// The register map (addresses of holding registers). RO: the controller ignores writes.
namespace illumination_reg {
constexpr int kIdentity = 0;        // RO 0xC1F0
constexpr int kVersion = 1;         // RO map version, 1
constexpr int kCommand = 2;         // W: kCmd* below; reads back 0 when executed
constexpr int kLedCount = 3;        // N, 1 … 16
constexpr int kStrobeUs = 4;        // strobe duration, µs (1 … 65535)
constexpr int kStrobeDelayUs = 5;   // delay after exposure start, µs
constexpr int kFlashUsHigh = 6;     // flash duration, µs, 32-bit (high word)
constexpr int kFlashUsLow = 7;      //                              (low word)
constexpr int kStatus = 8;          // RO bit 0 armed, bit 1 flash busy, bit 2 fault
constexpr int kNextLed = 9;         // RO LED that lights the next frame
constexpr int kFramesHigh = 10;     // RO frames strobed since arming, 32-bit
constexpr int kFramesLow = 11;
constexpr int kFlashesHigh = 12;    // RO flashes since power-up, 32-bit
constexpr int kFlashesLow = 13;
constexpr int kOrder = 16;          // 16 registers: LED lit at frame slot i (i < N)
constexpr int kCount = 32;          // size of the map

constexpr std::uint16_t kIdentityValue = 0xC1F0;
constexpr std::uint16_t kCmdArm = 1;     // apply N/strobe/order, reset the frame counter, arm
constexpr std::uint16_t kCmdDisarm = 2;
constexpr std::uint16_t kCmdFlash = 3;   // fire one flash of kFlash* µs
}  // namespace illumination_reg

struct ModbusConfig {
  std::string host = "127.0.0.1";
  int port = 502;
  int unit_id = 1;
  double response_timeout_s = 0.2;
  double reconnect_backoff_s = 0.05;
};

class ModbusIllumination final : public IlluminationController {
 public:
  explicit ModbusIllumination(const ModbusConfig& config);  // does not connect yet
  ~ModbusIllumination() override;
  ModbusIllumination(const ModbusIllumination&) = delete;
  ModbusIllumination& operator=(const ModbusIllumination&) = delete;

  bool set_sequence(const LedSequence& sequence) override;
  bool set_armed(bool armed) override;
  bool flash(double duration_s) override;
  std::optional<IlluminationStatus> status() override;
  IlluminationStats stats() const override { return stats_; }

 private:
  bool ensure_connected();
  bool write(int address, const std::uint16_t* values, int count);
  bool read(int address, std::uint16_t* values, int count);
  void fail(int err);

  ModbusConfig config_;
  void* ctx_ = nullptr;  // modbus_t
  bool connected_ = false;
  bool ever_failed_ = false;
  std::chrono::steady_clock::time_point next_attempt_{};
  IlluminationStats stats_;
};

}  // namespace cfrp::drivers
