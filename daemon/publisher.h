// What the daemon tells the world, as one interface: scan status, live map updates and
// snapshots, per-set diagnostics, health, defects. The pipeline calls a Publisher and never knows
// whether DDS (DdsPublisher), a test fake (FakePublisher) or nothing is behind it.
// Commands come back through a CommandSource.
//
// Every publish_* call is non-blocking in the sense of the pipeline: it copies what it needs
// and returns false (the caller counts) when the transport refuses the sample.
// Thread safety: one thread per Publisher (the daemon's publisher stage); FakePublisher is
// thread-safe for tests.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "daemon/dds_bus.h"
#include "store/scan_store.h"

namespace cfrp::daemon {

// Scan states are the store's (store/scan_store.h): one definition for catalogue and topics.
using store::ScanState;

struct DropCounter {
  std::string reason;
  std::uint64_t count = 0;
};

struct StatusReport {
  std::string cell, scan_id;
  ScanState state = ScanState::kIdle;
  std::string message;
  std::uint64_t frames_in = 0, pairs = 0, sets = 0;
  double fps_in = 0, sets_per_s = 0;
  std::vector<DropCounter> dropped;
  double coverage = 0;
  double latency_p50_ms = 0, latency_p99_ms = 0;
  std::int64_t stamp_ns = 0;  // CLOCK_REALTIME
  std::uint64_t last_command_id = 0;  // newest command handled (acknowledgement; 0: none)
};

// One fused surface element as subscribers see it.
struct LiveVoxel {
  std::int64_t key = 0;
  Eigen::Vector3f p_part = Eigen::Vector3f::Zero();  // m
  Eigen::Vector3f direction = Eigen::Vector3f::Zero();
  float azimuth_deg = 0, inclination_deg = 0, confidence = 0;
  std::uint32_t count = 0;
};

struct SetReport {
  std::string scan_id;
  std::uint64_t set_index = 0, reference_frame_id = 0;
  std::uint32_t registered_pixels = 0, accepted_pixels = 0;
  double mean_inclination_deg = 0, processing_ms = 0, latency_ms = 0;
};

struct HealthReport {
  std::string cell;
  bool camera_ok = false, pose_ok = false, illumination_ok = false, store_ok = false;
  std::uint64_t camera_reconnects = 0;
  std::string config_status;
  std::int64_t stamp_ns = 0;
};

struct DefectReport {
  std::string scan_id, kind;
  std::uint32_t viewpoint = 0, defect_index = 0;
  double area_mm2 = 0;
  std::uint32_t area_px = 0;
  Eigen::Vector3f centroid_part = Eigen::Vector3f::Zero();
  std::vector<std::uint32_t> faces;
};

enum class CommandKind { kStartScan, kStopScan, kResumeScan, kCloseScan, kThermoInPosition };
struct Command {
  std::string cell;  // "" = any cell
  CommandKind kind = CommandKind::kStartScan;
  std::string scan_id, part;
  std::uint32_t viewpoint = 0;
  // Non-zero: the daemon acknowledges it in StatusReport::last_command_id and does not carry out
  // a repeat of a recent id, so a sender may resend until acknowledged (send_acknowledged).
  std::uint64_t command_id = 0;
};

class Publisher {
 public:
  virtual ~Publisher() = default;
  virtual bool publish_status(const StatusReport& s) = 0;
  virtual bool publish_map_update(const std::string& scan_id, std::uint64_t seq,
                                  std::span<const LiveVoxel> changed) = 0;
  virtual bool publish_map_snapshot(const std::string& scan_id, std::uint64_t seq,
                                    float voxel_size_m, std::span<const LiveVoxel> all) = 0;
  virtual bool publish_set(const SetReport& s) = 0;
  virtual bool publish_health(const HealthReport& h) = 0;
  virtual bool publish_defect(const DefectReport& d) = 0;
  // True when a map snapshot or map update reader has been matched since the last call (the
  // caller then publishes the pending update and a fresh snapshot, so a late subscriber gets the
  // current map at once rather than the latched one of up to snapshot_period ago plus only the
  // updates after it joined).
  virtual bool map_reader_joined() { return false; }
};

class CommandSource {
 public:
  virtual ~CommandSource() = default;
  // The next pending command, if any; never blocks.
  virtual std::optional<Command> poll() = 0;
};

// Records everything (tests).
class FakePublisher final : public Publisher {
 public:
  bool publish_status(const StatusReport& s) override;
  bool publish_map_update(const std::string& scan_id, std::uint64_t seq,
                          std::span<const LiveVoxel> changed) override;
  bool publish_map_snapshot(const std::string& scan_id, std::uint64_t seq, float voxel_size_m,
                            std::span<const LiveVoxel> all) override;
  bool publish_set(const SetReport& s) override;
  bool publish_health(const HealthReport& h) override;
  bool publish_defect(const DefectReport& d) override;

