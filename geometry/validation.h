// The one way a config struct's validate() result becomes an error: every problem listed at once.
//
//   throw_if_invalid(config.validate(), "registration config");
//   → std::invalid_argument("invalid registration config:\n  set_size must be in [5, 32]\n  …")
//
// Thread-safe free function.
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace cfrp::geometry {

inline void throw_if_invalid(const std::vector<std::string>& problems, std::string_view what) {
  if (problems.empty()) return;
  std::string msg = "invalid " + std::string(what) + ":";
  for (const auto& p : problems) msg += "\n  " + p;
  throw std::invalid_argument(msg);
}

}  // namespace cfrp::geometry
