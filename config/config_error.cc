#include "config/config_error.h"

#include <algorithm>
#include <cmath>

#include "config/internal/state.h"
#include "config/table.h"

namespace cfrp::config {
namespace {

constexpr std::size_t kMaxIssuesInMessage = 50;

std::vector<Issue> in_file_order(std::vector<Issue> issues) {
  std::stable_sort(issues.begin(), issues.end(), [](const Issue& a, const Issue& b) {
    const bool a_unlocated = a.line == 0, b_unlocated = b.line == 0;
    if (a_unlocated != b_unlocated) return b_unlocated;
    if (a.line != b.line) return a.line < b.line;
    return a.column < b.column;
  });
  return issues;
}

std::string join(const std::vector<Issue>& issues) {
  std::string s;
  for (std::size_t i = 0; i < issues.size() && i < kMaxIssuesInMessage; ++i) {
    if (i) s += '\n';
    s += issues[i].to_string();
  }
  if (issues.size() > kMaxIssuesInMessage) {
    s += "\n... and " + std::to_string(issues.size() - kMaxIssuesInMessage) + " more errors";
  }
  if (issues.empty()) s = "invalid configuration";
  return s;
}

}  // namespace

std::string Issue::to_string() const {
  std::string s = file;
  if (line > 0) {
    s += ':' + std::to_string(line);
    if (column > 0) s += ':' + std::to_string(column);
  }
  s += ": ";
  if (!key_path.empty()) s += key_path + ": ";
  s += message;
  return s;
}

ConfigError::ConfigError(std::vector<Issue> errors)
    : ConfigError(in_file_order(std::move(errors)), 0) {}

ConfigError::ConfigError(std::vector<Issue> sorted, int /*tag*/)
    : std::runtime_error(join(sorted)), errors_(std::move(sorted)) {}

bool Range::contains(double v) const {
  if (min_open ? !(v > min) : !(v >= min)) return false;
  if (max_open ? !(v < max) : !(v <= max)) return false;
  return true;
}

std::string Range::describe() const {
  using internal::format_number;
  const bool has_min = std::isfinite(min), has_max = std::isfinite(max);
  if (has_min && has_max) {
    return "must be in " + std::string(min_open ? "(" : "[") + format_number(min) + ", " +
           format_number(max) + (max_open ? ")" : "]");
  }
  if (has_min) return std::string("must be ") + (min_open ? "> " : ">= ") + format_number(min);
  if (has_max) return std::string("must be ") + (max_open ? "< " : "<= ") + format_number(max);
  return "must be a number";
}

}  // namespace cfrp::config
