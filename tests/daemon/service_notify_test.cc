// sd_notify messages as systemd receives them: a real AF_UNIX datagram socket in NOTIFY_SOCKET.
#include "daemon/service_notify.h"

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <thread>

namespace cfrp::daemon {
namespace {

class NotifySocket {
 public:
  NotifySocket() {
    path_ = std::filesystem::temp_directory_path() /
            ("cfrp-notify-" + std::to_string(getpid()) + ".sock");
    std::filesystem::remove(path_);
    fd_ = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::snprintf(a.sun_path, sizeof a.sun_path, "%s", path_.c_str());
    EXPECT_EQ(bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    timeval tv{2, 0};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~NotifySocket() {
    close(fd_);
    std::filesystem::remove(path_);
  }
  std::string path() const { return path_.string(); }
  std::string receive() {
    char buf[4096];
    const ssize_t n = recv(fd_, buf, sizeof buf, 0);
    return n > 0 ? std::string(buf, static_cast<std::size_t>(n)) : std::string();
  }

 private:
  std::filesystem::path path_;
  int fd_ = -1;
};

TEST(ServiceNotifier, SendsWhatSystemdExpects) {
  NotifySocket sock;
  setenv("NOTIFY_SOCKET", sock.path().c_str(), 1);
  setenv("WATCHDOG_USEC", "4000000", 1);
  setenv("WATCHDOG_PID", std::to_string(getpid()).c_str(), 1);
  ServiceNotifier n;
  ASSERT_TRUE(n.enabled());
  ASSERT_TRUE(n.watchdog_interval().has_value());
  EXPECT_EQ(*n.watchdog_interval(), std::chrono::seconds(4));

  n.ready("idle\nwaiting for a scan");
  EXPECT_EQ(sock.receive(), "READY=1\nSTATUS=idle waiting for a scan");
  n.reloading("reloading /etc/x.toml");
  const std::string r = sock.receive();
  EXPECT_EQ(r.rfind("RELOADING=1\nMONOTONIC_USEC=", 0), 0u) << r;
  EXPECT_NE(r.find("\nSTATUS=reloading /etc/x.toml"), std::string::npos);
  n.status("scanning");
  EXPECT_EQ(sock.receive(), "STATUS=scanning");
  n.watchdog();
  EXPECT_EQ(sock.receive(), "WATCHDOG=1");
  n.stopping("stopping");
  EXPECT_EQ(sock.receive(), "STOPPING=1\nSTATUS=stopping");
  EXPECT_EQ(n.sent(), 5u);
  EXPECT_EQ(n.failed(), 0u);
  unsetenv("NOTIFY_SOCKET");
  unsetenv("WATCHDOG_USEC");
  unsetenv("WATCHDOG_PID");
}

TEST(ServiceNotifier, NoSystemdMeansNoOp) {
  unsetenv("NOTIFY_SOCKET");
  ServiceNotifier n;
  EXPECT_FALSE(n.enabled());
  EXPECT_FALSE(n.watchdog_interval().has_value());
  n.ready("x");
  EXPECT_EQ(n.sent(), 0u);
}

TEST(Heartbeats, NamesTheStaleThread) {
  Heartbeats h;
  const int a = h.add("acquisition");
  const int b = h.add("fusion");
  const int c = h.add("finished");
  h.retire(c);
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  h.beat(a);
  const auto stale = h.stale(std::chrono::milliseconds(20));
  ASSERT_EQ(stale.size(), 1u);
  EXPECT_EQ(stale[0], "fusion");
  h.beat(b);
  EXPECT_TRUE(h.stale(std::chrono::milliseconds(20)).empty());
}

}  // namespace
}  // namespace cfrp::daemon
