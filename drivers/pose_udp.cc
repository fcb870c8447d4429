#include "drivers/pose_udp.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <stdexcept>

#include "drivers/host_clock.h"
#include "drivers/pose_sequence.h"

namespace cfrp::drivers {
namespace {

bool parse_ipv4(const std::string& s, in_addr& out) {
  return inet_pton(AF_INET, s.c_str(), &out) == 1;
}

}  // namespace

std::vector<std::string> UdpPoseSourceConfig::validate() const {
  std::vector<std::string> problems;
  in_addr a{};
  if (!parse_ipv4(bind_address, a))
    problems.push_back("bind_address '" + bind_address + "' is not an IPv4 address");
  if (!parse_ipv4(robot_address, a))
    problems.push_back("robot_address '" + robot_address + "' is not an IPv4 address");
  if (bind_port < 0 || bind_port > 65535) problems.push_back("bind_port must be in [0, 65535]");
  if (robot_port < 0 || robot_port > 65535) problems.push_back("robot_port must be in [0, 65535]");
  if (batch_size < 1 || batch_size > 1024) problems.push_back("batch_size must be in [1, 1024]");
  if (max_datagram_bytes < 128 || max_datagram_bytes > 65536) {
    problems.push_back("max_datagram_bytes must be in [128, 65536]");
  }
  if (receive_buffer_bytes < 4096) problems.push_back("receive_buffer_bytes must be >= 4096");
  if (rsi_cycle_ms < 1) problems.push_back("rsi_cycle_ms must be >= 1");
  if (rsi_sen_type.empty() || rsi_sen_type.size() > 64 ||
      rsi_sen_type.find_first_of("\"<>&'") != std::string::npos) {
    problems.push_back("rsi_sen_type must be 1..64 characters without quotes, <, > or &");
  }
  return problems;
}

struct UdpPoseSource::Impl {
  UdpPoseSourceConfig config;
  int fd = -1;
  in_addr robot_addr{};
  std::uint16_t robot_port_n = 0;  // network order, 0 = any
  std::vector<std::byte> data;     // batch × max_datagram_bytes
  std::vector<char> control;       // batch × control size
  std::vector<mmsghdr> msgs;
  std::vector<iovec> iovs;
  std::vector<sockaddr_in> addrs;
  std::size_t control_size = CMSG_SPACE(sizeof(timespec));
  SequenceTracker sequence;
  EgmDecoder egm;
  PoseSourceStats stats;
  char reply[160];

  explicit Impl(const UdpPoseSourceConfig& c)
      : config(c),
        sequence(c.protocol == PoseProtocol::kRsi ? static_cast<std::uint64_t>(c.rsi_cycle_ms)
                                                  : 1) {}

  void open() {
    in_addr bind_addr{};
    parse_ipv4(config.bind_address, bind_addr);
    parse_ipv4(config.robot_address, robot_addr);
    robot_port_n = htons(static_cast<std::uint16_t>(config.robot_port));
    const std::string where = config.bind_address + ":" + std::to_string(config.bind_port);
    fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (fd < 0)
      throw std::runtime_error("pose stream: socket(): " + std::string(std::strerror(errno)));
    const int one = 1;
    if (setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one) != 0) {
      throw std::runtime_error("pose stream " + where +
                               ": SO_TIMESTAMPNS: " + std::strerror(errno));
    }
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    const int rcvbuf = config.receive_buffer_bytes;
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);  // capped by rmem_max: fine
    sockaddr_in sa{};
    sa.sin_family = AF_INET;
    sa.sin_port = htons(static_cast<std::uint16_t>(config.bind_port));
    sa.sin_addr = bind_addr;
    if (bind(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0) {
      throw std::runtime_error("pose stream: cannot bind " + where + ": " + std::strerror(errno));
    }
    const auto n = static_cast<std::size_t>(config.batch_size);
    const auto m = static_cast<std::size_t>(config.max_datagram_bytes);
    data.resize(n * m);
    control.resize(n * control_size);
    msgs.resize(n);
    iovs.resize(n);
    addrs.resize(n);
  }

  void arm() {
    const auto m = static_cast<std::size_t>(config.max_datagram_bytes);
    for (std::size_t i = 0; i < msgs.size(); ++i) {
      iovs[i] = {data.data() + i * m, m};
      msghdr& h = msgs[i].msg_hdr;
      h = msghdr{};
      h.msg_name = &addrs[i];
      h.msg_namelen = sizeof(sockaddr_in);
      h.msg_iov = &iovs[i];
      h.msg_iovlen = 1;
      h.msg_control = control.data() + i * control_size;
      h.msg_controllen = control_size;
      msgs[i].msg_len = 0;
    }
  }

