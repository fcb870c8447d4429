#include "drivers/robot_motion.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

namespace cfrp::drivers {

std::string format_pose(const geometry::Pose3& T) {
  const auto v = geometry::to_xyz_wxyz(T);
  char buf[256];
  std::snprintf(buf, sizeof buf, "%.9g %.9g %.9g %.12g %.12g %.12g %.12g", v[0], v[1], v[2], v[3],
                v[4], v[5], v[6]);
  return buf;
}

std::vector<std::string> split_fields(const std::string& line) {
  std::vector<std::string> out;
  std::istringstream in(line);
  std::string f;
  while (in >> f) out.push_back(f);
  return out;
}

std::optional<geometry::Pose3> parse_pose(const std::vector<std::string>& fields,
                                          std::size_t first) {
  if (fields.size() < first + 7) return {};
  std::array<double, 7> v{};
  for (std::size_t i = 0; i < 7; ++i) {
    const char* s = fields[first + i].c_str();
    char* end = nullptr;
    v[i] = std::strtod(s, &end);
    if (end == s || *end != '\0' || !std::isfinite(v[i])) return {};
  }
  const double qn = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]);
  if (!(std::abs(qn - 1.0) < 1e-3)) return {};  // not a unit quaternion
  return geometry::from_xyz_wxyz(v);
}

// --- fake ----------------------------------------------------------------------------------------

MoveResult FakeRobotMotion::move_to(const geometry::Pose3& T, geometry::Duration /*timeout*/) {
  ++stats_.moves;
  targets_.push_back(T);
  MoveResult r;
  if (failing_) {
    ++stats_.errors;
    r.error = "fake robot failing";
    return r;
  }
  pose_ = T;
  r.arrived = true;
  r.T_base_flange = T;
  ++stats_.arrivals;
  return r;
}

std::optional<geometry::Pose3> FakeRobotMotion::current_pose(geometry::Duration /*timeout*/) {
  if (failing_) return {};
  return pose_;
}

// --- TCP client ----------------------------------------------------------------------------------

RobotMotionClient::RobotMotionClient(std::string host, int port)
    : host_(std::move(host)), port_(port) {}

RobotMotionClient::~RobotMotionClient() { drop_connection(); }

void RobotMotionClient::drop_connection() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  buffer_.clear();
}

bool RobotMotionClient::ensure_connected(geometry::Duration timeout) {
  if (fd_ >= 0) return true;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port_));
  if (::inet_pton(AF_INET, host_.c_str(), &a.sin_addr) != 1) return false;
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (fd < 0) return false;
  int rc = ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  if (rc != 0 && errno == EINPROGRESS) {
    pollfd p{fd, POLLOUT, 0};
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(timeout).count();
    if (::poll(&p, 1, static_cast<int>(std::max<long long>(ms, 1))) == 1) {
      int err = 0;
      socklen_t len = sizeof err;
      ::getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &len);
      rc = err == 0 ? 0 : -1;
    } else {
      rc = -1;
    }
  }
  if (rc != 0) {
    ::close(fd);
    return false;
  }
  const int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  fd_ = fd;
  if (ever_failed_) ++stats_.reconnects;
  return true;
}

bool RobotMotionClient::send_line(const std::string& line) {
  const std::string s = line + "\n";
  std::size_t off = 0;
  while (off < s.size()) {
    const ssize_t n = ::send(fd_, s.data() + off, s.size() - off, MSG_NOSIGNAL);
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) {
      pollfd p{fd_, POLLOUT, 0};
      if (::poll(&p, 1, 1000) <= 0) return false;
      continue;
    }
    if (n <= 0) return false;
    off += static_cast<std::size_t>(n);
  }
  return true;
}

std::optional<std::string> RobotMotionClient::read_line(geometry::HostTime deadline,
                                                        bool& timed_out) {
  timed_out = false;
  for (;;) {
    const auto nl = buffer_.find('\n');
    if (nl != std::string::npos) {
      std::string line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      return line;
    }
    if (buffer_.size() > 4096) return {};  // not our protocol
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
                          deadline - geometry::HostClock::now())
                          .count();
    if (left <= 0) {
      timed_out = true;
      return {};
    }
    pollfd p{fd_, POLLIN, 0};
    const int r = ::poll(&p, 1, static_cast<int>(left));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) continue;
    char tmp[1024];
    const ssize_t n = ::recv(fd_, tmp, sizeof tmp, 0);
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) continue;
    if (n <= 0) return {};
    buffer_.append(tmp, static_cast<std::size_t>(n));
  }
}

MoveResult RobotMotionClient::move_to(const geometry::Pose3& T, geometry::Duration timeout) {
  ++stats_.moves;
  MoveResult r;
  const auto deadline = geometry::HostClock::now() + timeout;
  auto fail = [&](const std::string& why, bool timed_out) {
    ++stats_.errors;
    if (timed_out) ++stats_.timeouts;
    ever_failed_ = true;
    drop_connection();  // a late answer must not be taken for the next request's
    r.error = why;
    return r;
  };
  if (!geometry::is_valid_pose(T)) {
    ++stats_.errors;
    r.error = "target is not a valid pose";
    return r;
  }
  if (!ensure_connected(timeout)) return fail("cannot connect to " + host_ + ":" + std::to_string(port_), false);
  const std::uint64_t id = next_id_++;
  if (!send_line("MOVE " + std::to_string(id) + " " + format_pose(T)))
    return fail("send failed", false);
  for (;;) {
    bool timed_out = false;
    const auto line = read_line(deadline, timed_out);
    if (!line) return fail(timed_out ? "no arrival before the timeout" : "connection lost", timed_out);
    const auto f = split_fields(*line);
    if (f.size() < 2 || f[1] != std::to_string(id)) continue;  // not ours (or a stray line)
    if (f[0] == "ACK") continue;
    if (f[0] == "ERROR") {
      ++stats_.errors;
      std::string why;
      for (std::size_t i = 2; i < f.size(); ++i) why += (i > 2 ? " " : "") + f[i];
      r.error = "robot refused: " + why;
      return r;
    }
    if (f[0] == "ARRIVED") {
      const auto pose = parse_pose(f, 2);
      if (!pose || f.size() < 10) return fail("malformed ARRIVED line", false);
      r.arrived = true;
      r.T_base_flange = *pose;
      r.motion_s = std::strtod(f[9].c_str(), nullptr);
      ++stats_.arrivals;
      return r;
    }
  }
}

std::optional<geometry::Pose3> RobotMotionClient::current_pose(geometry::Duration timeout) {
  const auto deadline = geometry::HostClock::now() + timeout;
  auto fail = [&](bool timed_out) -> std::optional<geometry::Pose3> {
    ++stats_.errors;
    if (timed_out) ++stats_.timeouts;
    ever_failed_ = true;
    drop_connection();
    return {};
  };
  if (!ensure_connected(timeout)) return fail(false);
  const std::uint64_t id = next_id_++;
  if (!send_line("POSE " + std::to_string(id))) return fail(false);
  for (;;) {
    bool timed_out = false;
    const auto line = read_line(deadline, timed_out);
    if (!line) return fail(timed_out);
    const auto f = split_fields(*line);
    if (f.size() < 2 || f[0] != "POSE" || f[1] != std::to_string(id)) continue;
    const auto pose = parse_pose(f, 2);
    if (!pose) return fail(false);
    return pose;
  }
}

}  // namespace cfrp::drivers
