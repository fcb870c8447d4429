// ScanStore: the crash-safe scan store, one SQLite database file in WAL mode (docs/store.md).
//
// It holds a catalogue of scans (part, mesh hash, calibration used, config text, start/end time,
// state, summary JSON) and, per scan, the fused map as opaque *bricks*: (int64 key, bytes). The
// store never interprets brick bytes (their encoding is versioned by the map that writes them).
//
// Durability: checkpoint() writes a set of dirty bricks in one transaction; when it returns, the
// whole set is committed or, after a crash inside it, none of it is. With Durability::kProcessCrash
// (PRAGMA synchronous=NORMAL in WAL) a committed checkpoint survives the process being killed at
// any moment (kill -9); with kPowerLoss (synchronous=FULL, one fsync of the WAL per commit) it
// also survives an OS crash or power loss.
//
// Writers and readers: a writer open (StoreMode::kWriter, the daemon) takes an exclusive advisory
// lock on "<file>.lock" (flock; released by the kernel when the process dies) — a second writer
// gets StoreBusyError. Only a writer recovers: scans found in state scanning or finalizing belong
// to a dead writer and are marked interrupted (open_report() lists them); they can then be resumed
// (resume_scan() + load_bricks()) or closed (close_scan()). A writer also migrates an older schema
// (PRAGMA user_version) to kSchemaVersion. Readers (StoreMode::kReader, report tools) may open
// while a writer runs and see the last committed checkpoint.
//
// Hostile input: a file that is not an SQLite database, is truncated or corrupt, belongs to
// another application, or has a newer schema throws StoreError with the path and the reason;
// nothing is written to it.
//
// Times are UNIX epoch nanoseconds (system clock). Thread-compatible: one ScanStore per thread.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace cfrp::store {

class StoreError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
// Another live process holds the writer lock.
class StoreBusyError : public StoreError {
 public:
  using StoreError::StoreError;
};

enum class ScanState { kIdle, kScanning, kFinalizing, kDone, kFailed, kInterrupted };
const char* to_string(ScanState state);  // "idle", "scanning", ...
std::optional<ScanState> parse_scan_state(std::string_view name);

enum class Durability {
  kProcessCrash,  // synchronous=NORMAL: survives kill -9 of the process (default)
  kPowerLoss,     // synchronous=FULL: also survives OS crash / power loss (fsync per commit)
};
enum class StoreMode { kWriter, kReader };
enum class OpenCheck { kNone, kQuick, kFull };  // PRAGMA quick_check / integrity_check on open

struct StoreConfig {
  StoreMode mode = StoreMode::kWriter;
  Durability durability = Durability::kProcessCrash;
  OpenCheck check_on_open = OpenCheck::kQuick;
  int busy_timeout_ms = 5000;  // wait for SQLite locks held by another connection
};

using TimeNs = std::int64_t;  // UNIX epoch nanoseconds
TimeNs now_ns();

struct ScanInfo {
  std::string part_name;
  std::string mesh_hash;    // mesh_file_hash() of the mesh file
  std::string calibration;  // identifier or text of the calibration used
  std::string config_text;  // the effective configuration (TOML)
};

struct ScanRecord {
  std::int64_t id = 0;
  ScanInfo info;
  TimeNs start_ns = 0;
  std::optional<TimeNs> end_ns;
  ScanState state = ScanState::kIdle;
  std::string summary_json;         // "" until set
  std::int64_t checkpoint_seq = 0;  // number of committed checkpoints
  std::int64_t num_bricks = 0;
};

struct BrickView {
  std::int64_t key = 0;
  std::span<const std::uint8_t> bytes;
};

struct OpenReport {
  int schema_version_found = 0;  // 0 = new file
  int schema_version = 0;        // after migration
  std::vector<std::int64_t> interrupted_scans;  // marked interrupted by this open
};

struct CheckpointResult {
  std::int64_t seq = 0;  // checkpoint sequence number of the scan (1, 2, ...)
  std::size_t bricks_written = 0;
};

class ScanStore {
 public:
  static constexpr int kSchemaVersion = 2;
  static constexpr std::int32_t kApplicationId = 0x43465250;  // "CFRP"

  // Opens or (writer only) creates the store. Throws StoreError / StoreBusyError.
  explicit ScanStore(const std::filesystem::path& file, const StoreConfig& config = {});
  ~ScanStore();
  ScanStore(const ScanStore&) = delete;
  ScanStore& operator=(const ScanStore&) = delete;

  const OpenReport& open_report() const;
  const std::filesystem::path& path() const;

  // --- catalogue (writer only for the mutating calls) ---
  // New scan in state idle; returns its id.
  std::int64_t create_scan(const ScanInfo& info, TimeNs start_ns = now_ns());
  // Allowed transitions: idle→scanning; scanning→finalizing|done|failed|interrupted;
  // finalizing→done|failed|interrupted; interrupted→scanning (resume). Terminal states set
  // end_ns. Throws StoreError for an unknown scan or a forbidden transition.
  void set_state(std::int64_t scan_id, ScanState state, TimeNs at_ns = now_ns());
  void set_summary(std::int64_t scan_id, std::string_view summary_json);
  // interrupted → scanning; returns the record (its bricks: load_bricks()).
  ScanRecord resume_scan(std::int64_t scan_id);
  // interrupted|scanning|finalizing → done or failed, with a summary (may be "").
  void close_scan(std::int64_t scan_id, ScanState final_state, std::string_view summary_json,
                  TimeNs at_ns = now_ns());
  std::optional<ScanRecord> scan(std::int64_t scan_id) const;
  std::vector<ScanRecord> list_scans() const;  // by id

  // --- fused map ---
  // Upserts the bricks in one transaction and advances the scan's checkpoint_seq. The scan must
  // be scanning or finalizing. Keys must be unique within one call.
  CheckpointResult checkpoint(std::int64_t scan_id, std::span<const BrickView> dirty,
                              TimeNs at_ns = now_ns());
  // Calls fn(key, bytes) for every brick of the scan in key order (bytes valid during the call).
  void for_each_brick(std::int64_t scan_id,
                      const std::function<void(std::int64_t, std::span<const std::uint8_t>)>& fn)
      const;
  std::optional<std::vector<std::uint8_t>> brick(std::int64_t scan_id, std::int64_t key) const;

  // "ok" or SQLite's list of problems (PRAGMA integrity_check).
  std::string integrity_check() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Hash of a mesh file's bytes for ScanInfo::mesh_hash: "fnv1a64:" + 16 lowercase hex digits
// (FNV-1a, 64 bit). An identity check (same file → same hash), not a cryptographic one.
// Throws StoreError when the file cannot be read.
std::string mesh_file_hash(const std::filesystem::path& file);
std::string fnv1a64_hex(std::span<const std::uint8_t> bytes);

}  // namespace cfrp::store
