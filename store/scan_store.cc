#include "store/scan_store.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <optional>

#include "store/internal/sqlite.h"

namespace cfrp::store {
namespace {

using internal::Db;
using internal::Stmt;
using internal::Transaction;

constexpr std::array<const char*, 6> kStateNames = {"idle",  "scanning", "finalizing",
                                                    "done",  "failed",   "interrupted"};

// Schema version 1: the catalogue and the bricks.
constexpr const char* kSchemaV1 = R"sql(
CREATE TABLE scans(
  id INTEGER PRIMARY KEY,
  part_name TEXT NOT NULL,
  mesh_hash TEXT NOT NULL,
  calibration TEXT NOT NULL,
  config_text TEXT NOT NULL,
  start_ns INTEGER NOT NULL,
  end_ns INTEGER,
  state TEXT NOT NULL CHECK(state IN ('idle','scanning','finalizing','done','failed',
                                      'interrupted')),
  summary_json TEXT NOT NULL DEFAULT '');
CREATE TABLE bricks(
  scan_id INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
  key INTEGER NOT NULL,
  data BLOB NOT NULL,
  updated_ns INTEGER NOT NULL,
  PRIMARY KEY(scan_id, key));
)sql";

// migrations[i] takes the schema from version i + 1 to i + 2.
constexpr std::array<const char*, 1> kMigrations = {
    // v1 → v2: checkpoint sequence per scan and a log of checkpoints.
    R"sql(
ALTER TABLE scans ADD COLUMN checkpoint_seq INTEGER NOT NULL DEFAULT 0;
ALTER TABLE scans ADD COLUMN last_checkpoint_ns INTEGER;
CREATE TABLE checkpoints(
  scan_id INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
  seq INTEGER NOT NULL,
  at_ns INTEGER NOT NULL,
  bricks INTEGER NOT NULL,
  PRIMARY KEY(scan_id, seq));
)sql",
};
static_assert(kMigrations.size() + 1 == ScanStore::kSchemaVersion);

constexpr const char* kScanColumns =
    "id, part_name, mesh_hash, calibration, config_text, start_ns, end_ns, state, summary_json, "
    "checkpoint_seq, (SELECT count(*) FROM bricks b WHERE b.scan_id = scans.id)";

bool is_terminal(ScanState s) { return s == ScanState::kDone || s == ScanState::kFailed; }

bool transition_allowed(ScanState from, ScanState to) {
  using S = ScanState;
  switch (from) {
    case S::kIdle:
      return to == S::kScanning || to == S::kFailed;
    case S::kScanning:
      return to == S::kFinalizing || to == S::kDone || to == S::kFailed || to == S::kInterrupted;
    case S::kFinalizing:
      return to == S::kDone || to == S::kFailed || to == S::kInterrupted;
    case S::kInterrupted:
      return to == S::kScanning || to == S::kDone || to == S::kFailed;
    case S::kDone:
    case S::kFailed:
      return false;
  }
  return false;
}

// Exclusive advisory lock on "<file>.lock", held for the lifetime of a writer.
class WriterLock {
 public:
  explicit WriterLock(const std::filesystem::path& db_file) {
    const std::string lock_path = db_file.string() + ".lock";
    fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) {
      throw StoreError("scan store " + db_file.string() + ": cannot open lock file " + lock_path +
                       ": " + std::strerror(errno));
    }
    if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
      const int err = errno;
      ::close(fd_);
      fd_ = -1;
      if (err == EWOULDBLOCK) {
        throw StoreBusyError("scan store " + db_file.string() +
                             " is open for writing by another process (lock " + lock_path +
                             "); open it as a reader");
      }
      throw StoreError("scan store " + db_file.string() + ": cannot lock " + lock_path + ": " +
                       std::strerror(err));
    }
  }
  ~WriterLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  WriterLock(const WriterLock&) = delete;
  WriterLock& operator=(const WriterLock&) = delete;

 private:
  int fd_ = -1;
};

}  // namespace

const char* to_string(ScanState state) { return kStateNames[static_cast<int>(state)]; }

std::optional<ScanState> parse_scan_state(std::string_view name) {
  for (std::size_t i = 0; i < kStateNames.size(); ++i) {
    if (name == kStateNames[i]) return static_cast<ScanState>(i);
  }
  return std::nullopt;
}

TimeNs now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

struct ScanStore::Impl {
  std::filesystem::path file;
  StoreConfig config;
  std::optional<WriterLock> lock;
  std::optional<Db> db;
  OpenReport report;

