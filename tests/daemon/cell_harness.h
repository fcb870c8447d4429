// Test harness: the live simulated cell (`cfrp-inspect sim cell`) and cfrp-inspectd as real
// processes on loopback, plus what the fault tests read back: the cell's ground truth
// (--truth-out), the daemon's pairing log (--pair-log), its store and its DDS topics.
//
// Everything a test starts is killed when its handle goes out of scope. Thread-compatible.
#pragma once

#include <signal.h>
#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "daemon/dds_bus.h"
#include "daemon/publisher.h"
#include "geometry/pose.h"

namespace cfrp::daemon::testing {

namespace fs = std::filesystem;

// A child process with stdout + stderr in `log`.
class Process {
 public:
  Process() = default;
  Process(const std::vector<std::string>& args, const fs::path& log,
          const std::vector<std::string>& env = {});
  Process(Process&& o) noexcept : pid_(o.pid_), log_(std::move(o.log_)) { o.pid_ = -1; }
  Process& operator=(Process&& o) noexcept;
  ~Process();
  pid_t pid() const { return pid_; }
  bool running();
  void signal(int sig);
  // Waits for the exit (up to `limit`, then SIGKILL); exit code, or 128 + signal.
  int wait(std::chrono::seconds limit = std::chrono::seconds(60));
  std::string log() const;
  // Waits until the log contains `needle` (false on timeout or exit).
  bool wait_for_log(const std::string& needle, std::chrono::seconds limit);

 private:
  pid_t pid_ = -1;
  fs::path log_;
  std::optional<int> status_;
};

struct CellOptions {
  int width = 160, height = 80;
  double prerender_s = 5;
  double seconds = 0;  // 0: until stopped
  // false: the camera stops after the pre-rendered segment; true: `sim cell --loop-path` (frames
  // and poses shuttle over it until stopped: tests that outlast the segment).
  bool loop_path = false;
  std::vector<std::string> faults;  // extra `sim cell` options
};

// A test directory with the simulated cell and a daemon config for it.
class CellRig {
 public:
  explicit CellRig(const std::string& name);
  ~CellRig();
  const fs::path& dir() const { return dir_; }
  DdsConfig dds() const;

  // Starts the cell and waits until it serves (pre-rendering first). Fails the test on error.
  bool start_cell(const CellOptions& o);
  Process& cell() { return cell_; }
  std::int64_t sim_epoch_ns() const { return sim_epoch_ns_; }
  // Starts cfrp-inspectd with `args` (after --config); its log is daemon-<n>.log.
  Process start_daemon(const std::vector<std::string>& args);
  fs::path config_path() const { return dir_ / "cfrp-inspect.toml"; }
  std::string config_text() const { return config_; }
  fs::path store_path() const { return dir_ / "scans.db"; }
  fs::path truth_path() const { return dir_ / "truth.csv"; }
  fs::path pair_log_path() const { return dir_ / "pairs.csv"; }

 private:
  fs::path dir_;
  int pose_port_ = 0;
  std::string config_;
  Process cell_;
  std::int64_t sim_epoch_ns_ = 0;
  int daemons_ = 0;
  CellOptions options_;
};

// One row of the cell's truth file / the daemon's pairing log.
struct TruthRow {
  std::int64_t index = 0, device_ts_ns = 0;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
};
struct PairRow {
  std::uint64_t frame_id = 0;
  std::int64_t device_ts_ns = 0, exposure_mid_host_ns = 0;
  std::string outcome;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();  // paired only
};
std::vector<TruthRow> read_truth(const fs::path& file);
std::vector<PairRow> read_pairs(const fs::path& file);

// The LiveVoxel key of a fused voxel (as the daemon publishes it).
std::int64_t live_key(const Eigen::Vector3i& k);
// Keys of every voxel of store scan `scan_id` (the committed checkpoints).
std::set<std::int64_t> stored_keys(const fs::path& store, std::int64_t scan_id);
// Checkpoint times (UNIX ns) of a scan, oldest first, read with SQLite directly.
std::vector<std::int64_t> checkpoint_times(const fs::path& store, std::int64_t scan_id);
std::string store_integrity(const fs::path& store);  // PRAGMA integrity_check
std::string scan_state(const fs::path& store, std::int64_t scan_id);

std::set<std::int64_t> keys_of(const std::vector<LiveVoxel>& map);
std::int64_t realtime_ns();

}  // namespace cfrp::daemon::testing
