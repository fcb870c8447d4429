#include "drivers/illumination_can.h"

#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <system_error>

namespace cfrp::drivers {

CanIllumination::CanIllumination(int fd, const CanConfig& config) : fd_(fd), config_(config) {
  if (fd < 0) throw std::invalid_argument("CanIllumination: invalid file descriptor");
  if (config_.base_id + can_ids::kStatus > CAN_SFF_MASK)
    throw std::invalid_argument("CanIllumination: base id leaves the 11-bit range");
  stats_.connected = true;
}

bool CanIllumination::send(std::uint32_t offset, const std::uint8_t* data, int len) {
  can_frame f{};
  f.can_id = config_.base_id + offset;
  f.can_dlc = static_cast<std::uint8_t>(len);
  if (len > 0) std::memcpy(f.data, data, static_cast<std::size_t>(len));
  const ssize_t n = ::send(fd_, &f, sizeof f, MSG_NOSIGNAL | MSG_DONTWAIT);
  return n == static_cast<ssize_t>(sizeof f);
}

bool CanIllumination::await(std::uint32_t reply_offset, int cmd, std::uint8_t (&payload)[8]) {
  using Clock = std::chrono::steady_clock;
  const auto deadline =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(config_.response_timeout_s));
  for (;;) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
    if (left <= 0) {
      ++stats_.timeouts;
      return false;
    }
    pollfd p{fd_, POLLIN, 0};
    const int r = ::poll(&p, 1, static_cast<int>(left));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) continue;  // re-check the deadline
    if (p.revents & (POLLERR | POLLHUP | POLLNVAL) && !(p.revents & POLLIN)) return false;
    can_frame f{};
    const ssize_t n = ::recv(fd_, &f, sizeof f, MSG_DONTWAIT);
    if (n != static_cast<ssize_t>(sizeof f)) {
      if (n == 0) return false;  // peer closed
      ++ignored_;
      continue;
    }
    const std::uint32_t id = f.can_id & CAN_SFF_MASK;
    const bool match = !(f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) &&
                       id == config_.base_id + reply_offset &&
                       (cmd < 0 || (f.can_dlc >= 2 && f.data[0] == cmd));
    if (!match) {
      ++ignored_;
      continue;
    }
    std::memcpy(payload, f.data, 8);
    return true;
  }
}

bool CanIllumination::command(std::uint32_t offset, const std::uint8_t* data, int len) {
  ++stats_.requests;
  std::uint8_t reply[8] = {};
  if (!send(offset, data, len) || !await(can_ids::kAck, static_cast<int>(offset), reply)) {
    ++stats_.errors;
    stats_.connected = false;
    return false;
  }
  stats_.connected = true;
  if (reply[1] != 0) {
    ++stats_.errors;  // the controller refused the arguments
    return false;
  }
  return true;
}

bool CanIllumination::set_sequence(const LedSequence& sequence) {
  if (!sequence.validate().empty()) return false;
  const auto order = sequence.resolved_order();
  for (std::size_t first = 0; first < order.size(); first += 7) {
    std::uint8_t d[8] = {static_cast<std::uint8_t>(first)};
    int len = 1;
    for (std::size_t i = first; i < order.size() && i < first + 7; ++i)
      d[len++] = static_cast<std::uint8_t>(order[i]);
    if (!command(can_ids::kOrder, d, len)) return false;
  }
  const auto strobe = static_cast<std::uint16_t>(std::lround(sequence.strobe_s * 1e6));
  const auto delay = static_cast<std::uint16_t>(std::lround(sequence.strobe_delay_s * 1e6));
  const std::uint8_t d[5] = {static_cast<std::uint8_t>(sequence.led_count),
                             static_cast<std::uint8_t>(strobe & 0xFF),
                             static_cast<std::uint8_t>(strobe >> 8),
                             static_cast<std::uint8_t>(delay & 0xFF),
                             static_cast<std::uint8_t>(delay >> 8)};
  return command(can_ids::kArmSequence, d, 5);
}

bool CanIllumination::set_armed(bool armed) {
  const std::uint8_t d = armed ? 1 : 0;
  return command(can_ids::kArm, &d, 1);
}

bool CanIllumination::flash(double duration_s) {
  if (!(duration_s > 0) || duration_s > 4000.0) return false;
  const auto us = static_cast<std::uint32_t>(std::lround(duration_s * 1e6));
  const std::uint8_t d[4] = {static_cast<std::uint8_t>(us), static_cast<std::uint8_t>(us >> 8),
                             static_cast<std::uint8_t>(us >> 16),
                             static_cast<std::uint8_t>(us >> 24)};
  return command(can_ids::kFlash, d, 4);
}

std::optional<IlluminationStatus> CanIllumination::status() {
  ++stats_.requests;
  std::uint8_t r[8] = {};
  if (!send(can_ids::kStatusRequest, nullptr, 0) || !await(can_ids::kStatus, -1, r)) {
    ++stats_.errors;
    stats_.connected = false;
    return {};
  }
  stats_.connected = true;
  IlluminationStatus s;
  s.armed = r[0] & 1;
  s.flash_busy = r[0] & 2;
  s.fault = r[0] & 4;
  s.next_led = r[1];
  s.frames = static_cast<std::uint32_t>(r[2]) | (static_cast<std::uint32_t>(r[3]) << 8) |
             (static_cast<std::uint32_t>(r[4]) << 16) | (static_cast<std::uint32_t>(r[5]) << 24);
  s.flashes = static_cast<std::uint32_t>(r[6]) | (static_cast<std::uint32_t>(r[7]) << 8);
  return s;
}

int open_can_socket(const std::string& interface) {
  const int fd = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
  if (fd < 0) {
    throw std::system_error(errno, std::generic_category(),
                            "socket(PF_CAN, SOCK_RAW, CAN_RAW) for " + interface);
  }
  ifreq ifr{};
  std::strncpy(ifr.ifr_name, interface.c_str(), IFNAMSIZ - 1);
  if (::ioctl(fd, SIOCGIFINDEX, &ifr) < 0) {
    const int e = errno;
    ::close(fd);
    throw std::system_error(e, std::generic_category(), "CAN interface " + interface);
  }
  sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = ifr.ifr_ifindex;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) < 0) {
    const int e = errno;
    ::close(fd);
    throw std::system_error(e, std::generic_category(), "bind CAN socket to " + interface);
  }
  return fd;
}

namespace {

class OwnedCanIllumination final : public IlluminationController {
 public:
  OwnedCanIllumination(int fd, const CanConfig& config) : fd_(fd), can_(fd, config) {}
  ~OwnedCanIllumination() override { ::close(fd_); }
  OwnedCanIllumination(const OwnedCanIllumination&) = delete;
  OwnedCanIllumination& operator=(const OwnedCanIllumination&) = delete;
  bool set_sequence(const LedSequence& sequence) override { return can_.set_sequence(sequence); }
  bool set_armed(bool armed) override { return can_.set_armed(armed); }
  bool flash(double duration_s) override { return can_.flash(duration_s); }
  std::optional<IlluminationStatus> status() override { return can_.status(); }
  IlluminationStats stats() const override { return can_.stats(); }

 private:
  int fd_;
  CanIllumination can_;
};

}  // namespace

std::unique_ptr<IlluminationController> adopt_can_illumination(int fd, const CanConfig& config) {
  return std::make_unique<OwnedCanIllumination>(fd, config);
}

std::unique_ptr<IlluminationController> open_can_illumination(const std::string& interface,
                                                              const CanConfig& config) {
  return adopt_can_illumination(open_can_socket(interface), config);
}

}  // namespace cfrp::drivers
