#include "config/table.h"

#include <cmath>
#include <numbers>
#include <stdexcept>

#include "config/config_error.h"
#include "config/internal/state.h"

namespace cfrp::config {
namespace {

using internal::DocumentState;
using internal::format_number;
using internal::index_path;
using internal::join_path;
using internal::TableState;

constexpr std::size_t kMaxPreview = 40;

// The node for `key`, marking the key as asked for and, if present, as read.
const toml::node* take(TableState& s, std::string_view key) {
  s.asked.emplace(key);
  if (!s.node) return nullptr;
  const toml::node* n = s.node->get(key);
  if (n) s.consumed.emplace(key);
  return n;
}

const toml::node* peek(const TableState& s, std::string_view key) {
  return s.node ? s.node->get(key) : nullptr;
}

const toml::source_region* where_table(const TableState& s) {
  return s.node ? &s.node->source() : nullptr;
}

std::string describe(const toml::node& n) {
  std::string s(internal::type_name(n.type()));
  if (const auto* str = n.as_string()) {
    const std::string& v = str->get();
    std::string preview;
    for (std::size_t i = 0; i < v.size() && i < kMaxPreview; ++i) {
      const auto c = static_cast<unsigned char>(v[i]);
      preview += (c < 0x20 || c == 0x7f) ? '?' : v[i];
    }
    s += " \"" + preview + (v.size() > kMaxPreview ? "...\"" : "\"");
  } else if (const auto* i = n.as_integer()) {
    s += ' ';
    s += std::to_string(i->get());
  } else if (const auto* f = n.as_floating_point()) {
    s += ' ';
    s += format_number(f->get());
  } else if (const auto* b = n.as_boolean()) {
    s += b->get() ? " true" : " false";
  }
  return s;
}

void type_error(DocumentState& d, const toml::node& n, std::string path,
                std::string_view expected) {
  d.add(&n.source(), std::move(path), "expected " + std::string(expected) + ", got " + describe(n));
}

// A number (TOML integer or float) in the file's unit, checked, then multiplied by scale.
std::optional<double> number_value(DocumentState& d, const toml::node& n, const std::string& path,
                                   const Range& range, double scale) {
  double v = 0;
  if (const auto* i = n.as_integer()) {
    v = static_cast<double>(i->get());
  } else if (const auto* f = n.as_floating_point()) {
    v = f->get();
  } else {
    type_error(d, n, path, "a number");
    return std::nullopt;
  }
  if (!std::isfinite(v)) {
    d.add(&n.source(), path, "must be a finite number, got " + format_number(v));
    return std::nullopt;
  }
  if (!range.contains(v)) {
    d.add(&n.source(), path, range.describe() + ", got " + format_number(v));
    return std::nullopt;
  }
  const double scaled = v * scale;
  if (!std::isfinite(scaled)) {
    d.add(&n.source(), path, "too large, got " + format_number(v));
    return std::nullopt;
  }
  return scaled;
}

std::optional<std::int64_t> integer_value(DocumentState& d, const toml::node& n,
                                          const std::string& path, std::int64_t lo, std::int64_t hi,
                                          const Range& range) {
  const auto* i = n.as_integer();
  if (!i) {
    type_error(d, n, path, "an integer");
    return std::nullopt;
  }
  const std::int64_t v = i->get();
  if (v < lo || v > hi) {
    d.add(&n.source(), path,
          "out of range: must be in [" + std::to_string(lo) + ", " + std::to_string(hi) +
              "], got " + std::to_string(v));
    return std::nullopt;
  }
  if (!range.contains(static_cast<double>(v))) {
    d.add(&n.source(), path, range.describe() + ", got " + std::to_string(v));
    return std::nullopt;
  }
  return v;
}

const toml::array* array_value(DocumentState& d, const toml::node& n, const std::string& path) {
  const auto* a = n.as_array();
  if (!a) type_error(d, n, path, "an array");
  return a;
}

std::string_view suffix(std::string_view key) {
  const auto pos = key.rfind('_');
  return pos == std::string_view::npos ? std::string_view{} : key.substr(pos + 1);
}

[[noreturn]] void bad_suffix(std::string_view getter, std::string_view key,
                             std::string_view valid) {
  throw std::logic_error(std::string(getter) + ": key '" + std::string(key) + "' must end in " +
                         std::string(valid));
}

// Nanoseconds per unit of a duration key.
std::int64_t duration_ns_per_unit(std::string_view key) {
  const std::string_view u = suffix(key);
  if (u == "s") return 1'000'000'000;
  if (u == "ms") return 1'000'000;
  if (u == "us") return 1'000;
  if (u == "ns") return 1;
  bad_suffix("get_duration", key, "_s, _ms, _us or _ns");
}

double frequency_scale(std::string_view key) {
  const std::string_view u = suffix(key);
  if (u == "hz") return 1.0;
  if (u == "khz") return 1e3;
  bad_suffix("get_frequency", key, "_hz or _khz");
}

}  // namespace

double Table::length_scale(std::string_view key) {
  const std::string_view u = suffix(key);
  if (u == "m") return 1.0;
  if (u == "mm") return 1e-3;
  if (u == "um") return 1e-6;
  bad_suffix("get_length", key, "_m, _mm or _um");
}

double Table::angle_scale(std::string_view key) {
  const std::string_view u = suffix(key);
  if (u == "rad") return 1.0;
  if (u == "deg") return std::numbers::pi / 180.0;
  bad_suffix("get_angle", key, "_rad or _deg");
}

void Table::get(std::string_view key, double& out, const Range& range) const {
  if (const toml::node* n = take(*state_, key)) {
    if (auto v = number_value(*doc_, *n, join_path(state_->path, key), range, 1.0)) out = *v;
  }
}

void Table::get(std::string_view key, bool& out) const {
  if (const toml::node* n = take(*state_, key)) {
    if (const auto* b = n->as_boolean()) {
      out = b->get();
    } else {
      type_error(*doc_, *n, join_path(state_->path, key), "a boolean (true or false)");
    }
  }
}

void Table::get(std::string_view key, std::string& out) const {
  if (const toml::node* n = take(*state_, key)) {
    if (const auto* s = n->as_string()) {
      out = s->get();
    } else {
      type_error(*doc_, *n, join_path(state_->path, key), "a string");
    }
  }
}

std::optional<std::int64_t> Table::read_integer(std::string_view key, std::int64_t lo,
                                                std::int64_t hi, const Range& range) const {
  const toml::node* n = take(*state_, key);
  if (!n) return std::nullopt;
  return integer_value(*doc_, *n, join_path(state_->path, key), lo, hi, range);
}

std::optional<std::vector<double>> Table::read_numbers(std::string_view key, const Range& range,
                                                       std::size_t expected_size,
                                                       double scale) const {
  const toml::node* n = take(*state_, key);
  if (!n) return std::nullopt;
  const std::string path = join_path(state_->path, key);
  const toml::array* a = array_value(*doc_, *n, path);
  if (!a) return std::nullopt;
  if (expected_size != 0 && a->size() != expected_size) {
    doc_->add(&n->source(), path,
              "expected an array of " + std::to_string(expected_size) + " numbers, got " +
                  std::to_string(a->size()) + " elements");
    return std::nullopt;
  }
  std::vector<double> values;
  bool ok = true;
  for (std::size_t i = 0; i < a->size(); ++i) {
    auto v = number_value(*doc_, (*a)[i], index_path(path, i), range, scale);
    if (v) {
      values.push_back(*v);
    } else {
      ok = false;
    }
  }
  if (!ok) return std::nullopt;
  return values;
}

void Table::get(std::string_view key, std::vector<double>& out, const Range& range) const {
  if (auto v = read_numbers(key, range, 0, 1.0)) out = std::move(*v);
}

void Table::get(std::string_view key, std::vector<int>& out, const Range& range) const {
  const toml::node* n = take(*state_, key);
  if (!n) return;
  const std::string path = join_path(state_->path, key);
  const toml::array* a = array_value(*doc_, *n, path);
  if (!a) return;
  std::vector<int> values;
  bool ok = true;
  for (std::size_t i = 0; i < a->size(); ++i) {
    auto v = integer_value(*doc_, (*a)[i], index_path(path, i), std::numeric_limits<int>::min(),
                           std::numeric_limits<int>::max(), range);
    if (v) {
      values.push_back(static_cast<int>(*v));
    } else {
      ok = false;
    }
  }
  if (ok) out = std::move(values);
}

void Table::get(std::string_view key, std::vector<std::string>& out) const {
  const toml::node* n = take(*state_, key);
  if (!n) return;
  const std::string path = join_path(state_->path, key);
  const toml::array* a = array_value(*doc_, *n, path);
  if (!a) return;
  std::vector<std::string> values;
  bool ok = true;
  for (std::size_t i = 0; i < a->size(); ++i) {
    if (const auto* s = (*a)[i].as_string()) {
      values.push_back(s->get());
    } else {
      type_error(*doc_, (*a)[i], index_path(path, i), "a string");
      ok = false;
    }
  }
  if (ok) out = std::move(values);
}

void Table::get_path(std::string_view key, std::filesystem::path& out) const {
  const toml::node* n = take(*state_, key);
  if (!n) return;
  const std::string path = join_path(state_->path, key);
  const auto* s = n->as_string();
  if (!s) return type_error(*doc_, *n, path, "a string (a file path)");
  if (s->get().empty()) return doc_->add(&n->source(), path, "must not be empty");
  std::filesystem::path p(s->get());
  if (p.is_relative() && !doc_->base_dir.empty()) p = doc_->base_dir / p;
  out = p.lexically_normal();
}

std::optional<std::size_t> Table::read_choice(std::string_view key,
                                              const std::vector<std::string_view>& names) const {
  const toml::node* n = take(*state_, key);
  if (!n) return std::nullopt;
  const std::string path = join_path(state_->path, key);
  const auto* s = n->as_string();
  if (!s) {
    type_error(*doc_, *n, path, "a string");
    return std::nullopt;
  }
  for (std::size_t i = 0; i < names.size(); ++i) {
    if (names[i] == s->get()) return i;
  }
  std::string msg = "invalid value " + describe(*n).substr(std::string_view("a string ").size());
  if (auto best = internal::closest(s->get(), names)) msg += " (did you mean '" + *best + "'?)";
  msg += "; valid values: ";
  for (std::size_t i = 0; i < names.size(); ++i) {
    msg += (i ? ", '" : "'") + std::string(names[i]) + "'";
  }
  doc_->add(&n->source(), path, std::move(msg));
  return std::nullopt;
}

void Table::get_length(std::string_view key, double& out_m, const Range& range) const {
  const double scale = length_scale(key);
  if (const toml::node* n = take(*state_, key)) {
    if (auto v = number_value(*doc_, *n, join_path(state_->path, key), range, scale)) out_m = *v;
  }
}

void Table::get_length(std::string_view key, std::vector<double>& out_m, const Range& range) const {
  if (auto v = read_numbers(key, range, 0, length_scale(key))) out_m = std::move(*v);
}

void Table::get_angle(std::string_view key, double& out_rad, const Range& range) const {
  const double scale = angle_scale(key);
  if (const toml::node* n = take(*state_, key)) {
    if (auto v = number_value(*doc_, *n, join_path(state_->path, key), range, scale)) {
      out_rad = *v;
    }
  }
}

void Table::get_frequency(std::string_view key, double& out_hz, const Range& range) const {
  const double scale = frequency_scale(key);
  if (const toml::node* n = take(*state_, key)) {
    if (auto v = number_value(*doc_, *n, join_path(state_->path, key), range, scale)) {
      out_hz = *v;
    }
  }
}

void Table::get_duration(std::string_view key, std::chrono::nanoseconds& out,
                         const Range& range) const {
  const std::int64_t per_unit = duration_ns_per_unit(key);
  const toml::node* n = take(*state_, key);
  if (!n) return;
  const std::string path = join_path(state_->path, key);
  const std::string too_long = "too long for a duration (at most about 292 years)";
  if (const auto* i = n->as_integer()) {
    // Integers convert exactly.
    if (!range.contains(static_cast<double>(i->get()))) {
      return doc_->add(&n->source(), path, range.describe() + ", got " + std::to_string(i->get()));
    }
    std::int64_t ns = 0;
    if (__builtin_mul_overflow(i->get(), per_unit, &ns)) {
      return doc_->add(&n->source(), path, too_long);
    }
    out = std::chrono::nanoseconds(ns);
    return;
  }
  const auto v = number_value(*doc_, *n, path, range, static_cast<double>(per_unit));
  if (!v) return;
  if (!(std::abs(*v) < 9.2e18)) return doc_->add(&n->source(), path, too_long);
  out = std::chrono::nanoseconds(std::llround(*v));
}

Table Table::table(std::string_view key) const {
  const toml::node* n = take(*state_, key);
  std::string path = join_path(state_->path, key);
  const toml::table* t = nullptr;
  if (n) {
    t = n->as_table();
    if (!t) type_error(*doc_, *n, path, "a table");
  }
  return Table(doc_, doc_->state_for(t, std::move(path)));
}

std::vector<Table> Table::tables(std::string_view key) const {
  const toml::node* n = take(*state_, key);
  if (!n) return {};
  const std::string path = join_path(state_->path, key);
  const auto* a = n->as_array();
  if (!a) {
    type_error(*doc_, *n, path, "an array of tables ([[" + path + "]])");
    return {};
  }
  std::vector<Table> out;
  for (std::size_t i = 0; i < a->size(); ++i) {
    std::string element = index_path(path, i);
    if (const auto* t = (*a)[i].as_table()) {
      out.push_back(Table(doc_, doc_->state_for(t, std::move(element))));
    } else {
      type_error(*doc_, (*a)[i], std::move(element), "a table");
    }
  }
  return out;
}

bool Table::has(std::string_view key) const {
  state_->asked.emplace(key);
  return peek(*state_, key) != nullptr;
}

bool Table::require(std::string_view key) const {
  if (has(key)) return true;
  doc_->add(where_table(*state_), join_path(state_->path, key), "missing required key");
  return false;
}

std::vector<std::string> Table::keys() const {
  if (!state_->node) return {};
  std::vector<const toml::key*> found;
  for (const auto& [k, v] : *state_->node) found.push_back(&k);
  std::stable_sort(found.begin(), found.end(), [](const toml::key* a, const toml::key* b) {
    const auto& pa = a->source().begin;
    const auto& pb = b->source().begin;
    return pa.line != pb.line ? pa.line < pb.line : pa.column < pb.column;
  });
  std::vector<std::string> out;
  for (const toml::key* k : found) out.emplace_back(k->str());
  return out;
}

void Table::check(bool ok, std::string_view key, std::string_view message) const {
  if (!ok) report(key, message);
}

void Table::report(std::string_view key, std::string_view message) const {
  const toml::node* n = key.empty() ? nullptr : peek(*state_, key);
  doc_->add(n ? &n->source() : where_table(*state_), join_path(state_->path, key),
            std::string(message));
}

const std::string& Table::path() const { return state_->path; }

void Table::finish() const {
  doc_->check_unknown_keys(state_->path);
  std::vector<Issue> issues = doc_->issues_under(state_->path);
  if (!issues.empty()) throw ConfigError(std::move(issues));
}

}  // namespace cfrp::config
