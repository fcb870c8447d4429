// cfrp-inspectd as systemd runs it: a real sd_notify socket (READY, STATUS, WATCHDOG, RELOADING,
// STOPPING), SIGHUP with a broken file (rejected, old config kept, STATUS says why), SIGTERM;
// --check-config on valid and invalid files. The camera does not exist: the daemon must start
// anyway and say so; so must a CAN interface that cannot be opened and a PLC port in use.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

fs::path temp_dir() {
  const fs::path d = fs::temp_directory_path() / ("cfrp-inspectd-" + std::to_string(getpid()));
  fs::create_directories(d);
  return d;
}

std::string valid_config(const fs::path& dir) {
  return "[service]\ncell = \"test-cell\"\nstore = \"" + (dir / "scans.db").string() +
         "\"\nreport_dir = \"" + (dir / "reports").string() +
         "\"\n[camera]\nid = \"no-such-camera-" + std::to_string(getpid()) +
         "\"\n[pose]\nbind_address = \"127.0.0.1\"\nport = 0\n"
         "[dds]\ndomain_id = " + std::to_string(1 + getpid() % 200) +
         "\ninterface_address = \"127.0.0.1\"\nmulticast = false\npeers = [\"127.0.0.1\"]\n"
         "discovery_tag = \"inspectd-" + std::to_string(getpid()) + "\"\n";
}

