#include "sim/illumination_server.h"

#include <arpa/inet.h>
#include <linux/can.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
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
    : model_(model), port_(port), address_(address) {}

ModbusIlluminationServer::~ModbusIlluminationServer() { stop(); }

void ModbusIlluminationServer::start() {
  if (running_.load()) return;
  // Listen ourselves (port 0 allowed), then hand accepted sockets to libmodbus.
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw std::runtime_error(std::string("modbus server: socket: ") + strerror(errno));
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port_));
  ::inet_pton(AF_INET, address_, &a.sin_addr);
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd, 8) != 0) {
    const std::string m = strerror(errno);
    ::close(fd);
    throw std::runtime_error("modbus server: cannot listen on " + std::string(address_) + ":" +
                             std::to_string(port_) + ": " + m);
  }
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  port_ = ntohs(a.sin_port);
  running_.store(true);
  thread_ = std::thread([this, fd] { run(fd); });
}

void ModbusIlluminationServer::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

void ModbusIlluminationServer::run(int listen_fd) {
  modbus_t* ctx = modbus_new_tcp(address_, port_);
  modbus_mapping_t* map = modbus_mapping_new(0, 0, reg::kCount, 0);
  map->tab_registers[reg::kIdentity] = reg::kIdentityValue;
  map->tab_registers[reg::kVersion] = 1;
  {  // the controller's current programme, readable as its RW registers
    const auto seq = model_.sequence();
    const auto order = seq.resolved_order();
    map->tab_registers[reg::kLedCount] = static_cast<std::uint16_t>(seq.led_count);
    map->tab_registers[reg::kStrobeUs] = static_cast<std::uint16_t>(std::lround(seq.strobe_s * 1e6));
    map->tab_registers[reg::kStrobeDelayUs] =
        static_cast<std::uint16_t>(std::lround(seq.strobe_delay_s * 1e6));
    for (std::size_t i = 0; i < order.size() && i < 16; ++i)
      map->tab_registers[reg::kOrder + i] = static_cast<std::uint16_t>(order[i]);
  }
  const int header = modbus_get_header_length(ctx);
  std::vector<int> clients;
  std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];

  auto publish_status = [&] {
    const auto s = model_.status();
    std::uint16_t* r = map->tab_registers;
    r[reg::kStatus] = static_cast<std::uint16_t>((s.armed ? 1 : 0) | (s.flash_busy ? 2 : 0) |
                                                 (s.fault ? 4 : 0));
    r[reg::kNextLed] = static_cast<std::uint16_t>(s.next_led);
    r[reg::kFramesHigh] = static_cast<std::uint16_t>(s.frames >> 16);
    r[reg::kFramesLow] = static_cast<std::uint16_t>(s.frames & 0xFFFF);
    r[reg::kFlashesHigh] = static_cast<std::uint16_t>(s.flashes >> 16);
    r[reg::kFlashesLow] = static_cast<std::uint16_t>(s.flashes & 0xFFFF);
    r[reg::kIdentity] = reg::kIdentityValue;
    r[reg::kVersion] = 1;
  };
  auto execute = [&] {
    std::uint16_t* r = map->tab_registers;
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
  };

  while (running_.load()) {
    std::vector<pollfd> fds;
    fds.push_back({listen_fd, POLLIN, 0});
    for (int c : clients) fds.push_back({c, POLLIN, 0});
    if (::poll(fds.data(), fds.size(), 50) <= 0) continue;
    if (fds[0].revents & POLLIN) {
      const int c = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
      if (c >= 0) clients.push_back(c);
    }
    for (std::size_t i = 1; i < fds.size(); ++i) {
      if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const int c = fds[i].fd;
      modbus_set_socket(ctx, c);
      const int rc = modbus_receive(ctx, query);
      if (rc > 0) {
        requests_.fetch_add(1);
        publish_status();
        // A write takes effect before its reply leaves, so a client that got the reply sees the
        // controller in the new state: decode it into the map, execute, then let libmodbus
        // reply (it stores the same values again; the command and read-only registers are then
        // restored).
        const std::uint8_t* q = query + header;
        const int addr = (q[1] << 8) | q[2];
        if (q[0] == MODBUS_FC_WRITE_SINGLE_REGISTER && addr < reg::kCount) {
          map->tab_registers[addr] = static_cast<std::uint16_t>((q[3] << 8) | q[4]);
          execute();
        } else if (q[0] == MODBUS_FC_WRITE_MULTIPLE_REGISTERS) {
          const int n = (q[3] << 8) | q[4];
          if (n >= 1 && addr + n <= reg::kCount && rc >= header + 6 + 2 * n) {
            for (int j = 0; j < n; ++j)
              map->tab_registers[addr + j] =
                  static_cast<std::uint16_t>((q[6 + 2 * j] << 8) | q[7 + 2 * j]);
            execute();
          }
        }
        publish_status();
        modbus_reply(ctx, query, rc, map);
        map->tab_registers[reg::kCommand] = 0;
        publish_status();
      } else if (rc == -1) {
        ::close(c);
        for (auto& x : clients)
          if (x == c) x = -1;
      }
    }
    std::erase(clients, -1);
  }
  for (int c : clients) ::close(c);
  ::close(listen_fd);
  modbus_set_socket(ctx, -1);
  modbus_mapping_free(map);
  modbus_free(ctx);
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
