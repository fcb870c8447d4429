#include "sim/pose_streamer.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <limits>
#include <cstring>
#include <queue>
#include <random>
#include <stdexcept>

namespace cfrp::sim {
namespace {

using geometry::Duration;

bool parse_ipv4(const std::string& s, in_addr& out) {
  return inet_pton(AF_INET, s.c_str(), &out) == 1;
}

struct Pending {
  double t_send;  // true time
  std::uint64_t seq;
  std::uint64_t order;  // FIFO among equal send times
  std::string bytes;
  bool operator>(const Pending& o) const {
    return t_send != o.t_send ? t_send > o.t_send : order > o.order;
  }
};

// RSI echo bookkeeping: the send time of recent IPOCs.
struct RsiSlot {
  std::uint64_t ipoc = 0;
  std::int64_t sent_host_ns = 0;
  bool used = false, replied = false;
};
constexpr std::size_t kRsiSlots = 4096;

}  // namespace

std::vector<std::string> PoseStreamerConfig::validate() const {
  std::vector<std::string> p;
  in_addr a{};
  if (!parse_ipv4(source_address, a)) p.push_back("source_address is not an IPv4 address");
  if (!parse_ipv4(target_address, a)) p.push_back("target_address is not an IPv4 address");
  if (target_port < 1 || target_port > 65535) p.push_back("target_port must be in [1, 65535]");
  if (source_port < 0 || source_port > 65535) p.push_back("source_port must be in [0, 65535]");
  if (!(speed > 0 && speed <= 1000)) p.push_back("speed must be in (0, 1000]");
  if (!(duration_s >= 0)) p.push_back("duration_s must be >= 0");
  if (!(loop_segment_s >= 0)) p.push_back("loop_segment_s must be >= 0");
  if (!(latency_s >= 0 && latency_s < 10)) p.push_back("latency_s must be in [0, 10)");
  if (!(jitter_s >= 0 && jitter_s < 10)) p.push_back("jitter_s must be in [0, 10)");
  for (auto [name, v] :
       {std::pair{"loss", loss}, {"duplication", duplication}, {"reordering", reordering}}) {
    if (!(v >= 0 && v <= 1)) p.push_back(std::string(name) + " must be in [0, 1]");
  }
  if (!(std::abs(controller_drift_ppm) < 1e4)) p.push_back("controller_drift_ppm must be < 1e4");
  if (!(controller_offset_s >= 0 && controller_offset_s < 1e8)) {
    p.push_back("controller_offset_s must be in [0, 1e8) (controller stamps are unsigned)");
  }
  if (!(pose_noise_m >= 0) || !(pose_noise_deg >= 0)) p.push_back("pose noise must be >= 0");
  return p;
}

struct PoseStreamer::Impl {
  int fd = -1;
  sockaddr_in target{};
  ~Impl() {
    if (fd >= 0) close(fd);
  }
};

PoseStreamer::PoseStreamer(const Trajectory& trajectory, const CellConfig& cell,
                           const PoseStreamerConfig& config)
    : impl_(std::make_unique<Impl>()), trajectory_(trajectory), cell_(cell), config_(config) {
  auto problems = config.validate();
  if (!(cell.robot_rate_hz >= 1 && cell.robot_rate_hz <= 10000)) {
    problems.push_back("robot_rate_hz must be in [1, 10000]");
  }
  if (trajectory.T_part_camera.empty()) problems.push_back("trajectory is empty");
  if (!problems.empty()) {
    std::string msg = "invalid pose streamer config:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
  duration_s_ =
      config.duration_s > 0 ? config.duration_s : geometry::to_seconds(trajectory.duration());
  if (config.loop_path) duration_s_ = std::numeric_limits<double>::infinity();
  impl_->fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (impl_->fd < 0)
    throw std::runtime_error(std::string("pose streamer: socket(): ") + std::strerror(errno));
  sockaddr_in src{};
  src.sin_family = AF_INET;
  src.sin_port = htons(static_cast<std::uint16_t>(config.source_port));
  parse_ipv4(config.source_address, src.sin_addr);
  if (bind(impl_->fd, reinterpret_cast<sockaddr*>(&src), sizeof src) != 0) {
    throw std::runtime_error("pose streamer: cannot bind " + config.source_address + ":" +
                             std::to_string(config.source_port) + ": " + std::strerror(errno));
  }
  impl_->target.sin_family = AF_INET;
  impl_->target.sin_port = htons(static_cast<std::uint16_t>(config.target_port));
  parse_ipv4(config.target_address, impl_->target.sin_addr);
}

PoseStreamer::~PoseStreamer() { stop(); }

int PoseStreamer::local_port() const {
  sockaddr_in sa{};
  socklen_t len = sizeof sa;
  getsockname(impl_->fd, reinterpret_cast<sockaddr*>(&sa), &len);
  return ntohs(sa.sin_port);
}

void PoseStreamer::start(geometry::HostTime true_zero) {
  if (thread_.joinable()) return;
  stop_ = false;
  finished_ = false;
  start_ = true_zero;
  thread_ = std::thread([this] { run(); });
}

void PoseStreamer::stop() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
}

geometry::HostTime PoseStreamer::host_time_of(double true_s) const {
  return start_ + std::chrono::duration_cast<Duration>(
                      std::chrono::duration<double>(true_s / config_.speed));
}

double PoseStreamer::true_time_of(geometry::HostTime host) const {
  return geometry::to_seconds(host - start_) * config_.speed;
}

geometry::ControllerTime PoseStreamer::controller_time_of(double true_s) const {
  const double c = config_.controller_offset_s + true_s * (1 + config_.controller_drift_ppm * 1e-6);
  return geometry::ControllerTime(Duration(std::llround(c * 1e9)));
}

double looped_path_time(double true_s, double path_s, double segment_s) {
  true_s = std::max(true_s, 0.0);
  if (segment_s > 0) {
    const double u = std::fmod(true_s, 2 * segment_s);
    return u <= segment_s ? u : 2 * segment_s - u;
  }
  return path_s > 0 ? std::fmod(true_s, path_s) : true_s;
}

geometry::Pose3 PoseStreamer::true_T_base_flange(double true_s) const {
  const double path_s = geometry::to_seconds(trajectory_.duration());
  if (config_.loop_path) true_s = looped_path_time(true_s, path_s, config_.loop_segment_s);
  return cell_.T_base_part * trajectory_.at(geometry::from_seconds(std::max(true_s, 0.0))) *
         cell_.T_flange_camera.inverse();
}

PoseStreamerStats PoseStreamer::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

std::vector<SentPose> PoseStreamer::sent() const {
  std::lock_guard lock(mutex_);
  return sent_;
}

void PoseStreamer::run() {
  // Send on time: 1 ns timer slack, and the last kSpin before each event is spent polling
  // without sleeping (a late send looks like extra network delay to the receiver).
  prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
  constexpr Duration kSpin = std::chrono::microseconds(300);
  std::mt19937_64 rng(config_.seed);
  std::uniform_real_distribution<double> u(0, 1);
  const double drift = 1 + config_.controller_drift_ppm * 1e-6;
  const std::int64_t period_ns = std::llround(1e9 / cell_.robot_rate_hz);
  const double period_s = static_cast<double>(period_ns) * 1e-9;
  const auto offset_ns = static_cast<std::int64_t>(std::llround(config_.controller_offset_s * 1e9));
  const std::int64_t c_first_ns = (offset_ns + period_ns - 1) / period_ns * period_ns;
  const std::uint64_t rsi_cycle_ms =
      static_cast<std::uint64_t>(std::max<std::int64_t>(period_ns / 1'000'000, 1));
  const double sigma_rad = geometry::deg_to_rad(config_.pose_noise_deg);
  std::priority_queue<Pending, std::vector<Pending>, std::greater<>> queue;
  std::vector<RsiSlot> rsi(kRsiSlots);
  std::uint64_t order = 0, rsi_sent = 0, rsi_matched = 0;
  std::int64_t k = 0;
  bool generating = true;
  double done_at = -1;  // true time when the last datagram left
  char reply[512];
  const std::string sen_prefix = "<Sen Type=\"" + config_.rsi_sen_type + "\">";
  const auto true_of_k = [&](std::int64_t kk) {
    const double c = static_cast<double>(c_first_ns + kk * period_ns) * 1e-9;
    return (c - config_.controller_offset_s) / drift;
  };
  while (!stop_) {
    const geometry::HostTime now_host = geometry::HostClock::now();
    const double now = true_time_of(now_host);
    // 1. Controller cycles due by now.
    while (generating && true_of_k(k) <= now) {
      const double t = true_of_k(k);
      if (t > duration_s_) {
        generating = false;
        break;
      }
      SentPose s;
      s.controller_time = geometry::ControllerTime(Duration(c_first_ns + k * period_ns));
      s.true_time_s = t;
      s.T_base_flange_true = true_T_base_flange(t);
      s.T_base_flange_reported =
          (config_.pose_noise_m > 0 || sigma_rad > 0)
              ? perturb_pose(s.T_base_flange_true, rng, config_.pose_noise_m, sigma_rad)
              : s.T_base_flange_true;
      std::string bytes;
      switch (config_.protocol) {
        case drivers::PoseProtocol::kBinary: {
          drivers::DecodedPose d;
          d.seq = static_cast<std::uint64_t>(k + 1);
          d.controller_time = s.controller_time;
          d.T_base_flange = s.T_base_flange_reported;
          d.status =
              drivers::kStatusPoseValid | drivers::kStatusMoving | drivers::kStatusProgramRunning;
          bytes.resize(drivers::kBinaryPoseSize);
          drivers::encode_binary_pose(
              d, std::span<std::byte, drivers::kBinaryPoseSize>(
                     reinterpret_cast<std::byte*>(bytes.data()), drivers::kBinaryPoseSize));
          s.seq = d.seq;
          break;
        }
        case drivers::PoseProtocol::kRsi:
          s.seq =
              static_cast<std::uint64_t>(s.controller_time.time_since_epoch().count() / 1'000'000);
          bytes = drivers::encode_rsi(s.T_base_flange_reported, s.seq);
          break;
        case drivers::PoseProtocol::kEgm:
          s.seq = static_cast<std::uint64_t>(k) & 0xffffffffu;
          bytes = drivers::encode_egm(s.T_base_flange_reported, s.controller_time,
                                      static_cast<std::uint32_t>(s.seq));
          break;
      }
      const bool lost = u(rng) < config_.loss;
      s.lost = lost;
      double delay = config_.latency_s + config_.jitter_s * u(rng);
      const bool reorder = u(rng) < config_.reordering;
      const bool dup = u(rng) < config_.duplication;
      {
        std::lock_guard lock(mutex_);
        ++stats_.generated;
        if (lost) ++stats_.lost;
        sent_.push_back(s);
        if (!lost && reorder) ++stats_.reordered;
        if (!lost && dup) ++stats_.duplicated;
      }
      if (!lost) {
        if (reorder) delay += 1.5 * period_s;
        if (dup) queue.push({t + delay + 1e-4, s.seq, order++, bytes});
        queue.push({t + delay, s.seq, order++, std::move(bytes)});
      }
      ++k;
    }
    // 2. Datagrams due by now.
    while (!queue.empty() && queue.top().t_send <= now) {
      const Pending& p = queue.top();
      const ssize_t n =
          sendto(impl_->fd, p.bytes.data(), p.bytes.size(), 0,
                 reinterpret_cast<const sockaddr*>(&impl_->target), sizeof impl_->target);
      const auto lateness_us =
          static_cast<std::uint64_t>(std::max(0.0, (now - p.t_send) / config_.speed * 1e6));
      {
        std::lock_guard lock(mutex_);
        if (n == static_cast<ssize_t>(p.bytes.size()))
          ++stats_.datagrams;
        else
          ++stats_.send_errors;
        stats_.max_send_lateness_us = std::max(stats_.max_send_lateness_us, lateness_us);
      }
      if (config_.protocol == drivers::PoseProtocol::kRsi) {
        RsiSlot& slot = rsi[(p.seq / rsi_cycle_ms) % kRsiSlots];
        if (!(slot.used && slot.ipoc == p.seq)) {  // first copy
          slot = RsiSlot{p.seq, geometry::HostClock::now().time_since_epoch().count(), true, false};
          ++rsi_sent;
        }
      }
      queue.pop();
    }
    if (!generating && queue.empty()) {
      if (done_at < 0) done_at = now;
      // Leave time for the last RSI echoes (two cycles), then finish.
      if (config_.protocol != drivers::PoseProtocol::kRsi || now - done_at > 2 * period_s) break;
    }
    // 3. Wait for the next event; read RSI echoes meanwhile.
    double next = generating ? true_of_k(k) : now + period_s;
    if (!queue.empty()) next = std::min(next, queue.top().t_send);
    const Duration wait =
        std::clamp<Duration>(host_time_of(next) - geometry::HostClock::now() - kSpin,
                             Duration::zero(), std::chrono::milliseconds(20));
    pollfd pfd{impl_->fd, POLLIN, 0};
    timespec ts{0, static_cast<long>(wait.count())};
    if (ppoll(&pfd, 1, &ts, nullptr) > 0) {
      for (;;) {
        const ssize_t n = recv(impl_->fd, reply, sizeof reply, MSG_DONTWAIT);
        if (n < 0) break;
        const std::int64_t rx_ns = geometry::HostClock::now().time_since_epoch().count();
        const std::string_view r(reply, static_cast<std::size_t>(n));
        std::uint64_t ipoc = 0;
        const std::size_t a = r.find("<IPOC>"), b = r.find("</IPOC>");
        bool ok = r.starts_with(sen_prefix) && a != std::string_view::npos &&
                  b != std::string_view::npos && b > a + 6;
        if (ok) {
          auto [ptr, ec] = std::from_chars(r.data() + a + 6, r.data() + b, ipoc);
          ok = ec == std::errc() && ptr == r.data() + b;
        }
        RsiSlot* slot = ok ? &rsi[(ipoc / rsi_cycle_ms) % kRsiSlots] : nullptr;
        std::lock_guard lock(mutex_);
        if (slot == nullptr || !slot->used || slot->ipoc != ipoc) {
          ++stats_.rsi_bad_replies;
          continue;
        }
        ++stats_.rsi_replies;
        const double age_s = static_cast<double>(rx_ns - slot->sent_host_ns) * 1e-9 * config_.speed;
        if (age_s > period_s) ++stats_.rsi_late_replies;
        if (!slot->replied) {
          slot->replied = true;
          ++rsi_matched;
        }
      }
    }
  }
  std::lock_guard lock(mutex_);
  if (config_.protocol == drivers::PoseProtocol::kRsi)
    stats_.rsi_missing_replies = rsi_sent - rsi_matched;
  finished_ = !generating;
}

}  // namespace cfrp::sim
