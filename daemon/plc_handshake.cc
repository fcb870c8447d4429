#include "daemon/plc_handshake.h"

#include <modbus/modbus.h>

#include <algorithm>
#include <cmath>

namespace cfrp::daemon {
namespace {

bool writable(int address) {
  return address >= plc_reg::kCommand && address <= plc_reg::kRequest;
}

}  // namespace

PlcHandshake::PlcHandshake(const PlcConfig& config) : registers_(plc_reg::kCount, 0) {
  registers_[plc_reg::kIdentity] = plc_reg::kIdentityValue;
  registers_[plc_reg::kVersion] = 1;
  registers_[plc_reg::kResult] = static_cast<std::uint16_t>(PlcResult::kDone);
  server_ = std::make_unique<drivers::ModbusTcpServer>(
      config.address, config.port,
      [this](modbus_t* ctx, const std::uint8_t* q, int n) { handle(ctx, q, n); });
  server_->start();
}

PlcHandshake::~PlcHandshake() { server_->stop(); }

void PlcHandshake::handle(modbus_t* ctx, const std::uint8_t* query, int length) {
  const std::uint8_t* q = query + modbus_get_header_length(ctx);
  const int function = q[0];
  const int address = (q[1] << 8) | q[2];
  int count = 0;
  if (function == MODBUS_FC_WRITE_SINGLE_REGISTER) count = 1;
  if (function == MODBUS_FC_WRITE_MULTIPLE_REGISTERS) count = (q[3] << 8) | q[4];
  const bool in_map = address < plc_reg::kCount;
  const int last = std::min(address + count, plc_reg::kCount) - 1;
  drivers::RegisterWrite write;
  const bool lands = count > 0 && drivers::decode_register_write(ctx, query, length, plc_reg::kCount, write);
  // The write is applied before the reply: a PLC that has its reply sees it in every later read
  // and the control loop's next take_request(). The reply is sent from a copy, outside the lock:
  // a client that stops reading blocks this thread at most (the server's send timeout), never
  // the control loop.
  std::uint16_t local[plc_reg::kCount];
  {
    std::lock_guard lock(mu_);
    if (count > 0 && in_map && (!writable(address) || !writable(last))) {
      ++refused_;
      registers_[plc_reg::kRefusedWrites] = static_cast<std::uint16_t>(refused_);
      count = -1;
    } else if (lands) {
      for (int i = 0; i < write.count; ++i) {
        registers_[static_cast<std::size_t>(write.address + i)] = write.value(i);
      }
    }
    std::copy(registers_.begin(), registers_.end(), local);
  }
  if (count < 0) {
    modbus_reply_exception(ctx, query, MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
    return;
  }
  // Reads and writes to 10–12 are answered from the copy; libmodbus answers out-of-range
  // addresses and malformed requests with the exceptions Modbus defines.
  modbus_mapping_t map{};
  map.nb_registers = plc_reg::kCount;
  map.tab_registers = local;
  modbus_reply(ctx, query, length, &map);
}

std::optional<PlcRequest> PlcHandshake::take_request() {
  std::lock_guard lock(mu_);
  const std::uint16_t request = registers_[plc_reg::kRequest];
  if (request == 0 || request == taken_) return std::nullopt;
  taken_ = request;
  registers_[plc_reg::kAck] = request;
  registers_[plc_reg::kResult] = static_cast<std::uint16_t>(PlcResult::kBusy);
  registers_[plc_reg::kReason] = static_cast<std::uint16_t>(PlcReason::kNone);
  return PlcRequest{request, registers_[plc_reg::kCommand], registers_[plc_reg::kArgument]};
}

void PlcHandshake::finish(PlcResult result, PlcReason reason) {
  std::lock_guard lock(mu_);
  registers_[plc_reg::kResult] = static_cast<std::uint16_t>(result);
  registers_[plc_reg::kReason] = static_cast<std::uint16_t>(reason);
}

void PlcHandshake::set_status(const PlcStatus& s) {
  std::lock_guard lock(mu_);
  std::uint16_t* r = registers_.data();
  r[plc_reg::kState] = static_cast<std::uint16_t>(s.state);
  r[plc_reg::kFaults] = s.faults;
  r[plc_reg::kDefects] = s.defects;
  const double tenths = std::clamp(std::round(s.area_mm2 * 10.0), 0.0, 4294967295.0);
  const auto area = static_cast<std::uint32_t>(tenths);
  r[plc_reg::kAreaHigh] = static_cast<std::uint16_t>(area >> 16);
  r[plc_reg::kAreaLow] = static_cast<std::uint16_t>(area & 0xFFFF);
  r[plc_reg::kScanHigh] = static_cast<std::uint16_t>(s.scan_id >> 16);
  r[plc_reg::kScanLow] = static_cast<std::uint16_t>(s.scan_id & 0xFFFF);
  r[plc_reg::kViewsAccepted] = s.views_accepted;
}

void PlcHandshake::beat() {
  std::lock_guard lock(mu_);
  ++registers_[plc_reg::kHeartbeat];
}

int PlcHandshake::port() const { return server_->port(); }
std::uint64_t PlcHandshake::requests() const { return server_->requests(); }
std::uint64_t PlcHandshake::refused_writes() const {
  std::lock_guard lock(mu_);
  return refused_;
}

}  // namespace cfrp::daemon