void write(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

class NotifySocket {
 public:
  explicit NotifySocket(const fs::path& path) : path_(path) {
    fs::remove(path_);
    fd_ = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::snprintf(a.sun_path, sizeof a.sun_path, "%s", path_.c_str());
    EXPECT_EQ(bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    timeval tv{0, 200'000};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~NotifySocket() {
    close(fd_);
    fs::remove(path_);
  }
  // Waits up to `limit` for a message containing `needle`; returns it ("" on timeout).
  std::string wait_for(const std::string& needle, std::chrono::seconds limit = 20s) {
    const auto end = std::chrono::steady_clock::now() + limit;
    while (std::chrono::steady_clock::now() < end) {
      char buf[4096];
      const ssize_t n = recv(fd_, buf, sizeof buf, 0);
      if (n <= 0) continue;
      std::string m(buf, static_cast<std::size_t>(n));
      seen_.push_back(m);
      if (m.find(needle) != std::string::npos) return m;
    }
    return "";
  }
  const std::vector<std::string>& seen() const { return seen_; }

 private:
  fs::path path_;
  int fd_ = -1;
  std::vector<std::string> seen_;
};

pid_t spawn(const std::vector<std::string>& args, const std::vector<std::string>& env) {
  std::vector<char*> argv, envp;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  for (const auto& e : env) envp.push_back(const_cast<char*>(e.c_str()));
  envp.push_back(nullptr);
  pid_t pid = 0;
  EXPECT_EQ(posix_spawn(&pid, args[0].c_str(), nullptr, nullptr, argv.data(), envp.data()), 0);
  return pid;
}

// cfrp-inspectd as systemd starts it: the notify socket and a 1 s watchdog.
pid_t spawn_inspectd(const fs::path& config, const fs::path& notify_socket) {
  return spawn({CFRP_INSPECTD, "--config", config.string()},
               {"NOTIFY_SOCKET=" + notify_socket.string(), "WATCHDOG_USEC=1000000",
                "PATH=/usr/bin:/bin"});
}

int wait_exit(pid_t pid) {
  int status = 0;
  waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

TEST(Inspectd, CheckConfig) {
  const fs::path dir = temp_dir();
  write(dir / "good.toml", valid_config(dir));
  write(dir / "bad.toml", valid_config(dir) + "[fusion]\nvoxel_mm = -1\n[camra]\nx = 1\n");
  EXPECT_EQ(wait_exit(spawn({CFRP_INSPECTD, "--check-config", (dir / "good.toml").string()}, {})),
            0);
  EXPECT_EQ(wait_exit(spawn({CFRP_INSPECTD, "--check-config", (dir / "bad.toml").string()}, {})),
            2);
  fs::remove_all(dir);
}

TEST(Inspectd, SpeaksSdNotifyAndSurvivesABadReload) {
  const fs::path dir = temp_dir();
  const fs::path cfg = dir / "cfrp-inspect.toml";
  write(cfg, valid_config(dir));
  NotifySocket sock(dir / "notify.sock");
  const pid_t pid = spawn_inspectd(cfg, dir / "notify.sock");

  const std::string ready = sock.wait_for("READY=1");
  ASSERT_FALSE(ready.empty()) << "no READY=1";
  EXPECT_NE(ready.find("STATUS=idle"), std::string::npos) << ready;
  // The camera does not exist: the daemon runs and says so.
  EXPECT_FALSE(sock.wait_for("camera not connected").empty());
  EXPECT_FALSE(sock.wait_for("WATCHDOG=1", 5s).empty());

  // A broken file on SIGHUP: RELOADING, then READY with the reason; the daemon keeps running.
  write(cfg, valid_config(dir) + "[fusion]\nvoxel_mm = \"half\"\n");
  kill(pid, SIGHUP);
  EXPECT_FALSE(sock.wait_for("RELOADING=1").empty());
  const std::string after = sock.wait_for("READY=1");
  EXPECT_NE(after.find("reload rejected"), std::string::npos) << after;
  EXPECT_NE(after.find("voxel_mm"), std::string::npos) << after;
  EXPECT_FALSE(sock.wait_for("WATCHDOG=1", 5s).empty()) << "watchdog stopped after the reload";

  // A valid file again: applied.
  write(cfg, valid_config(dir) + "[fusion]\nvoxel_mm = 1.0\n");
  kill(pid, SIGHUP);
  const std::string applied = sock.wait_for("READY=1");
  EXPECT_EQ(applied.find("rejected"), std::string::npos) << applied;

  kill(pid, SIGTERM);
  EXPECT_FALSE(sock.wait_for("STOPPING=1").empty());
  EXPECT_EQ(wait_exit(pid), 0);
  fs::remove_all(dir);
}

TEST(Inspectd, AMissingCanInterfaceAndABusyPlcPortAreReportedAndItRunsOn) {
  const fs::path dir = temp_dir();
  const fs::path cfg = dir / "cfrp-inspect.toml";
  // Somebody else holds the PLC port.
  const int holder = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
  ASSERT_EQ(bind(holder, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  ASSERT_EQ(listen(holder, 1), 0);
  socklen_t len = sizeof a;
  getsockname(holder, reinterpret_cast<sockaddr*>(&a), &len);
  const int port = ntohs(a.sin_port);
  write(cfg, valid_config(dir) +
                 "[illumination]\ntransport = \"can\"\ncan_interface = \"cfrpnone0\"\n"
                 "[plc]\nenabled = true\naddress = \"127.0.0.1\"\nport = " +
                 std::to_string(port) + "\n");
  NotifySocket sock(dir / "notify.sock");
  const pid_t pid = spawn_inspectd(cfg, dir / "notify.sock");
  const std::string ready = sock.wait_for("READY=1");
  ASSERT_FALSE(ready.empty()) << "no READY=1";
  // Either the kernel has no CAN (EAFNOSUPPORT) or no such interface (ENODEV): said either way.
  EXPECT_NE(ready.find("illumination not available: "), std::string::npos) << ready;
  EXPECT_NE(ready.find("cfrpnone0"), std::string::npos) << ready;
  EXPECT_NE(ready.find("PLC handshake not listening: modbus server: cannot listen on 127.0.0.1:" +
                       std::to_string(port)),
            std::string::npos)
      << ready;
  EXPECT_FALSE(sock.wait_for("WATCHDOG=1", 5s).empty()) << "the control loop stopped";
  kill(pid, SIGTERM);
  EXPECT_FALSE(sock.wait_for("STOPPING=1").empty());
  EXPECT_EQ(wait_exit(pid), 0);
  close(holder);
  fs::remove_all(dir);
}

}  // namespace
