#include "store/scan_store.h"

#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

namespace cfrp::store {
namespace {

namespace fs = std::filesystem;

class ScanStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("cfrp_store_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    db_ = dir_ / "scans.db";
  }
  void TearDown() override { fs::remove_all(dir_); }

  static std::vector<std::uint8_t> bytes_of(std::int64_t key, int n) {
    std::vector<std::uint8_t> b(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) b[i] = static_cast<std::uint8_t>(key * 31 + i);
    return b;
  }
  static std::vector<std::uint8_t> read_file(const fs::path& p) {
    std::ifstream in(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  }
  static void write_file(const fs::path& p, const std::vector<std::uint8_t>& b) {
    std::ofstream out(p, std::ios::binary);
    out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
  }
  // Raw SQL on a file, bypassing the store (fixtures).
  static void raw_sql(const fs::path& p, const std::string& sql) {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(p.c_str(), &db), SQLITE_OK);
    char* err = nullptr;
    const int rc = sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err);
    const std::string msg = err != nullptr ? err : "";
    sqlite3_free(err);
    sqlite3_close(db);
    ASSERT_EQ(rc, SQLITE_OK) << msg;
  }
  template <typename F>
  static std::string error_of(F&& f) {
    try {
      f();
    } catch (const StoreError& e) {
      return e.what();
    }
    return "";
  }

  fs::path dir_;
  fs::path db_;
};

TEST_F(ScanStoreTest, NewStoreHasCurrentSchemaAndLifecycleWorks) {
  ScanStore store(db_);
  EXPECT_EQ(store.open_report().schema_version_found, 0);
  EXPECT_EQ(store.open_report().schema_version, ScanStore::kSchemaVersion);
  const std::int64_t id = store.create_scan({"three_hills", "fnv1a64:1", "calib-a", "x = 1"}, 100);
  auto r = store.scan(id);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->state, ScanState::kIdle);
  EXPECT_EQ(r->info.part_name, "three_hills");
  EXPECT_EQ(r->info.calibration, "calib-a");
  EXPECT_EQ(r->info.config_text, "x = 1");
  EXPECT_EQ(r->start_ns, 100);
  EXPECT_FALSE(r->end_ns);
  store.set_state(id, ScanState::kScanning, 200);
  const auto a = bytes_of(1, 100), b = bytes_of(2, 0), c = bytes_of(3, 70000);
  const std::vector<BrickView> first = {{1, a}, {2, b}, {-5, c}};
  EXPECT_EQ(store.checkpoint(id, first).seq, 1);
  // Upsert: key 1 changes, key 7 is new, the others stay.
  const auto a2 = bytes_of(11, 50), d = bytes_of(7, 10);
  const std::vector<BrickView> second = {{1, a2}, {7, d}};
  EXPECT_EQ(store.checkpoint(id, second).seq, 2);
  std::vector<std::int64_t> keys;
  store.for_each_brick(id, [&](std::int64_t k, std::span<const std::uint8_t>) { keys.push_back(k); });
  EXPECT_EQ(keys, (std::vector<std::int64_t>{-5, 1, 2, 7}));
  EXPECT_EQ(*store.brick(id, 1), a2);
  EXPECT_EQ(*store.brick(id, 2), b);
  EXPECT_EQ(*store.brick(id, -5), c);
  EXPECT_FALSE(store.brick(id, 99));
  store.set_state(id, ScanState::kFinalizing, 300);
  store.close_scan(id, ScanState::kDone, R"({"coverage": 0.9})", 400);
  r = store.scan(id);
  EXPECT_EQ(r->state, ScanState::kDone);
  EXPECT_EQ(*r->end_ns, 400);
  EXPECT_EQ(r->summary_json, R"({"coverage": 0.9})");
  EXPECT_EQ(r->checkpoint_seq, 2);
  EXPECT_EQ(r->num_bricks, 4);
  EXPECT_EQ(store.integrity_check(), "ok");
}

TEST_F(ScanStoreTest, ForbiddenTransitionsAndCheckpointsOutsideAScanThrow) {
  ScanStore store(db_);
  const std::int64_t id = store.create_scan({"p", "h", "c", ""});
  const std::vector<BrickView> none;
  EXPECT_NE(error_of([&] { store.checkpoint(id, none); }).find("state idle"), std::string::npos);
  EXPECT_THROW(store.set_state(id, ScanState::kDone), StoreError);
  EXPECT_THROW(store.resume_scan(id), StoreError);
  store.set_state(id, ScanState::kScanning);
  store.close_scan(id, ScanState::kFailed, "");
  EXPECT_THROW(store.set_state(id, ScanState::kScanning), StoreError);
  EXPECT_THROW(store.checkpoint(id, none), StoreError);
  EXPECT_NE(error_of([&] { store.set_state(42, ScanState::kScanning); }).find("no scan with id 42"),
            std::string::npos);
  EXPECT_THROW(store.close_scan(id, ScanState::kScanning, ""), StoreError);
}

