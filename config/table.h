// Table: a view of one TOML table that binds keys to the members of a plain config struct.
//
//   struct SensorConfig {                 // in-class defaults, SI units in the member names
//     double standoff_m = 0.15;
//     int led_count = 8;
//     Protocol protocol = Protocol::kBinary;
//     std::chrono::nanoseconds exposure{500'000};
//   };
//   void read(const config::Table& t, SensorConfig& c) {
//     t.get_length("standoff_mm", c.standoff_m, Range::between(50, 500));   // file: mm
//     t.get("led_count", c.led_count, Range::at_least(1));
//     t.get_enum("protocol", c.protocol, {{"binary", Protocol::kBinary}, {"rsi", Protocol::kRsi}});
//     t.get_duration("exposure_us", c.exposure, Range::above(0));
//     for (const std::string& problem : c.validate()) t.report("", problem);
//   }
//
// Every getter writes `out` only if the key is present and valid, so defaults stay otherwise.
// Problems (wrong type, out of range, bad enum name, integer overflow, NaN/inf) are recorded in
// the Document, not thrown: call Document::finish() (or Table::finish() for one subtree) after
// reading to get them all at once, together with every key nobody read ("unknown key … did you
// mean 'standoff_mm'?"). Getters read TOML integers into floating-point members, never the other
// way round.
//
// Units: the key's suffix names the unit in the file; the member is SI. get_length accepts _m,
// _mm, _um; get_angle _rad, _deg; get_duration _s, _ms, _us, _ns; get_frequency _hz, _khz. A key
// without a matching suffix is a programming error (std::logic_error). Range bounds are in the
// key's unit, i.e. the numbers the user writes.
//
// A Table is a cheap copyable view into its Document and must not outlive it. Thread-compatible:
// one thread reads a Document and all its Tables.
#pragma once

#include <algorithm>
#include <array>
#include <chrono>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <initializer_list>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

namespace cfrp::config {

namespace internal {
struct DocumentState;
struct TableState;
}  // namespace internal

// Allowed interval for a number, in the unit written in the file.
struct Range {
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_open = false;  // true: min itself is excluded
  bool max_open = false;

  static Range at_least(double lo) { return {lo, Range{}.max, false, false}; }
  static Range above(double lo) { return {lo, Range{}.max, true, false}; }
  static Range at_most(double hi) { return {Range{}.min, hi, false, false}; }
  static Range below(double hi) { return {Range{}.min, hi, false, true}; }
  static Range between(double lo, double hi) { return {lo, hi, false, false}; }

  bool contains(double v) const;
  std::string describe() const;  // "must be > 0", "must be in [50, 500]"
};

template <typename E>
using EnumNames = std::initializer_list<std::pair<std::string_view, std::type_identity_t<E>>>;

class Table {
 public:
  // Scalars. Integers are also checked against the range of I (no silent wrap-around).
  void get(std::string_view key, double& out, const Range& range = {}) const;
  void get(std::string_view key, bool& out) const;
  void get(std::string_view key, std::string& out) const;
  template <std::integral I>
  requires(!std::same_as<I, bool>) void get(std::string_view key, I& out,
                                            const Range& range = {}) const {
    constexpr auto kMax = static_cast<std::uintmax_t>(std::numeric_limits<I>::max());
    constexpr auto kInt64Max = std::numeric_limits<std::int64_t>::max();
    constexpr std::int64_t kHi =
        kMax > static_cast<std::uintmax_t>(kInt64Max) ? kInt64Max : static_cast<std::int64_t>(kMax);
    if (auto v = read_integer(key, std::numeric_limits<I>::min(), kHi, range)) {
      out = static_cast<I>(*v);
    }
  }

  // Arrays; the range applies to each element. std::array requires exactly N elements.
  void get(std::string_view key, std::vector<double>& out, const Range& range = {}) const;
  void get(std::string_view key, std::vector<int>& out, const Range& range = {}) const;
  void get(std::string_view key, std::vector<std::string>& out) const;
  template <std::size_t N>
  void get(std::string_view key, std::array<double, N>& out, const Range& range = {}) const {
    if (auto v = read_numbers(key, range, N, 1.0)) std::copy(v->begin(), v->end(), out.begin());
  }

  // A string naming a file; relative paths are resolved against the config file's directory.
  void get_path(std::string_view key, std::filesystem::path& out) const;

  // An enum from its name in the file; an invalid name is reported with the list of valid ones.
  template <typename E>
  requires std::is_enum_v<E>
  void get_enum(std::string_view key, E& out, EnumNames<E> names) const {
    std::vector<std::string_view> labels;
    for (const auto& entry : names) labels.push_back(entry.first);
    if (auto i = read_choice(key, labels)) out = (names.begin() + *i)->second;
  }

  // Unit-suffixed numbers, converted to SI (see the header comment).
  void get_length(std::string_view key, double& out_m, const Range& range = {}) const;
  void get_length(std::string_view key, std::vector<double>& out_m, const Range& range = {}) const;
  template <std::size_t N>
  void get_length(std::string_view key, std::array<double, N>& out_m,
                  const Range& range = {}) const {
    if (auto v = read_numbers(key, range, N, length_scale(key))) {
      std::copy(v->begin(), v->end(), out_m.begin());
    }
  }
  void get_angle(std::string_view key, double& out_rad, const Range& range = {}) const;
  template <std::size_t N>
  void get_angle(std::string_view key, std::array<double, N>& out_rad,
                 const Range& range = {}) const {
    if (auto v = read_numbers(key, range, N, angle_scale(key))) {
      std::copy(v->begin(), v->end(), out_rad.begin());
    }
  }
  void get_duration(std::string_view key, std::chrono::nanoseconds& out,
                    const Range& range = {}) const;
  void get_frequency(std::string_view key, double& out_hz, const Range& range = {}) const;

  // Sub-tables. An absent key gives an empty table (all defaults stay); tables() of an absent
  // key gives no tables.
  Table table(std::string_view key) const;
  std::vector<Table> tables(std::string_view key) const;

  bool has(std::string_view key) const;      // present in the file (does not mark it read)
  bool require(std::string_view key) const;  // records "missing required key" if absent
  std::vector<std::string> keys() const;     // keys present, in file order, for named entries

  // Record a problem located at `key` (or at the table when key is empty or absent).
  void check(bool ok, std::string_view key, std::string_view message) const;
  void report(std::string_view key, std::string_view message) const;

  const std::string& path() const;  // "" for the root, "sensor.leds[2]"
  // Reports unread keys of this table and the tables opened from it, then throws ConfigError
  // with every issue recorded under this table, if any.
  void finish() const;

 private:
  friend class Document;
  Table(internal::DocumentState* doc, internal::TableState* state) : doc_(doc), state_(state) {}

  std::optional<std::int64_t> read_integer(std::string_view key, std::int64_t lo, std::int64_t hi,
                                           const Range& range) const;
  std::optional<std::size_t> read_choice(std::string_view key,
                                         const std::vector<std::string_view>& names) const;
  // Numbers scaled by `scale`; expected_size 0 = any length.
  std::optional<std::vector<double>> read_numbers(std::string_view key, const Range& range,
                                                  std::size_t expected_size, double scale) const;
  static double length_scale(std::string_view key);
  static double angle_scale(std::string_view key);

  internal::DocumentState* doc_;
  internal::TableState* state_;
};

}  // namespace cfrp::config
