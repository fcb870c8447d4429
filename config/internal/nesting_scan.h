// Pre-parse guard against hostile nesting. toml++ 3.3 walks the parsed tree recursively (its
// region pass and its destructors), so a small file such as `[a.a.a.a…]` with 50 000 segments
// overflows the stack inside the library before any of our code sees the tree. This scanner reads
// the raw text once, without recursion, and finds where the nesting depth of the tree it would
// produce first exceeds a limit. It over-estimates on purpose (each key segment counts twice, for
// a possible array-of-tables level), so a file it accepts is never deeper than the limit.
//
// Free function, thread-safe.
#pragma once

#include <optional>
#include <string_view>

namespace cfrp::config::internal {

struct TextPosition {
  int line = 0;    // 1-based
  int column = 0;  // 1-based, in bytes
};

// The position where the estimated depth first exceeds max_depth, or nullopt if it never does.
// Works on any bytes (also invalid TOML); never reads past text.
std::optional<TextPosition> find_excess_nesting(std::string_view text, int max_depth);

}  // namespace cfrp::config::internal
