#include "tests/daemon/cell_harness.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <spawn.h>
#include <sqlite3.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <thread>

#include "mapping/fusion_map.h"
#include "store/scan_store.h"

extern char** environ;

namespace cfrp::daemon::testing {
namespace {

int free_udp_port() {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t n = sizeof a;
  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &n);
  close(fd);
  return ntohs(a.sin_port);
}

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  std::string cell;
  std::istringstream in(line);
  while (std::getline(in, cell, ',')) out.push_back(cell);
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

struct Db {
  explicit Db(const fs::path& file) {
    if (sqlite3_open_v2(file.c_str(), &db, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK)
      ADD_FAILURE() << "cannot open " << file;
  }
  ~Db() { sqlite3_close(db); }
  sqlite3* db = nullptr;
};

}  // namespace

Process::Process(const std::vector<std::string>& args, const fs::path& log,
                 const std::vector<std::string>& env)
    : log_(log) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  std::vector<std::string> env_strings;
  for (char** e = environ; *e; ++e) env_strings.emplace_back(*e);
  for (const auto& e : env) env_strings.push_back(e);
  std::vector<char*> envp;
  for (auto& e : env_strings) envp.push_back(e.data());
  envp.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  if (posix_spawn(&pid_, args[0].c_str(), &fa, nullptr, argv.data(), envp.data()) != 0) {
    ADD_FAILURE() << "cannot start " << args[0];
    pid_ = -1;
  }
  posix_spawn_file_actions_destroy(&fa);
}

Process& Process::operator=(Process&& o) noexcept {
  if (this != &o) {
    if (pid_ > 0 && running()) {
      kill(pid_, SIGKILL);
      wait();
    }
    pid_ = o.pid_;
    log_ = std::move(o.log_);
    status_ = o.status_;
    o.pid_ = -1;
  }
  return *this;
}

Process::~Process() {
  if (pid_ > 0 && running()) {
    kill(pid_, SIGKILL);
    wait();
  }
}

bool Process::running() {
  if (pid_ <= 0 || status_) return false;
  int st = 0;
  if (waitpid(pid_, &st, WNOHANG) == pid_) {
    status_ = WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
    return false;
  }
  return true;
}

void Process::signal(int sig) {
  if (pid_ > 0 && !status_) kill(pid_, sig);
}

