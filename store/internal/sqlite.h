// Thin RAII wrappers over the SQLite C API, private to cfrp_store. Every failing call throws
// StoreError with the database path, what was being done and SQLite's own message.
//
// Thread-compatible: one Db and its statements belong to one thread at a time.
#pragma once

#include <sqlite3.h>

#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include "store/scan_store.h"

namespace cfrp::store::internal {

class Db {
 public:
  // flags: SQLITE_OPEN_* (READONLY or READWRITE|CREATE); NOMUTEX is added.
  Db(const std::string& path, int flags);
  ~Db();
  Db(const Db&) = delete;
  Db& operator=(const Db&) = delete;

  sqlite3* get() const { return db_; }
  const std::string& path() const { return path_; }
  // Runs one or more statements without results; throws StoreError naming `what`.
  void exec(std::string_view sql, std::string_view what);
  // Runs a statement returning one integer (e.g. a PRAGMA); throws if there is no row.
  std::int64_t query_int(std::string_view sql, std::string_view what);
  // Throws StoreError for rc != SQLITE_OK/ROW/DONE with SQLite's message for this connection.
  void check(int rc, std::string_view what) const;
  [[noreturn]] void fail(int rc, std::string_view what) const;

 private:
  sqlite3* db_ = nullptr;
  std::string path_;
};

// A prepared statement; reset() between uses, bind by 1-based index.
class Stmt {
 public:
  Stmt(Db& db, std::string_view sql);
  ~Stmt();
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;

  Stmt& bind(int i, std::int64_t v);
  Stmt& bind(int i, std::string_view v);
  Stmt& bind_blob(int i, std::span<const std::uint8_t> v);
  Stmt& bind_null(int i);
  // Steps once: true = a row is available, false = done. Throws on error.
  bool step();
  // Steps to completion of a statement without rows.
  void run();
  void reset();

  std::int64_t col_int(int i) const { return sqlite3_column_int64(st_, i); }
  bool col_is_null(int i) const { return sqlite3_column_type(st_, i) == SQLITE_NULL; }
  std::string col_text(int i) const;
  std::span<const std::uint8_t> col_blob(int i) const;

 private:
  Db& db_;
  sqlite3_stmt* st_ = nullptr;
  std::string sql_;
};

// A transaction: BEGIN IMMEDIATE in the constructor, ROLLBACK in the destructor unless
// commit() returned.
class Transaction {
 public:
  explicit Transaction(Db& db);
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void commit();

 private:
  Db& db_;
  bool done_ = false;
};

}  // namespace cfrp::store::internal