  struct Snapshot {
    std::string scan_id;
    std::uint64_t seq = 0;
    std::vector<LiveVoxel> voxels;
  };
  std::vector<StatusReport> statuses() const;
  std::vector<Snapshot> updates() const;
  std::optional<Snapshot> last_snapshot() const;
  std::vector<SetReport> sets() const;
  std::vector<HealthReport> health() const;
  std::vector<DefectReport> defects() const;

 private:
  mutable std::mutex mu_;
  std::vector<StatusReport> statuses_;
  std::vector<Snapshot> updates_;
  std::optional<Snapshot> snapshot_;
  std::vector<SetReport> sets_;
  std::vector<HealthReport> health_;
  std::vector<DefectReport> defects_;
};

// Topic names (docs/dds.md).
namespace topics {
inline constexpr const char* kStatus = "cfrp/status";
inline constexpr const char* kMapUpdates = "cfrp/map/updates";
inline constexpr const char* kMapSnapshot = "cfrp/map/snapshot";
inline constexpr const char* kSets = "cfrp/sets";
inline constexpr const char* kHealth = "cfrp/health";
inline constexpr const char* kCommands = "cfrp/commands";
inline constexpr const char* kDefects = "cfrp/defects";
}  // namespace topics

// Publishes on the topics above in `domain` (which must outlive it).
class DdsPublisher final : public Publisher {
 public:
  explicit DdsPublisher(DdsDomain& domain);
  ~DdsPublisher() override;
  bool publish_status(const StatusReport& s) override;
  bool publish_map_update(const std::string& scan_id, std::uint64_t seq,
                          std::span<const LiveVoxel> changed) override;
  bool publish_map_snapshot(const std::string& scan_id, std::uint64_t seq, float voxel_size_m,
                            std::span<const LiveVoxel> all) override;
  bool publish_set(const SetReport& s) override;
  bool publish_health(const HealthReport& h) override;
  bool publish_defect(const DefectReport& d) override;
  bool map_reader_joined() override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Reads cfrp/commands; keeps only those for `cell` (or for any cell).
class DdsCommandSource final : public CommandSource {
 public:
  DdsCommandSource(DdsDomain& domain, std::string cell);
  ~DdsCommandSource() override;
  std::optional<Command> poll() override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Writes cfrp/commands (`cfrp-inspect` tools, PLC bridges, tests).
class DdsCommandSender {
 public:
  explicit DdsCommandSender(DdsDomain& domain);
  ~DdsCommandSender();
  bool send(const Command& c);
  std::uint32_t matched_readers() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

class DdsMapSubscriber;

// A fresh non-zero command id (random, so that two senders do not collide).
std::uint64_t new_command_id();

// Sends `c` (a new_command_id() when its id is 0) and resends it every resend_s until a status
// message acknowledges its id, or until timeout_s. A command written before the daemon's reader
// has discovered the writer is lost without an error (discovery runs on each side separately);
// the daemon ignores repeats of an id it has handled. Returns the acknowledging status, or
// nullopt on timeout. Polls `status` meanwhile (its last_status() stays usable by the caller).
std::optional<StatusReport> send_acknowledged(DdsCommandSender& sender, DdsMapSubscriber& status,
                                              Command c, double timeout_s, double resend_s = 0.5);

// Reads the daemon's status and map topics (`cfrp-inspect view`, tests). Map updates are applied
// to the latest snapshot, so `map()` is the live map as far as this reader knows it. Sequence
// numbers: update k carries the voxels of the bricks changed since update k-1; the snapshot
// tagged k is the whole map as of update k (updates > k go on top of it, in order).
class DdsMapSubscriber {
 public:
  explicit DdsMapSubscriber(DdsDomain& domain);
  ~DdsMapSubscriber();
  // Takes whatever arrived; returns the number of samples taken.
  int poll();
  // Waits up to timeout_ns for any sample, then polls.
  int wait_and_poll(std::int64_t timeout_ns);
  std::optional<StatusReport> last_status() const;
  std::optional<HealthReport> last_health() const;
  const std::string& scan_id() const;
  std::uint64_t snapshots_received() const;
  std::uint64_t updates_received() const;
  std::uint64_t last_seq() const;
  // True when map() is exactly the daemon's map at last_seq(): a snapshot and every update after
  // it. A reader that joined late holds the latched snapshot (up to a snapshot period old) plus
  // the updates since it joined — incomplete — until the fresh snapshot the daemon sends to a
  // new reader arrives; a missed update makes it incomplete until the next snapshot.
  bool map_complete() const;
  float voxel_size_m() const;
  std::vector<LiveVoxel> map() const;  // sorted by key

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::daemon
