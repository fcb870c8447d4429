#include "config/internal/state.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>

namespace cfrp::config::internal {
namespace {

bool is_bare_key(std::string_view key) {
  if (key.empty()) return false;
  return std::all_of(key.begin(), key.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-';
  });
}

std::string quote_key(std::string_view key) {
  if (is_bare_key(key)) return std::string(key);
  std::string q = "\"";
  for (char c : key) {
    if (c == '"' || c == '\\') q += '\\';
    q += c;
  }
  q += '"';
  return q;
}

constexpr std::size_t kMaxSuggestionKeyLength = 128;  // longer keys are not typos
constexpr std::size_t kMaxListedKeys = 12;

}  // namespace

std::string join_path(std::string_view table_path, std::string_view key) {
  std::string p(table_path);
  if (key.empty()) return p;
  if (!p.empty()) p += '.';
  p += quote_key(key);
  return p;
}

std::string index_path(std::string_view array_path, std::size_t index) {
  return std::string(array_path) + "[" + std::to_string(index) + "]";
}

bool path_under(std::string_view path, std::string_view prefix) {
  if (prefix.empty()) return true;
  if (!path.starts_with(prefix)) return false;
  return path.size() == prefix.size() || path[prefix.size()] == '.' || path[prefix.size()] == '[';
}

std::string_view type_name(toml::node_type type) {
  switch (type) {
    case toml::node_type::none:
      return "nothing";
    case toml::node_type::table:
      return "a table";
    case toml::node_type::array:
      return "an array";
    case toml::node_type::string:
      return "a string";
    case toml::node_type::integer:
      return "an integer";
    case toml::node_type::floating_point:
      return "a floating-point number";
    case toml::node_type::boolean:
      return "a boolean";
    case toml::node_type::date:
      return "a date";
    case toml::node_type::time:
      return "a time";
    case toml::node_type::date_time:
      return "a date-time";
  }
  return "an unknown type";
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  auto lower = [](char c) {
    return static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  };
  const std::size_t n = a.size(), m = b.size();
  // Three rolling rows: d[i-2], d[i-1], d[i].
  std::vector<std::size_t> prev2(m + 1), prev(m + 1), cur(m + 1);
  for (std::size_t j = 0; j <= m; ++j) prev[j] = j;
  for (std::size_t i = 1; i <= n; ++i) {
    cur[0] = i;
    for (std::size_t j = 1; j <= m; ++j) {
      const std::size_t cost = lower(a[i - 1]) == lower(b[j - 1]) ? 0 : 1;
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + cost});
      if (i > 1 && j > 1 && lower(a[i - 1]) == lower(b[j - 2]) &&
          lower(a[i - 2]) == lower(b[j - 1])) {
        cur[j] = std::min(cur[j], prev2[j - 2] + 1);  // transposition
      }
    }
    std::swap(prev2, prev);
    std::swap(prev, cur);
  }
  return prev[m];
}

std::optional<std::string> closest(std::string_view word,
                                   const std::vector<std::string_view>& candidates) {
  if (word.size() > kMaxSuggestionKeyLength) return std::nullopt;
  std::optional<std::string> best;
  std::size_t best_d = 0;
  for (std::string_view c : candidates) {
    if (c.size() > kMaxSuggestionKeyLength) continue;
    const std::size_t d = edit_distance(word, c);
    const std::size_t limit = std::clamp<std::size_t>(std::max(word.size(), c.size()) / 3, 1, 4);
    if (d <= limit && (!best || d < best_d)) {
      best = std::string(c);
      best_d = d;
    }
  }
  return best;
}

std::string format_number(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[64];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  if (ec != std::errc()) return std::to_string(v);
  return std::string(buf, end);
}

TableState* DocumentState::state_for(const toml::table* node, std::string path) {
  if (node) {
    if (auto it = by_node.find(node); it != by_node.end()) return it->second;
  }
  TableState& s = tables.emplace_back();
  s.node = node;
  s.path = std::move(path);
  if (node) by_node.emplace(node, &s);
  return &s;
}

void DocumentState::add(const toml::source_region* where, std::string key_path,
                        std::string message) {
  Issue issue;
  issue.file = name;
  if (where && where->begin) {
    issue.line = static_cast<int>(where->begin.line);
    issue.column = static_cast<int>(where->begin.column);
  }
  issue.key_path = std::move(key_path);
  issue.message = std::move(message);
  issues.push_back(std::move(issue));
}

void DocumentState::check_unknown_keys(std::string_view prefix) {
  for (TableState& s : tables) {
    if (!s.node || !path_under(s.path, prefix)) continue;
    std::vector<std::string_view> asked(s.asked.begin(), s.asked.end());
    for (const auto& [key, value] : *s.node) {
      const std::string_view k = key.str();
      if (s.consumed.contains(k) || s.reported.contains(k)) continue;
      s.reported.emplace(k);
      std::string msg = "unknown key";
      if (auto best = closest(k, asked)) {
        msg += " (did you mean '" + *best + "'?)";
      } else if (asked.empty()) {
        msg += s.path.empty() ? " (no settings are read at the top level)"
                              : " (no settings are read in this table)";
      } else {
        msg += "; valid keys here: ";
        for (std::size_t i = 0; i < asked.size() && i < kMaxListedKeys; ++i) {
          msg += (i ? ", " : "") + std::string(asked[i]);
        }
        if (asked.size() > kMaxListedKeys) msg += ", ...";
      }
      add(&key.source(), join_path(s.path, k), std::move(msg));
    }
  }
}

std::vector<Issue> DocumentState::issues_under(std::string_view prefix) const {
  std::vector<Issue> out;
  for (const Issue& i : issues) {
    if (path_under(i.key_path, prefix)) out.push_back(i);
  }
  return out;
}

}  // namespace cfrp::config::internal