  void handle(std::size_t i, std::int64_t realtime_to_mono_ns, std::int64_t fallback_mono_ns,
              std::vector<PoseSample>& out, std::size_t& appended) {
    ++stats.packets;
    const msghdr& h = msgs[i].msg_hdr;
    const sockaddr_in& from = addrs[i];
    if (h.msg_namelen < sizeof(sockaddr_in) || from.sin_family != AF_INET ||
        from.sin_addr.s_addr != robot_addr.s_addr ||
        (robot_port_n != 0 && from.sin_port != robot_port_n)) {
      ++stats.foreign_dropped;
      return;
    }
    if (h.msg_flags & MSG_TRUNC) {
      ++stats.truncated;
      return;
    }
    std::int64_t host_ns = fallback_mono_ns;
    bool stamped = false;
    for (cmsghdr* c = CMSG_FIRSTHDR(&h); c != nullptr;
         c = CMSG_NXTHDR(const_cast<msghdr*>(&h), c)) {
      if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
        timespec ts{};
        std::memcpy(&ts, CMSG_DATA(c), sizeof ts);
        host_ns =
            static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec + realtime_to_mono_ns;
        stamped = true;
      }
    }
    if (!stamped) ++stats.no_kernel_timestamp;
    const std::span<const std::byte> bytes(static_cast<const std::byte*>(iovs[i].iov_base),
                                           msgs[i].msg_len);
    DecodedPose d;
    DecodeStatus st = DecodeStatus::kBadSyntax;
    switch (config.protocol) {
      case PoseProtocol::kBinary:
        st = decode_binary_pose(bytes, d);
        break;
      case PoseProtocol::kRsi:
        st = decode_rsi(std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()),
                        d);
        break;
      case PoseProtocol::kEgm:
        st = egm.decode(bytes, d);
        break;
    }
    if (st != DecodeStatus::kOk) {
      ++stats.malformed;
      return;
    }
    if (config.protocol == PoseProtocol::kRsi) {
      const std::size_t n = encode_rsi_reply(d.seq, config.rsi_sen_type, reply);
      if (n > 0 && sendto(fd, reply, n, MSG_DONTWAIT, reinterpret_cast<const sockaddr*>(&from),
                          sizeof from) == static_cast<ssize_t>(n)) {
        ++stats.replies_sent;
      } else {
        ++stats.reply_errors;
      }
    }
    if (config.protocol == PoseProtocol::kBinary && !(d.status & kStatusPoseValid)) {
      ++stats.invalid_status;
      return;
    }
    const SequenceVerdict v = sequence.observe(d.seq, d.new_session);
    stats.duplicates = sequence.duplicates();
    stats.reordered = sequence.reordered();
    stats.too_old = sequence.too_old();
    stats.missing = sequence.missing();
    stats.sessions = sequence.sessions();
    if (v == SequenceVerdict::kDuplicate || v == SequenceVerdict::kTooOld) return;
    PoseSample s;
    s.T_base_flange = d.T_base_flange;
    s.controller_time = d.controller_time;
    s.host_receive_time = geometry::HostTime(geometry::Duration(host_ns));
    s.seq = d.seq;
    s.status = d.status;
    out.push_back(s);
    ++appended;
    ++stats.accepted;
  }
};

UdpPoseSource::UdpPoseSource(const UdpPoseSourceConfig& config) {
  const auto problems = config.validate();
  if (!problems.empty()) {
    std::string msg = "invalid pose stream config:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
  impl_ = std::make_unique<Impl>(config);
  impl_->open();
}

UdpPoseSource::~UdpPoseSource() {
  if (impl_ && impl_->fd >= 0) close(impl_->fd);
}

std::size_t UdpPoseSource::poll(std::vector<PoseSample>& out, geometry::Duration timeout) {
  Impl& m = *impl_;
  pollfd p{m.fd, POLLIN, 0};
  const std::int64_t t = std::max<std::int64_t>(timeout.count(), 0);
  timespec ts{static_cast<time_t>(t / 1'000'000'000), static_cast<long>(t % 1'000'000'000)};
  if (ppoll(&p, 1, &ts, nullptr) <= 0) return 0;
  std::size_t appended = 0;
  for (;;) {
    m.arm();
    const int n =
        recvmmsg(m.fd, m.msgs.data(), static_cast<unsigned>(m.msgs.size()), MSG_DONTWAIT, nullptr);
    if (n <= 0) break;
    ++m.stats.batches;
    // CLOCK_REALTIME kernel stamps -> host monotonic. Sampled per batch, so a clock step only
    // affects the batch it happens in; bracketed, so a preemption cannot bias it (host_clock.h).
    const RealtimeOffset offset = monotonic_minus_realtime();
    const std::int64_t mono = clock_now_ns(CLOCK_MONOTONIC);
    for (int i = 0; i < n; ++i)
      m.handle(static_cast<std::size_t>(i), offset.monotonic_minus_realtime_ns, mono, out,
               appended);
    if (n < static_cast<int>(m.msgs.size())) break;
  }
  return appended;
}

PoseSourceStats UdpPoseSource::stats() const { return impl_->stats; }

int UdpPoseSource::local_port() const {
  sockaddr_in sa{};
  socklen_t len = sizeof sa;
  getsockname(impl_->fd, reinterpret_cast<sockaddr*>(&sa), &len);
  return ntohs(sa.sin_port);
}

}  // namespace cfrp::drivers