TEST_F(ScanStoreTest, RunningScanOfADeadWriterIsInterruptedThenResumedOrClosed) {
  std::int64_t a = 0, b = 0;
  const auto bytes = bytes_of(4, 300);
  {
    ScanStore store(db_);
    a = store.create_scan({"a", "h", "c", ""});
    b = store.create_scan({"b", "h", "c", ""});
    store.set_state(a, ScanState::kScanning);
    store.set_state(b, ScanState::kScanning);
    const std::vector<BrickView> dirty = {{4, bytes}};
    store.checkpoint(a, dirty);
    store.set_state(b, ScanState::kFinalizing);
  }  // the "writer" goes away without closing its scans
  ScanStore store(db_);
  EXPECT_EQ(store.open_report().interrupted_scans, (std::vector<std::int64_t>{a, b}));
  EXPECT_EQ(store.scan(a)->state, ScanState::kInterrupted);
  const ScanRecord resumed = store.resume_scan(a);
  EXPECT_EQ(resumed.state, ScanState::kScanning);
  EXPECT_EQ(resumed.checkpoint_seq, 1);
  EXPECT_EQ(*store.brick(a, 4), bytes);
  const std::vector<BrickView> more = {{5, bytes}};
  EXPECT_EQ(store.checkpoint(a, more).seq, 2);
  store.close_scan(b, ScanState::kDone, "{}");
  EXPECT_EQ(store.scan(b)->state, ScanState::kDone);
}

TEST_F(ScanStoreTest, SecondWriterIsRefusedAndAReaderSeesCommittedData) {
  ScanStore writer(db_);
  const std::int64_t id = writer.create_scan({"p", "h", "c", ""});
  writer.set_state(id, ScanState::kScanning);
  EXPECT_THROW(ScanStore second(db_), StoreBusyError);
  ScanStore reader(db_, {.mode = StoreMode::kReader});
  EXPECT_TRUE(reader.open_report().interrupted_scans.empty());
  EXPECT_EQ(reader.scan(id)->state, ScanState::kScanning);  // a reader does not recover
  const auto bytes = bytes_of(9, 20);
  const std::vector<BrickView> dirty = {{9, bytes}};
  writer.checkpoint(id, dirty);
  EXPECT_EQ(*reader.brick(id, 9), bytes);
  EXPECT_THROW(reader.create_scan({"p", "h", "c", ""}), StoreError);
}

TEST_F(ScanStoreTest, MigratesAVersion1Database) {
  // A version-1 store as the first release wrote it, with a scan that was running.
  raw_sql(db_, R"sql(
PRAGMA journal_mode=WAL;
CREATE TABLE scans(
  id INTEGER PRIMARY KEY, part_name TEXT NOT NULL, mesh_hash TEXT NOT NULL,
  calibration TEXT NOT NULL, config_text TEXT NOT NULL, start_ns INTEGER NOT NULL, end_ns INTEGER,
  state TEXT NOT NULL CHECK(state IN ('idle','scanning','finalizing','done','failed',
                                      'interrupted')),
  summary_json TEXT NOT NULL DEFAULT '');
CREATE TABLE bricks(
  scan_id INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE, key INTEGER NOT NULL,
  data BLOB NOT NULL, updated_ns INTEGER NOT NULL, PRIMARY KEY(scan_id, key));
INSERT INTO scans VALUES(1, 'old', 'fnv1a64:ab', 'cal', 'cfg', 10, 20, 'done', '{"v":1}');
INSERT INTO scans VALUES(2, 'running', 'fnv1a64:cd', 'cal', 'cfg', 30, NULL, 'scanning', '');
INSERT INTO bricks VALUES(2, 77, x'0102030405', 40);
PRAGMA application_id=1128682064;
PRAGMA user_version=1;
)sql");
  {
    // A reader cannot migrate and says so.
    const std::string e = error_of([&] { ScanStore r(db_, {.mode = StoreMode::kReader}); });
    EXPECT_NE(e.find("needs a migration"), std::string::npos) << e;
  }
  ScanStore store(db_);
  EXPECT_EQ(store.open_report().schema_version_found, 1);
  EXPECT_EQ(store.open_report().schema_version, 2);
  EXPECT_EQ(store.open_report().interrupted_scans, (std::vector<std::int64_t>{2}));
  const auto old = store.scan(1);
  ASSERT_TRUE(old);
  EXPECT_EQ(old->state, ScanState::kDone);
  EXPECT_EQ(old->summary_json, R"({"v":1})");
  EXPECT_EQ(old->checkpoint_seq, 0);
  EXPECT_EQ(*store.brick(2, 77), (std::vector<std::uint8_t>{1, 2, 3, 4, 5}));
  store.resume_scan(2);
  const auto bytes = bytes_of(3, 3);
  const std::vector<BrickView> dirty = {{78, bytes}};
  EXPECT_EQ(store.checkpoint(2, dirty).seq, 1);  // the v2 checkpoint log works on old scans
  EXPECT_EQ(store.integrity_check(), "ok");
}