int Process::wait(std::chrono::seconds limit) {
  const auto end = std::chrono::steady_clock::now() + limit;
  bool dumped = false;
  while (running()) {
    if (std::chrono::steady_clock::now() > end) {
      if (!dumped) {  // why it did not exit: every thread's stack next to its log
        dumped = true;
        const std::string cmd = "gdb -p " + std::to_string(pid_) +
                                " -batch -ex 'thread apply all bt' > '" + log_.string() +
                                ".stacks' 2>&1";
        if (std::system(cmd.c_str()) != 0) std::fprintf(stderr, "no stacks: %s\n", cmd.c_str());
        std::fprintf(stderr, "process %d did not exit in time; stacks in %s.stacks\n", pid_,
                     log_.c_str());
      }
      kill(pid_, SIGKILL);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return status_.value_or(-1);
}

std::string Process::log() const {
  std::ifstream in(log_);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

bool Process::wait_for_log(const std::string& needle, std::chrono::seconds limit) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    if (log().find(needle) != std::string::npos) return true;
    if (!running()) return log().find(needle) != std::string::npos;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

CellRig::CellRig(const std::string& name) {
  dir_ = fs::temp_directory_path() / ("cfrp-" + name + "-" + std::to_string(getpid()));
  fs::remove_all(dir_);
  fs::create_directories(dir_);
}

CellRig::~CellRig() {
  cell_ = Process();
  if (!::testing::Test::HasFailure()) fs::remove_all(dir_);
}

DdsConfig CellRig::dds() const {
  DdsConfig c;
  c.domain_id = 1 + static_cast<std::uint32_t>(getpid() % 200);
  c.interface_address = "127.0.0.1";
  c.multicast = false;
  c.peers = {"127.0.0.1"};
  c.discovery_tag = "faults-" + std::to_string(getpid());
  return c;
}

bool CellRig::start_cell(const CellOptions& o) {
  options_ = o;
  pose_port_ = free_udp_port();
  const DdsConfig d = dds();
  std::ostringstream c;
  c << "[service]\ncell = \"faults\"\nstore = \"" << store_path().string() << "\"\nreport_dir = \""
    << (dir_ / "reports").string() << "\"\nstatus_period_s = 0.1\n"
    << "[sensor]\nfile = \"" << (dir_ / "sensor.toml").string() << "\"\n"
    << "[sensor.T_flange_camera]\nxyz_mm = [0.0, 45.0, 110.0]\n"
    << "q_wxyz = [0.7071067811865476, 0.0, 0.0, -0.7071067811865476]\n"
    << "[[part]]\nname = \"three_hills\"\nprocedural = \"three_hills\"\n"
    << "[part.T_base_part]\nxyz_mm = [1100.0, 0.0, 350.0]\n"
    << "q_wxyz = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]\n"
    << "[camera]\nid = \"127.0.0.1\"\nwidth = " << o.width << "\nheight = " << o.height << "\n"
    << "[pose]\nbind_address = \"127.0.0.1\"\nport = " << pose_port_
    << "\nrobot_address = \"127.0.0.1\"\n"
    << "[illumination]\nled_index = \"device-time\"\n"
    << "[dds]\ndomain_id = " << d.domain_id << "\ninterface_address = \"127.0.0.1\"\n"
    << "multicast = false\npeers = [\"127.0.0.1\"]\ndiscovery_tag = \"" << d.discovery_tag
    << "\"\n";
  config_ = c.str();
  std::ofstream(config_path()) << config_;
  std::vector<std::string> args = {CFRP_INSPECT_BIN, "sim", "cell", "--part", "three_hills",
                                   "--field", "ud30", "--path", "coverage", "--speed-mps", "0.1",
                                   "--width", std::to_string(o.width), "--height",
                                   std::to_string(o.height), "--prerender-s",
                                   std::to_string(o.prerender_s), "--seconds",
                                   std::to_string(o.seconds), "--pose-port",
                                   std::to_string(pose_port_), "--sensor-out",
                                   (dir_ / "sensor.toml").string(), "--truth-out",
                                   truth_path().string()};
  if (o.loop_path) args.push_back("--loop-path");
  args.insert(args.end(), o.faults.begin(), o.faults.end());
  cell_ = Process(args, dir_ / "cell.log");
  if (!cell_.wait_for_log("sim epoch", std::chrono::seconds(120))) {
    ADD_FAILURE() << "the simulated cell did not start:\n" << cell_.log();
    return false;
  }
  const std::string log = cell_.log();
  const auto at = log.find("sim epoch");
  sim_epoch_ns_ = std::stoll(log.substr(log.find_first_of("0123456789", at)));
  return true;
}

Process CellRig::start_daemon(const std::vector<std::string>& args) {
  std::vector<std::string> a = {CFRP_INSPECTD, "--config", config_path().string()};
  a.insert(a.end(), args.begin(), args.end());
  return Process(a, dir_ / ("daemon-" + std::to_string(++daemons_) + ".log"));
}

std::vector<TruthRow> read_truth(const fs::path& file) {
  std::vector<TruthRow> out;
  std::ifstream in(file);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    const auto f = split(line);
    if (f.size() < 6) continue;
    out.push_back({std::stoll(f[1]), std::stoll(f[2]),
                   Eigen::Vector3d(std::stod(f[3]), std::stod(f[4]), std::stod(f[5]))});
  }
  return out;
}

std::vector<PairRow> read_pairs(const fs::path& file) {
  std::vector<PairRow> out;
  std::ifstream in(file);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    if (line.rfind("frame_id", 0) == 0) continue;  // header of an appended run
    const auto f = split(line);
    if (f.size() < 4) continue;
    PairRow r;
    r.frame_id = std::stoull(f[0]);
    r.device_ts_ns = std::stoll(f[1]);
    r.outcome = f[2];
    r.exposure_mid_host_ns = std::stoll(f[3]);
    if (r.outcome == "paired" && f.size() >= 7)
      r.p = Eigen::Vector3d(std::stod(f[4]), std::stod(f[5]), std::stod(f[6]));
    out.push_back(r);
  }
  return out;
}

std::int64_t live_key(const Eigen::Vector3i& k) {
  return (static_cast<std::int64_t>(k.x()) & 0x1FFFFF) |
         ((static_cast<std::int64_t>(k.y()) & 0x1FFFFF) << 21) |
         ((static_cast<std::int64_t>(k.z()) & 0x1FFFFF) << 42);
}

std::set<std::int64_t> stored_keys(const fs::path& store, std::int64_t scan_id) {
  store::StoreConfig sc;
  sc.mode = store::StoreMode::kReader;
  store::ScanStore s(store, sc);
  mapping::FusionMap map{mapping::FusionMapConfig{}};
  s.for_each_brick(scan_id, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
    map.load_brick(key, bytes);
  });
  std::set<std::int64_t> keys;
  map.for_each_voxel([&](const mapping::FusedVoxel& v) { keys.insert(live_key(v.key)); });
  return keys;
}

std::vector<std::int64_t> checkpoint_times(const fs::path& store, std::int64_t scan_id) {
  Db db(store);
  std::vector<std::int64_t> out;
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db.db, "SELECT at_ns FROM checkpoints WHERE scan_id = ? ORDER BY seq", -1,
                     &st, nullptr);
  sqlite3_bind_int64(st, 1, scan_id);
  while (sqlite3_step(st) == SQLITE_ROW) out.push_back(sqlite3_column_int64(st, 0));
  sqlite3_finalize(st);
  return out;
}

std::string store_integrity(const fs::path& store) {
  Db db(store);
  std::string out;
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db.db, "PRAGMA integrity_check", -1, &st, nullptr);
  while (sqlite3_step(st) == SQLITE_ROW)
    out += reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
  sqlite3_finalize(st);
  return out;
}

std::string scan_state(const fs::path& store, std::int64_t scan_id) {
  Db db(store);
  std::string out;
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db.db, "SELECT state FROM scans WHERE id = ?", -1, &st, nullptr);
  sqlite3_bind_int64(st, 1, scan_id);
  if (sqlite3_step(st) == SQLITE_ROW) out = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
  sqlite3_finalize(st);
  return out;
}

std::set<std::int64_t> keys_of(const std::vector<LiveVoxel>& map) {
  std::set<std::int64_t> k;
  for (const auto& v : map) k.insert(v.key);
  return k;
}

std::int64_t realtime_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace cfrp::daemon::testing