  std::string where() const { return "scan store " + file.string(); }
  void require_writer(const char* what) const {
    if (config.mode != StoreMode::kWriter) {
      throw StoreError(where() + ": " + what + " needs a writer (the store is open as a reader)");
    }
  }

  static ScanRecord read_record(const Stmt& st) {
    ScanRecord r;
    r.id = st.col_int(0);
    r.info.part_name = st.col_text(1);
    r.info.mesh_hash = st.col_text(2);
    r.info.calibration = st.col_text(3);
    r.info.config_text = st.col_text(4);
    r.start_ns = st.col_int(5);
    if (!st.col_is_null(6)) r.end_ns = st.col_int(6);
    r.state = parse_scan_state(st.col_text(7)).value_or(ScanState::kFailed);
    r.summary_json = st.col_text(8);
    r.checkpoint_seq = st.col_int(9);
    r.num_bricks = st.col_int(10);
    return r;
  }

  std::optional<ScanRecord> get(std::int64_t id) {
    Stmt st(*db, std::string("SELECT ") + kScanColumns + " FROM scans WHERE id = ?");
    st.bind(1, id);
    if (!st.step()) return std::nullopt;
    return read_record(st);
  }

  ScanRecord get_or_throw(std::int64_t id) {
    auto r = get(id);
    if (!r) throw StoreError(where() + ": no scan with id " + std::to_string(id));
    return *r;
  }

  void open();
  void check_integrity(OpenCheck check);
  void migrate(int from);
  void recover();
};

void ScanStore::Impl::check_integrity(OpenCheck check) {
  if (check == OpenCheck::kNone) return;
  const char* pragma = check == OpenCheck::kQuick ? "PRAGMA quick_check" : "PRAGMA integrity_check";
  Stmt st(*db, pragma);
  std::string problems;
  int lines = 0;
  while (st.step()) {
    const std::string line = st.col_text(0);
    if (line == "ok") continue;
    if (lines++ < 5) problems += "\n  " + line;
  }
  if (lines > 0) {
    throw StoreError(where() + ": the database is damaged (" + pragma + " found " +
                     std::to_string(lines) + " problem(s)):" + problems);
  }
}

void ScanStore::Impl::open() {
  const bool writer = config.mode == StoreMode::kWriter;
  std::error_code ec;
  const bool exists = std::filesystem::exists(file, ec);
  if (exists && !std::filesystem::is_regular_file(file, ec)) {
    throw StoreError(where() + ": not a regular file");
  }
  if (!writer && !exists) throw StoreError(where() + ": no such file");
  if (writer) lock.emplace(file);
  db.emplace(file.string(), writer ? SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE
                                   : SQLITE_OPEN_READONLY);
  sqlite3_busy_timeout(db->get(), config.busy_timeout_ms);
  // Refuse what the store's own SQL could misread: foreign and newer databases. These reads are
  // the first to touch the file; a non-database fails here with SQLITE_NOTADB.
  const std::int64_t app_id = db->query_int("PRAGMA application_id", "reading the header");
  const std::int64_t version = db->query_int("PRAGMA user_version", "reading the header");
  const std::int64_t objects =
      db->query_int("SELECT count(*) FROM sqlite_schema", "reading the schema");
  const bool empty = app_id == 0 && version == 0 && objects == 0;
  if (!empty && app_id != kApplicationId) {
    throw StoreError(where() + ": an SQLite database of another application (application_id " +
                     std::to_string(app_id) + "), not a cfrp-inspect scan store");
  }
  if (version > kSchemaVersion) {
    throw StoreError(where() + ": schema version " + std::to_string(version) +
                     " is newer than this program's (" + std::to_string(kSchemaVersion) +
                     "); use a newer cfrp-inspect");
  }
  report.schema_version_found = static_cast<int>(version);
  if (!empty) check_integrity(config.check_on_open);
  if (!writer) {
    if (empty) throw StoreError(where() + ": empty file, not a scan store");
    if (version < kSchemaVersion) {
      throw StoreError(where() + ": schema version " + std::to_string(version) +
                       " needs a migration to " + std::to_string(kSchemaVersion) +
                       "; open the store for writing once");
    }
    report.schema_version = static_cast<int>(version);
    return;
  }
  const std::string mode =
      [&] {
        Stmt st(*db, "PRAGMA journal_mode=WAL");
        return st.step() ? st.col_text(0) : std::string();
      }();
  if (mode != "wal") throw StoreError(where() + ": cannot switch to WAL mode (got " + mode + ")");
  db->exec(config.durability == Durability::kPowerLoss ? "PRAGMA synchronous=FULL"
                                                       : "PRAGMA synchronous=NORMAL",
           "setting synchronous");
  db->exec("PRAGMA foreign_keys=ON", "enabling foreign keys");
  migrate(static_cast<int>(version));
  report.schema_version = kSchemaVersion;
  recover();
}

