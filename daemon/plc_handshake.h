// The PLC handshake over Modbus TCP (docs/protocols.md, "PLC handshake"): the daemon serves a
// register map that the cell's PLC writes commands into (START_SCAN of a part by its number,
// STOP_SCAN, THERMO_IN_POSITION of a viewpoint) and reads the daemon's state and the result of
// its last command from. The service carries the commands out with the same code as the DDS
// commands (daemon/service.cc).
//
// A command: the PLC writes `command` and `argument`, then a new `request` number (any value
// other than the last one and 0; one FC16 write of registers 10–12 does all three). The daemon
// takes it at its next control-loop pass (≤ 50 ms): `ack` = the request, `result` = busy; then
// `result` = done or rejected (with `reason`). A THERMO_IN_POSITION stays busy until the IR
// sequence has been recorded and processed, so the robot may move on when it reads done. Writes
// to the read-only registers are refused with exception 2 (illegal data address) and counted.
//
// Threading: thread-safe; the Modbus server runs on a thread of its own.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "drivers/modbus_server.h"

namespace cfrp::daemon {

namespace plc_reg {  // holding registers, function codes 3, 6 and 16
constexpr int kIdentity = 0;       // RO 0xC1F2
constexpr int kVersion = 1;        // RO 1
constexpr int kHeartbeat = 2;      // RO +1 per second while the control loop runs (wraps)
constexpr int kState = 3;          // RO PlcState
constexpr int kFaults = 4;         // RO bit 0 camera, bit 1 IR camera not connected; bit 2 config
constexpr int kCommand = 10;       // RW PlcCommand
constexpr int kArgument = 11;      // RW part number (from 1, the [[part]] order) / viewpoint
constexpr int kRequest = 12;       // RW a new value issues the command
constexpr int kAck = 20;           // RO the request taken last
constexpr int kResult = 21;        // RO PlcResult of that request
constexpr int kReason = 22;        // RO PlcReason of a rejection
constexpr int kDefects = 23;       // RO defect regions of the last thermography view
constexpr int kAreaHigh = 24;      // RO their area, 0.1 mm², 32-bit (high word first)
constexpr int kAreaLow = 25;
constexpr int kScanHigh = 26;      // RO the open scan's store id, 32-bit (0: none)
constexpr int kScanLow = 27;
constexpr int kViewsAccepted = 28; // RO thermography views accepted since the daemon started
constexpr int kRefusedWrites = 29; // RO writes refused (read-only registers), wraps
constexpr int kCount = 30;
constexpr std::uint16_t kIdentityValue = 0xC1F2;
// A 32-bit value from its two registers (high word first).
constexpr std::uint32_t join(std::uint16_t high, std::uint16_t low) {
  return (static_cast<std::uint32_t>(high) << 16) | low;
}
}  // namespace plc_reg

enum class PlcCommand : std::uint16_t { kStartScan = 1, kStopScan = 2, kThermoInPosition = 3 };
enum class PlcState : std::uint16_t { kIdle = 0, kScanning = 1, kThermoScan = 2, kThermoBusy = 3 };
enum class PlcResult : std::uint16_t { kBusy = 0, kDone = 1, kRejected = 2 };
enum class PlcReason : std::uint16_t {
  kNone = 0,
  kUnknownCommand = 1,   // not a PlcCommand
  kUnknownPart = 2,      // no [[part]] with that number
  kRefused = 3,          // not possible now (a scan is open, no thermography scan open, ...)
  kViewRejected = 4,     // the IR sequence was rejected (the reason is in the status message)
  kNoThermography = 5,   // the daemon has no [thermo] section
};

struct PlcConfig {
  bool enabled = false;
  std::string address = "0.0.0.0";  // IPv4 address to listen on
  // Not Modbus's 502: the shipped unit runs without CAP_NET_BIND_SERVICE (docs/config.md).
  int port = 1502;                  // 0: the kernel picks one (tests)
};

struct PlcRequest {
  std::uint16_t request = 0;
  std::uint16_t command = 0;  // PlcCommand, unchecked
  std::uint16_t argument = 0;
};

// What the PLC reads besides the handshake.
struct PlcStatus {
  PlcState state = PlcState::kIdle;
  std::uint16_t faults = 0;
  std::uint16_t defects = 0;
  double area_mm2 = 0;
  std::uint32_t scan_id = 0;
  std::uint16_t views_accepted = 0;
};

class PlcHandshake {
 public:
  // Listens on config.address:port; throws std::runtime_error if it cannot.
  explicit PlcHandshake(const PlcConfig& config);
  ~PlcHandshake();
  PlcHandshake(const PlcHandshake&) = delete;
  PlcHandshake& operator=(const PlcHandshake&) = delete;

  // The request the PLC issued since the last call (a request number other than 0 and the last
  // one taken), now taken: ack = its number, result = busy, reason = none.
  std::optional<PlcRequest> take_request();
  // The outcome of the request taken last.
  void finish(PlcResult result, PlcReason reason = PlcReason::kNone);
  void set_status(const PlcStatus& status);
  void beat();  // heartbeat + 1

  int port() const;
  std::uint64_t requests() const;        // Modbus requests served
  std::uint64_t refused_writes() const;  // writes to read-only registers

 private:
  void handle(modbus_t* ctx, const std::uint8_t* query, int length);
  mutable std::mutex mu_;
  std::vector<std::uint16_t> registers_;
  std::uint16_t taken_ = 0;
  std::uint64_t refused_ = 0;
  std::unique_ptr<drivers::ModbusTcpServer> server_;
};

}  // namespace cfrp::daemon