TEST_F(ScanStoreTest, GarbageFileIsAClearErrorAndIsNotModified) {
  std::mt19937 rng(3);
  std::vector<std::uint8_t> garbage(16384);
  for (auto& g : garbage) g = static_cast<std::uint8_t>(rng());
  write_file(db_, garbage);
  for (const StoreMode mode : {StoreMode::kWriter, StoreMode::kReader}) {
    const std::string e = error_of([&] { ScanStore s(db_, {.mode = mode}); });
    EXPECT_NE(e.find(db_.string()), std::string::npos) << e;
    EXPECT_NE(e.find("not a database"), std::string::npos) << e;
  }
  EXPECT_EQ(read_file(db_), garbage);
  // Short text file, and an empty file opened as a reader.
  write_file(db_, {'h', 'e', 'l', 'l', 'o', '\n'});
  EXPECT_THROW(ScanStore s(db_), StoreError);
  write_file(db_, {});
  EXPECT_THROW(ScanStore s(db_, {.mode = StoreMode::kReader}), StoreError);
}

TEST_F(ScanStoreTest, TruncatedFileIsAClearError) {
  {
    ScanStore store(db_);
    const std::int64_t id = store.create_scan({"p", "h", "c", ""});
    store.set_state(id, ScanState::kScanning);
    std::vector<std::vector<std::uint8_t>> bytes;
    std::vector<BrickView> dirty;
    for (int k = 0; k < 300; ++k) bytes.push_back(bytes_of(k, 3000));
    for (int k = 0; k < 300; ++k) dirty.push_back({k, bytes[k]});
    store.checkpoint(id, dirty);
    store.close_scan(id, ScanState::kDone, "");
  }  // closing the last connection folds the WAL into the file
  ASSERT_FALSE(fs::exists(db_.string() + "-wal"));
  const auto full = read_file(db_);
  ASSERT_GT(full.size(), 500000u);
  for (const double fraction : {0.5, 0.9}) {
    auto part = full;
    part.resize(static_cast<std::size_t>(fraction * static_cast<double>(full.size())));
    write_file(db_, part);
    const std::string e = error_of([&] { ScanStore s(db_); });
    EXPECT_NE(e.find(db_.string()), std::string::npos) << fraction << ": " << e;
    EXPECT_TRUE(e.find("damaged") != std::string::npos ||
                e.find("not a valid scan store") != std::string::npos)
        << fraction << ": " << e;
  }
}

TEST_F(ScanStoreTest, ForeignAndNewerDatabasesAreRefused) {
  raw_sql(db_, "CREATE TABLE t(x); INSERT INTO t VALUES(1);");
  std::string e = error_of([&] { ScanStore s(db_); });
  EXPECT_NE(e.find("another application"), std::string::npos) << e;
  fs::remove(db_);
  { ScanStore s(db_); }
  raw_sql(db_, "PRAGMA user_version=99;");
  e = error_of([&] { ScanStore s(db_); });
  EXPECT_NE(e.find("newer"), std::string::npos) << e;
  EXPECT_THROW(ScanStore s(dir_ / "missing.db", {.mode = StoreMode::kReader}), StoreError);
  EXPECT_THROW(ScanStore s(dir_), StoreError);  // a directory
}

TEST_F(ScanStoreTest, PowerLossDurabilityOpensAndWorks) {
  ScanStore store(db_, {.durability = Durability::kPowerLoss, .check_on_open = OpenCheck::kFull});
  const std::int64_t id = store.create_scan({"p", "h", "c", ""});
  store.set_state(id, ScanState::kScanning);
  const auto bytes = bytes_of(1, 1);
  const std::vector<BrickView> dirty = {{1, bytes}};
  EXPECT_EQ(store.checkpoint(id, dirty).seq, 1);
}

TEST(MeshHashTest, Fnv1a64KnownValuesAndFileHash) {
  EXPECT_EQ(fnv1a64_hex({}), "fnv1a64:cbf29ce484222325");
  const std::uint8_t a[] = {'a'};
  EXPECT_EQ(fnv1a64_hex(a), "fnv1a64:af63dc4c8601ec8c");
  const fs::path p = fs::temp_directory_path() / ("cfrp_hash_" + std::to_string(::getpid()));
  { std::ofstream(p, std::ios::binary) << "a"; }
  EXPECT_EQ(mesh_file_hash(p), "fnv1a64:af63dc4c8601ec8c");
  fs::remove(p);
  EXPECT_THROW(mesh_file_hash(p), StoreError);
}

TEST(ScanStateTest, NamesRoundTrip) {
  for (const auto s : {ScanState::kIdle, ScanState::kScanning, ScanState::kFinalizing,
                       ScanState::kDone, ScanState::kFailed, ScanState::kInterrupted}) {
    EXPECT_EQ(parse_scan_state(to_string(s)), s);
  }
  EXPECT_FALSE(parse_scan_state("running"));
}

}  // namespace
}  // namespace cfrp::store