void ScanStore::Impl::migrate(int from) {
  if (from == kSchemaVersion) return;
  Transaction tx(*db);
  if (from == 0) {
    db->exec(kSchemaV1, "creating the schema");
    db->exec("PRAGMA application_id=" + std::to_string(kApplicationId), "setting application_id");
    from = 1;
  }
  for (int v = from; v < kSchemaVersion; ++v) {
    db->exec(kMigrations[v - 1],
             "migrating the schema from version " + std::to_string(v) + " to " +
                 std::to_string(v + 1));
  }
  db->exec("PRAGMA user_version=" + std::to_string(kSchemaVersion), "setting user_version");
  tx.commit();
}

void ScanStore::Impl::recover() {
  // We hold the writer lock: scans still running belong to a writer that died.
  Transaction tx(*db);
  Stmt st(*db,
          "UPDATE scans SET state = 'interrupted' WHERE state IN ('scanning', 'finalizing') "
          "RETURNING id");
  while (st.step()) report.interrupted_scans.push_back(st.col_int(0));
  st.reset();
  tx.commit();
  std::sort(report.interrupted_scans.begin(), report.interrupted_scans.end());
}

ScanStore::ScanStore(const std::filesystem::path& file, const StoreConfig& config)
    : impl_(std::make_unique<Impl>()) {
  impl_->file = file;
  impl_->config = config;
  impl_->open();
}

ScanStore::~ScanStore() = default;

const OpenReport& ScanStore::open_report() const { return impl_->report; }
const std::filesystem::path& ScanStore::path() const { return impl_->file; }

std::int64_t ScanStore::create_scan(const ScanInfo& info, TimeNs start_ns) {
  impl_->require_writer("create_scan");
  Stmt st(*impl_->db,
          "INSERT INTO scans(part_name, mesh_hash, calibration, config_text, start_ns, state) "
          "VALUES(?, ?, ?, ?, ?, 'idle') RETURNING id");
  st.bind(1, info.part_name).bind(2, info.mesh_hash).bind(3, info.calibration);
  st.bind(4, info.config_text).bind(5, start_ns);
  if (!st.step()) throw StoreError(impl_->where() + ": inserting a scan returned no id");
  const std::int64_t id = st.col_int(0);
  st.reset();
  return id;
}

void ScanStore::set_state(std::int64_t scan_id, ScanState state, TimeNs at_ns) {
  impl_->require_writer("set_state");
  Transaction tx(*impl_->db);
  const ScanRecord r = impl_->get_or_throw(scan_id);
  if (!transition_allowed(r.state, state)) {
    throw StoreError(impl_->where() + ": scan " + std::to_string(scan_id) + " cannot go from " +
                     to_string(r.state) + " to " + to_string(state));
  }
  Stmt st(*impl_->db, "UPDATE scans SET state = ?, end_ns = ? WHERE id = ?");
  st.bind(1, to_string(state));
  if (is_terminal(state)) {
    st.bind(2, at_ns);
  } else {
    st.bind_null(2);
  }
  st.bind(3, scan_id);
  st.run();
  tx.commit();
}

void ScanStore::set_summary(std::int64_t scan_id, std::string_view summary_json) {
  impl_->require_writer("set_summary");
  Transaction tx(*impl_->db);
  impl_->get_or_throw(scan_id);
  Stmt st(*impl_->db, "UPDATE scans SET summary_json = ? WHERE id = ?");
  st.bind(1, summary_json).bind(2, scan_id);
  st.run();
  tx.commit();
}

ScanRecord ScanStore::resume_scan(std::int64_t scan_id) {
  const ScanRecord r = impl_->get_or_throw(scan_id);
  if (r.state != ScanState::kInterrupted) {
    throw StoreError(impl_->where() + ": scan " + std::to_string(scan_id) + " is " +
                     to_string(r.state) + ", only an interrupted scan can be resumed");
  }
  set_state(scan_id, ScanState::kScanning);
  return impl_->get_or_throw(scan_id);
}

