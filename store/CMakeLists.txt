# store: the crash-safe scan store (SQLite, WAL).
