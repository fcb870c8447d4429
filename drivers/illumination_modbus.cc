#include "drivers/illumination_modbus.h"

#include <modbus/modbus.h>

#include <cerrno>
#include <cmath>
#include <stdexcept>

namespace cfrp::drivers {
namespace {
modbus_t* as_ctx(void* p) { return static_cast<modbus_t*>(p); }
}  // namespace

ModbusIllumination::ModbusIllumination(const ModbusConfig& config) : config_(config) {
  if (config_.port < 1 || config_.port > 65535)
    throw std::invalid_argument("modbus: port must be in [1, 65535]");
  if (!(config_.response_timeout_s > 0)) throw std::invalid_argument("modbus: timeout must be > 0");
}

ModbusIllumination::~ModbusIllumination() {
  if (ctx_) {
    modbus_close(as_ctx(ctx_));
    modbus_free(as_ctx(ctx_));
  }
}

bool ModbusIllumination::ensure_connected() {
  if (connected_) return true;
  const auto now = std::chrono::steady_clock::now();
  if (now < next_attempt_) return false;
  if (!ctx_) {
    ctx_ = modbus_new_tcp(config_.host.c_str(), config_.port);
    if (!ctx_) return false;
    const double t = config_.response_timeout_s;
    const auto sec = static_cast<std::uint32_t>(t);
    const auto usec = static_cast<std::uint32_t>(std::lround((t - sec) * 1e6));
    modbus_set_response_timeout(as_ctx(ctx_), sec, usec);  // also bounds connect()
    modbus_set_byte_timeout(as_ctx(ctx_), sec, usec);
    modbus_set_slave(as_ctx(ctx_), config_.unit_id);
  }
  if (modbus_connect(as_ctx(ctx_)) != 0) {
    modbus_close(as_ctx(ctx_));
    next_attempt_ = now + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                              std::chrono::duration<double>(config_.reconnect_backoff_s));
    return false;
  }
  connected_ = true;
  stats_.connected = true;
  if (ever_failed_) ++stats_.reconnects;
  return true;
}

void ModbusIllumination::fail(int err) {
  ++stats_.errors;
  if (err == ETIMEDOUT) ++stats_.timeouts;
  ever_failed_ = true;
  if (ctx_) modbus_close(as_ctx(ctx_));
  connected_ = false;
  stats_.connected = false;
  next_attempt_ = std::chrono::steady_clock::now();  // retry at once on the next call
}

bool ModbusIllumination::write(int address, const std::uint16_t* values, int count) {
  ++stats_.requests;
  if (!ensure_connected()) {
    ++stats_.errors;
    ever_failed_ = true;
    return false;
  }
  if (modbus_write_registers(as_ctx(ctx_), address, count, values) != count) {
    fail(errno);
    return false;
  }
  return true;
}

bool ModbusIllumination::read(int address, std::uint16_t* values, int count) {
  ++stats_.requests;
  if (!ensure_connected()) {
    ++stats_.errors;
    ever_failed_ = true;
    return false;
  }
  if (modbus_read_registers(as_ctx(ctx_), address, count, values) != count) {
    fail(errno);
    return false;
  }
  return true;
}

bool ModbusIllumination::set_sequence(const LedSequence& sequence) {
  if (!sequence.validate().empty()) return false;
  namespace r = illumination_reg;
  const auto order = sequence.resolved_order();
  std::uint16_t o[16] = {};
  for (std::size_t i = 0; i < order.size(); ++i) o[i] = static_cast<std::uint16_t>(order[i]);
  if (!write(r::kOrder, o, 16)) return false;
  const std::uint16_t params[3] = {
      static_cast<std::uint16_t>(sequence.led_count),
      static_cast<std::uint16_t>(std::lround(sequence.strobe_s * 1e6)),
      static_cast<std::uint16_t>(std::lround(sequence.strobe_delay_s * 1e6))};
  if (!write(r::kLedCount, params, 3)) return false;
  const std::uint16_t cmd = r::kCmdArm;
  return write(r::kCommand, &cmd, 1);
}

bool ModbusIllumination::set_armed(bool armed) {
  namespace r = illumination_reg;
  const std::uint16_t cmd = armed ? r::kCmdArm : r::kCmdDisarm;
  return write(r::kCommand, &cmd, 1);
}

bool ModbusIllumination::flash(double duration_s) {
  namespace r = illumination_reg;
  if (!(duration_s > 0) || duration_s > 4000.0) return false;
  const auto us = static_cast<std::uint32_t>(std::lround(duration_s * 1e6));
  const std::uint16_t d[2] = {static_cast<std::uint16_t>(us >> 16),
                              static_cast<std::uint16_t>(us & 0xFFFF)};
  if (!write(r::kFlashUsHigh, d, 2)) return false;
  const std::uint16_t cmd = r::kCmdFlash;
  return write(r::kCommand, &cmd, 1);
}

std::optional<IlluminationStatus> ModbusIllumination::status() {
  namespace r = illumination_reg;
  std::uint16_t v[r::kFlashesLow + 1] = {};
  if (!read(0, v, r::kFlashesLow + 1)) return {};
  if (v[r::kIdentity] != r::kIdentityValue) {
    ++stats_.errors;  // something else answers on this port
    return {};
  }
  IlluminationStatus s;
  s.armed = v[r::kStatus] & 1;
  s.flash_busy = v[r::kStatus] & 2;
  s.fault = v[r::kStatus] & 4;
  s.next_led = v[r::kNextLed];
  s.frames = (static_cast<std::uint32_t>(v[r::kFramesHigh]) << 16) | v[r::kFramesLow];
  s.flashes = (static_cast<std::uint32_t>(v[r::kFlashesHigh]) << 16) | v[r::kFlashesLow];
  return s;
}

}  // namespace cfrp::drivers