void ScanStore::close_scan(std::int64_t scan_id, ScanState final_state,
                           std::string_view summary_json, TimeNs at_ns) {
  impl_->require_writer("close_scan");
  if (!is_terminal(final_state)) {
    throw StoreError(impl_->where() + ": close_scan needs done or failed, not " +
                     to_string(final_state));
  }
  Transaction tx(*impl_->db);
  const ScanRecord r = impl_->get_or_throw(scan_id);
  if (!transition_allowed(r.state, final_state)) {
    throw StoreError(impl_->where() + ": scan " + std::to_string(scan_id) + " is " +
                     to_string(r.state) + " and cannot be closed as " + to_string(final_state));
  }
  Stmt st(*impl_->db,
          "UPDATE scans SET state = ?, end_ns = ?, summary_json = ? WHERE id = ?");
  st.bind(1, to_string(final_state)).bind(2, at_ns).bind(3, summary_json).bind(4, scan_id);
  st.run();
  tx.commit();
}

std::optional<ScanRecord> ScanStore::scan(std::int64_t scan_id) const {
  return impl_->get(scan_id);
}

std::vector<ScanRecord> ScanStore::list_scans() const {
  Stmt st(*impl_->db, std::string("SELECT ") + kScanColumns + " FROM scans ORDER BY id");
  std::vector<ScanRecord> out;
  while (st.step()) out.push_back(Impl::read_record(st));
  return out;
}

CheckpointResult ScanStore::checkpoint(std::int64_t scan_id, std::span<const BrickView> dirty,
                                       TimeNs at_ns) {
  impl_->require_writer("checkpoint");
  Db& db = *impl_->db;
  Transaction tx(db);
  const ScanRecord r = impl_->get_or_throw(scan_id);
  if (r.state != ScanState::kScanning && r.state != ScanState::kFinalizing) {
    throw StoreError(impl_->where() + ": checkpoint of scan " + std::to_string(scan_id) +
                     " in state " + to_string(r.state) + " (needs scanning or finalizing)");
  }
  Stmt up(db,
          "INSERT INTO bricks(scan_id, key, data, updated_ns) VALUES(?, ?, ?, ?) "
          "ON CONFLICT(scan_id, key) DO UPDATE SET data = excluded.data, "
          "updated_ns = excluded.updated_ns");
  for (const BrickView& b : dirty) {
    up.bind(1, scan_id).bind(2, b.key).bind_blob(3, b.bytes).bind(4, at_ns);
    up.run();
  }
  const std::int64_t seq = r.checkpoint_seq + 1;
  Stmt sc(db, "UPDATE scans SET checkpoint_seq = ?, last_checkpoint_ns = ? WHERE id = ?");
  sc.bind(1, seq).bind(2, at_ns).bind(3, scan_id);
  sc.run();
  Stmt log(db, "INSERT INTO checkpoints(scan_id, seq, at_ns, bricks) VALUES(?, ?, ?, ?)");
  log.bind(1, scan_id).bind(2, seq).bind(3, at_ns).bind(4, static_cast<std::int64_t>(dirty.size()));
  log.run();
  tx.commit();
  return {seq, dirty.size()};
}

void ScanStore::for_each_brick(
    std::int64_t scan_id,
    const std::function<void(std::int64_t, std::span<const std::uint8_t>)>& fn) const {
  Stmt st(*impl_->db, "SELECT key, data FROM bricks WHERE scan_id = ? ORDER BY key");
  st.bind(1, scan_id);
  while (st.step()) fn(st.col_int(0), st.col_blob(1));
}

std::optional<std::vector<std::uint8_t>> ScanStore::brick(std::int64_t scan_id,
                                                          std::int64_t key) const {
  Stmt st(*impl_->db, "SELECT data FROM bricks WHERE scan_id = ? AND key = ?");
  st.bind(1, scan_id).bind(2, key);
  if (!st.step()) return std::nullopt;
  const auto b = st.col_blob(0);
  return std::vector<std::uint8_t>(b.begin(), b.end());
}

std::string ScanStore::integrity_check() const {
  Stmt st(*impl_->db, "PRAGMA integrity_check");
  std::string out;
  while (st.step()) {
    if (!out.empty()) out += "\n";
    out += st.col_text(0);
  }
  return out;
}

std::string fnv1a64_hex(std::span<const std::uint8_t> bytes) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (const std::uint8_t b : bytes) {
    h ^= b;
    h *= 0x100000001b3ull;
  }
  static const char* kHex = "0123456789abcdef";
  std::string out = "fnv1a64:";
  for (int i = 15; i >= 0; --i) out += kHex[(h >> (4 * i)) & 0xf];
  return out;
}

std::string mesh_file_hash(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw StoreError("mesh_file_hash: cannot read " + file.string());
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)),
                                  std::istreambuf_iterator<char>());
  if (in.bad()) throw StoreError("mesh_file_hash: error reading " + file.string());
  return fnv1a64_hex(bytes);
}

}  // namespace cfrp::store
