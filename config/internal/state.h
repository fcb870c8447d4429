// Private state shared by Document and Table: the parsed tree, which keys each table's reader
// asked for and read, and the issues collected so far.
#pragma once

#include <toml++/toml.h>

#include <deque>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "config/config_error.h"

namespace cfrp::config::internal {

struct TableState {
  const toml::table* node = nullptr;            // nullptr: the table is absent from the file
  std::string path;                             // "" for the root, "sensor.leds[2]"
  std::set<std::string, std::less<>> asked;     // keys a reader asked about (for suggestions)
  std::set<std::string, std::less<>> consumed;  // keys a reader read
  std::set<std::string, std::less<>> reported;  // unknown keys already reported
};

struct DocumentState {
  std::string name;
  std::filesystem::path base_dir;  // for relative paths; empty for strings
  toml::table root;
  std::deque<TableState> tables;  // stable addresses
  std::map<const toml::table*, TableState*> by_node;
  std::vector<Issue> issues;

  TableState* state_for(const toml::table* node, std::string path);
  void add(const toml::source_region* where, std::string key_path, std::string message);
  // Records every unread key in the tables under `prefix` (a table path).
  void check_unknown_keys(std::string_view prefix);
  std::vector<Issue> issues_under(std::string_view prefix) const;
};

// Key path helpers: keys that are not bare TOML keys are quoted.
std::string join_path(std::string_view table_path, std::string_view key);
std::string index_path(std::string_view array_path, std::size_t index);
bool path_under(std::string_view path, std::string_view prefix);

// "a string", "an integer", ... for messages.
std::string_view type_name(toml::node_type type);

// Optimal-string-alignment edit distance, case-insensitive.
std::size_t edit_distance(std::string_view a, std::string_view b);
// The candidate closest to `word` if it is close enough to be a plausible typo.
std::optional<std::string> closest(std::string_view word,
                                   const std::vector<std::string_view>& candidates);

// Shortest round-trip text of a number ("0.15", "1e+300", "nan").
std::string format_number(double v);

}  // namespace cfrp::config::internal
