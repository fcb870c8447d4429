// ConfigError: everything wrong with a configuration, reported at once.
//
// Each Issue names the file, the 1-based line and column (0 when the setting is absent from the
// file, e.g. a cross-field check on a default), the key path in TOML notation
// (`sensor.leds[2].gain`) and what is wrong and what would be valid. what() lists one issue per
// line in the compiler-like format `file:line:column: key.path: message`.
//
// Value type; thread-compatible.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

namespace cfrp::config {

struct Issue {
  std::string file;      // path as given, or the name passed to Document::from_string
  int line = 0;          // 1-based; 0 = not located in the file
  int column = 0;        // 1-based; 0 = not located
  std::string key_path;  // e.g. "sensor.leds[2].gain"; empty for file-level problems
  std::string message;   // e.g. "must be > 0, got -3"

  // "file:line:column: key.path: message" (location parts omitted when unknown).
  std::string to_string() const;
};

class ConfigError : public std::runtime_error {
 public:
  explicit ConfigError(std::vector<Issue> errors);

  // Every issue, in file order (located issues by line and column, then unlocated ones).
  const std::vector<Issue>& errors() const { return errors_; }

 private:
  ConfigError(std::vector<Issue> sorted, int tag);
  std::vector<Issue> errors_;
};

}  // namespace cfrp::config
