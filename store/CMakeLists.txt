# store: the crash-safe scan store (SQLite, WAL).
cfrp_module(cfrp_store
  SOURCES
    scan_store.cc
    internal/sqlite.cc
  DEPS cfrp_geometry SQLite::SQLite3)
