// Document: one parsed TOML configuration and the record of what was read from it.
//
//   auto doc = config::Document::from_file("/etc/cfrp-inspect/cfrp-inspect.toml");
//   read(doc.table("sensor"), cfg.sensor);      // see table.h
//   read(doc.table("mapping"), cfg.mapping);
//   doc.finish();   // throws ConfigError listing every problem and every unknown key
//
// Parsing throws ConfigError at once for unreadable files, TOML syntax errors (with file:line:
// column and the parser's description), duplicate keys, files over kMaxFileBytes and nesting
// deeper than kMaxNestingDepth. Everything else is collected until finish().
//
// Movable, not copyable; Tables obtained from it stay valid across moves. Thread-compatible.
#pragma once

#include <cstddef>
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "config/config_error.h"
#include "config/table.h"

namespace cfrp::config {

inline constexpr std::size_t kMaxFileBytes = 1 << 20;  // 1 MiB
inline constexpr int kMaxNestingDepth = 64;            // tables + arrays, estimated

class Document {
 public:
  static Document from_file(const std::filesystem::path& path);
  // `name` stands for the file in messages; relative get_path() values stay relative.
  static Document from_string(std::string_view toml, std::string name = "<string>");

  Document(Document&&) noexcept;
  Document& operator=(Document&&) noexcept;
  ~Document();

  Table root() const;
  Table table(std::string_view key) const { return root().table(key); }

  // Reports every key nobody read, then throws ConfigError with all issues, if any.
  void finish() const;

  const std::string& name() const;

 private:
  explicit Document(std::unique_ptr<internal::DocumentState> state);
  friend std::vector<std::string> changed_tables(const Document& a, const Document& b);

  std::unique_ptr<internal::DocumentState> state_;
};

// Top-level keys (normally tables) whose content differs between a and b, including keys present
// in only one of them; sorted. Formatting, comments and key order do not count. For reload: the
// daemon restarts only the subsystems named here.
std::vector<std::string> changed_tables(const Document& a, const Document& b);

}  // namespace cfrp::config
