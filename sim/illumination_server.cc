#include "sim/illumination_server.h"

#include <linux/can.h>
#include <modbus/modbus.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "drivers/illumination_can.h"
#include "drivers/illumination_modbus.h"

namespace cfrp::sim {

namespace reg = drivers::illumination_reg;

int IlluminationModel::frame() {
  std::lock_guard lock(mutex_);
  if (!status_.armed) return -1;
  const int led = sequence_.led_for_frame(status_.frames);
  ++status_.frames;
  status_.next_led = sequence_.led_for_frame(status_.frames);
  return led;
}

void IlluminationModel::arm(const drivers::LedSequence& sequence) {
  std::lock_guard lock(mutex_);
  sequence_ = sequence;
  status_.armed = true;
  status_.fault = false;
  status_.frames = 0;
  status_.next_led = sequence_.led_for_frame(0);
}

void IlluminationModel::set_armed(bool armed) {
  std::lock_guard lock(mutex_);
  status_.armed = armed;
}

void IlluminationModel::set_fault(bool fault) {
  std::lock_guard lock(mutex_);
  status_.fault = fault;
}

void IlluminationModel::flash(std::uint32_t duration_us) {
  std::lock_guard lock(mutex_);
  ++status_.flashes;
  last_flash_us_ = duration_us;
}

drivers::IlluminationStatus IlluminationModel::status() const {
  std::lock_guard lock(mutex_);
  return status_;
}

drivers::LedSequence IlluminationModel::sequence() const {
  std::lock_guard lock(mutex_);
  return sequence_;
}

std::uint32_t IlluminationModel::last_flash_us() const {
  std::lock_guard lock(mutex_);
  return last_flash_us_;
}

// --- Modbus TCP -----------------------------------------------------------------------------

ModbusIlluminationServer::ModbusIlluminationServer(IlluminationModel& model, int port,
                                                   const char* address)
    : model_(model),
      registers_(reg::kCount, 0),
      server_(address, port, [this](modbus_t* ctx, const std::uint8_t* q, int n) { handle(ctx, q, n); }) {}

ModbusIlluminationServer::~ModbusIlluminationServer() { stop(); }

void ModbusIlluminationServer::start() {
  if (server_.running()) return;  // the map is the server thread's while it runs
  // A fresh map with the controller's current programme, readable as its RW registers.
  registers_.assign(reg::kCount, 0);
  const auto seq = model_.sequence();
  const auto order = seq.resolved_order();
  std::uint16_t* r = registers_.data();
  r[reg::kLedCount] = static_cast<std::uint16_t>(seq.led_count);
  r[reg::kStrobeUs] = static_cast<std::uint16_t>(std::lround(seq.strobe_s * 1e6));
  r[reg::kStrobeDelayUs] = static_cast<std::uint16_t>(std::lround(seq.strobe_delay_s * 1e6));
  for (std::size_t i = 0; i < order.size() && i < 16; ++i)
    r[reg::kOrder + i] = static_cast<std::uint16_t>(order[i]);
  publish_status();
  server_.start();
}

void ModbusIlluminationServer::stop() { server_.stop(); }

void ModbusIlluminationServer::publish_status() {
  const auto s = model_.status();
  std::uint16_t* r = registers_.data();
  r[reg::kStatus] = static_cast<std::uint16_t>((s.armed ? 1 : 0) | (s.flash_busy ? 2 : 0) |
                                               (s.fault ? 4 : 0));
  r[reg::kNextLed] = static_cast<std::uint16_t>(s.next_led);
  r[reg::kFramesHigh] = static_cast<std::uint16_t>(s.frames >> 16);
  r[reg::kFramesLow] = static_cast<std::uint16_t>(s.frames & 0xFFFF);
  r[reg::kFlashesHigh] = static_cast<std::uint16_t>(s.flashes >> 16);
  r[reg::kFlashesLow] = static_cast<std::uint16_t>(s.flashes & 0xFFFF);
  r[reg::kIdentity] = reg::kIdentityValue;
  r[reg::kVersion] = 1;
}

void ModbusIlluminationServer::execute() {
  std::uint16_t* r = registers_.data();
  const std::uint16_t cmd = r[reg::kCommand];
  r[reg::kCommand] = 0;
  if (cmd == reg::kCmdArm) {
    drivers::LedSequence seq;
    seq.led_count = r[reg::kLedCount];
    seq.strobe_s = r[reg::kStrobeUs] * 1e-6;
    seq.strobe_delay_s = r[reg::kStrobeDelayUs] * 1e-6;
    if (seq.led_count >= 1 && seq.led_count <= 16)
      seq.order.assign(r + reg::kOrder, r + reg::kOrder + seq.led_count);
    if (seq.validate().empty()) {
      model_.arm(seq);
    } else {
      model_.set_fault(true);
    }
  } else if (cmd == reg::kCmdDisarm) {
    model_.set_armed(false);
  } else if (cmd == reg::kCmdFlash) {
    model_.flash((static_cast<std::uint32_t>(r[reg::kFlashUsHigh]) << 16) | r[reg::kFlashUsLow]);
  }
}

void ModbusIlluminationServer::handle(modbus_t* ctx, const std::uint8_t* query, int rc) {
  publish_status();
  // A write takes effect before its reply leaves, so a client that got the reply sees the
  // controller in the new state: decode it into the map, execute, then let libmodbus reply (it
  // stores the same values again; the command and read-only registers are then restored).
  std::uint16_t* r = registers_.data();
  drivers::RegisterWrite write;
  if (drivers::decode_register_write(ctx, query, rc, reg::kCount, write)) {
    for (int j = 0; j < write.count; ++j) r[write.address + j] = write.value(j);
    execute();
  }
  publish_status();
  modbus_mapping_t map{};
  map.nb_registers = reg::kCount;
  map.tab_registers = r;
  modbus_reply(ctx, query, rc, &map);
  r[reg::kCommand] = 0;
  publish_status();
}

// --- CAN ---------------------------------------------------------------------------------------

CanIlluminationDevice::CanIlluminationDevice(IlluminationModel& model, int fd,
                                             std::uint32_t base_id)
    : model_(model), fd_(fd), base_(base_id), thread_([this] { run(); }) {}

CanIlluminationDevice::~CanIlluminationDevice() { stop(); }

void CanIlluminationDevice::stop() {
  running_.store(false);
  if (thread_.joinable()) thread_.join();
}

void CanIlluminationDevice::run() {
  namespace ids = drivers::can_ids;
  auto reply = [&](std::uint32_t offset, const std::uint8_t* d, int len) {
    can_frame f{};
    f.can_id = base_ + offset;
    f.can_dlc = static_cast<std::uint8_t>(len);
    std::memcpy(f.data, d, static_cast<std::size_t>(len));
    [[maybe_unused]] const ssize_t n = ::send(fd_, &f, sizeof f, MSG_NOSIGNAL | MSG_DONTWAIT);
  };
  auto ack = [&](std::uint32_t cmd, std::uint8_t result) {
    const std::uint8_t d[2] = {static_cast<std::uint8_t>(cmd), result};
    reply(ids::kAck, d, 2);
  };
  while (running_.load()) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, 50) <= 0) continue;
    can_frame f{};
    const ssize_t n = ::recv(fd_, &f, sizeof f, MSG_DONTWAIT);
    if (n == 0) return;  // peer closed
    if (n != static_cast<ssize_t>(sizeof f)) continue;
    if (f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) continue;
    const std::uint32_t id = f.can_id & CAN_SFF_MASK;
    if (id < base_ || id > base_ + ids::kStatusRequest) continue;  // not addressed to us
    const std::uint32_t cmd = id - base_;
    switch (cmd) {
      case ids::kOrder: {
        if (f.can_dlc < 2) {
          ack(cmd, 1);
          break;
        }
        const std::size_t first = f.data[0];
        if (first + (f.can_dlc - 1u) > 16) {
          ack(cmd, 1);
          break;
        }
        if (pending_order_.size() < first + (f.can_dlc - 1u))
          pending_order_.resize(first + (f.can_dlc - 1u), 0);
        for (int i = 1; i < f.can_dlc; ++i) pending_order_[first + i - 1] = f.data[i];
        ack(cmd, 0);
        break;
      }
      case ids::kArmSequence: {
        if (f.can_dlc < 5) {
          ack(cmd, 1);
          break;
        }
        drivers::LedSequence seq;
        seq.led_count = f.data[0];
        seq.strobe_s = (f.data[1] | (f.data[2] << 8)) * 1e-6;
        seq.strobe_delay_s = (f.data[3] | (f.data[4] << 8)) * 1e-6;
        if (pending_order_.size() >= static_cast<std::size_t>(seq.led_count))
          seq.order.assign(pending_order_.begin(), pending_order_.begin() + seq.led_count);
        if (!seq.validate().empty()) {
          ack(cmd, 1);
          break;
        }
        model_.arm(seq);
        pending_order_.clear();
        ack(cmd, 0);
        break;
      }
      case ids::kArm:
        if (f.can_dlc < 1) {
          ack(cmd, 1);
          break;
        }
        model_.set_armed(f.data[0] != 0);
        ack(cmd, 0);
        break;
      case ids::kFlash:
        if (f.can_dlc < 4) {
          ack(cmd, 1);
          break;
        }
        model_.flash(static_cast<std::uint32_t>(f.data[0]) | (f.data[1] << 8) |
                     (f.data[2] << 16) | (static_cast<std::uint32_t>(f.data[3]) << 24));
        ack(cmd, 0);
        break;
      case ids::kStatusRequest: {
        const auto s = model_.status();
        const std::uint8_t d[8] = {
            static_cast<std::uint8_t>((s.armed ? 1 : 0) | (s.flash_busy ? 2 : 0) |
                                      (s.fault ? 4 : 0)),
            static_cast<std::uint8_t>(s.next_led),
            static_cast<std::uint8_t>(s.frames),
            static_cast<std::uint8_t>(s.frames >> 8),
            static_cast<std::uint8_t>(s.frames >> 16),
            static_cast<std::uint8_t>(s.frames >> 24),
            static_cast<std::uint8_t>(s.flashes),
            static_cast<std::uint8_t>(s.flashes >> 8)};
        reply(ids::kStatus, d, 8);
        break;
      }
      default:
        break;
    }
  }
}

}  // namespace cfrp::sim
