#include "sim/robot_motion_server.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <random>
#include <stdexcept>
#include <string>

#include "drivers/modbus_server.h"
#include "drivers/robot_motion.h"
#include "sim/recording.h"

namespace cfrp::sim {

RobotMotionServer::RobotMotionServer(const RobotMotionServerConfig& config)
    : config_(config), port_(config.port), pose_(config.T_base_flange_initial) {
  if (!(config_.speed_mps > 0) || !(config_.angular_speed_deg_s > 0) || config_.settle_s < 0 ||
      config_.time_scale < 0 || config_.noise_m < 0 || config_.noise_deg < 0)
    throw std::invalid_argument("RobotMotionServer: speeds must be > 0, times and noise >= 0");
}

RobotMotionServer::~RobotMotionServer() { stop(); }

geometry::Pose3 RobotMotionServer::pose() const {
  std::lock_guard lock(mutex_);
  return pose_;
}

void RobotMotionServer::start() {
  if (running_.load()) return;
  const int fd = drivers::listen_tcp("127.0.0.1", port_, 4, "robot server");
  running_.store(true);
  thread_ = std::thread([this, fd] { run(fd); });
}

void RobotMotionServer::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

void RobotMotionServer::run(int listen_fd) {
  std::mt19937_64 rng(config_.seed);
  int client = -1;
  std::string buffer;
  auto send_line = [&](const std::string& s) {
    const std::string l = s + "\n";
    [[maybe_unused]] const ssize_t n = ::send(client, l.data(), l.size(), MSG_NOSIGNAL);
  };
  // Waits `seconds` × time_scale, returning early (false) if the server is stopped.
  auto wait = [&](double seconds) {
    const auto end = std::chrono::steady_clock::now() +
                     geometry::from_seconds(seconds * config_.time_scale);
    while (std::chrono::steady_clock::now() < end) {
      if (!running_.load()) return false;
      std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(
          end - std::chrono::steady_clock::now(), std::chrono::milliseconds(10)));
    }
    return true;
  };
  auto handle = [&](const std::string& line) {
    const auto f = drivers::split_fields(line);
    if (f.size() < 2) return;
    const std::string& id = f[1];
    if (f[0] == "POSE") {
      send_line("POSE " + id + " " + drivers::format_pose(pose()));
      return;
    }
    if (f[0] != "MOVE") {
      send_line("ERROR " + id + " unknown request " + f[0]);
      return;
    }
    const auto target = drivers::parse_pose(f, 2);
    if (!target) {
      send_line("ERROR " + id + " malformed pose");
      return;
    }
    if (target->translation().norm() > config_.reach_m) {
      send_line("ERROR " + id + " target out of reach");
      return;
    }
    send_line("ACK " + id);
    moves_.fetch_add(1);
    const geometry::Pose3 from = pose();
    const double dist = geometry::translation_distance(from, *target);
    const double angle = geometry::rad_to_deg(geometry::rotation_angle_between(from, *target));
    const double travel = std::max(dist / config_.speed_mps, angle / config_.angular_speed_deg_s);
    if (!wait(travel + config_.settle_s)) return;
    const geometry::Pose3 reached =
        perturb_pose(*target, rng, config_.noise_m, geometry::deg_to_rad(config_.noise_deg));
    {
      std::lock_guard lock(mutex_);
      pose_ = reached;
    }
    char t[32];
    std::snprintf(t, sizeof t, "%.6f", travel + config_.settle_s);
    send_line("ARRIVED " + id + " " + drivers::format_pose(reached) + " " + t);
  };

  while (running_.load()) {
    pollfd fds[2] = {{listen_fd, POLLIN, 0}, {client, POLLIN, 0}};
    if (::poll(fds, client >= 0 ? 2 : 1, 50) <= 0) continue;
    if (fds[0].revents & POLLIN) {
      const int c = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
      if (c >= 0) {
        const int nodelay = 1;  // ACK and ARRIVED are small lines: no Nagle delay between them
        ::setsockopt(c, IPPROTO_TCP, TCP_NODELAY, &nodelay, sizeof nodelay);
        if (client >= 0) ::close(client);
        client = c;
        buffer.clear();
      }
      continue;
    }
    if (client >= 0 && (fds[1].revents & (POLLIN | POLLHUP | POLLERR))) {
      char tmp[1024];
      const ssize_t n = ::recv(client, tmp, sizeof tmp, 0);
      if (n <= 0) {
        ::close(client);
        client = -1;
        continue;
      }
      buffer.append(tmp, static_cast<std::size_t>(n));
      for (auto nl = buffer.find('\n'); nl != std::string::npos; nl = buffer.find('\n')) {
        const std::string line = buffer.substr(0, nl);
        buffer.erase(0, nl + 1);
        handle(line);
      }
      if (buffer.size() > 4096) buffer.clear();  // garbage without newlines
    }
  }
  if (client >= 0) ::close(client);
  ::close(listen_fd);
}

}  // namespace cfrp::sim
