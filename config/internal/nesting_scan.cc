#include "config/internal/nesting_scan.h"

#include <vector>

namespace cfrp::config::internal {
namespace {

// Each key segment may stand for a table and an array-of-tables element.
constexpr int kLevelsPerSegment = 2;

struct Frame {
  bool inline_table = false;  // false: array
  int depth = 0;              // depth of the container itself
  bool in_key = true;         // inline tables only: reading a key (before '=')
  int segments = 1;           // inline tables only: segments of the current key
};

class Scanner {
 public:
  Scanner(std::string_view text, int max_depth) : text_(text), max_depth_(max_depth) {}

  std::optional<TextPosition> run() {
    while (i_ < text_.size() && !excess_) step();
    return excess_;
  }

 private:
  char peek(std::size_t ahead = 0) const {
    return i_ + ahead < text_.size() ? text_[i_ + ahead] : '\0';
  }
  void advance() {
    if (text_[i_] == '\n') {
      ++line_;
      line_start_ = i_ + 1;
    }
    ++i_;
  }
  TextPosition here() const { return {line_, static_cast<int>(i_ - line_start_) + 1}; }
  void check(int depth) {
    if (depth > max_depth_ && !excess_) excess_ = here();
  }

  void skip_comment() {
    while (i_ < text_.size() && text_[i_] != '\n') advance();
  }
  void skip_string() {
    const char quote = peek();
    const bool multi = peek(1) == quote && peek(2) == quote;
    const bool escapes = quote == '"';
    const std::size_t open = multi ? 3 : 1;
    for (std::size_t k = 0; k < open; ++k) advance();
    while (i_ < text_.size()) {
      const char c = peek();
      if (escapes && c == '\\') {
        advance();
        if (i_ < text_.size()) advance();
        continue;
      }
      if (!multi && c == '\n') return;  // unterminated: the parser reports it
      if (c == quote && (!multi || (peek(1) == quote && peek(2) == quote))) {
        for (std::size_t k = 0; k < open; ++k) advance();
        return;
      }
      advance();
    }
  }

  void open_container(bool inline_table, int depth) {
    check(depth + 1);  // the container's children
    stack_.push_back(Frame{inline_table, depth, true, 1});
  }

  void step() {
    const char c = peek();
    if (c == '#') return skip_comment();
    if (stack_.empty()) return step_top(c);
    Frame& f = stack_.back();
    if (c == '"' || c == '\'') return skip_string();
    if (f.inline_table && f.in_key) {
      if (c == '.') ++f.segments;
      if (c == '=') {
        f.in_key = false;
        check(f.depth + kLevelsPerSegment * f.segments);
      }
      if (c == '}') stack_.pop_back();
      return advance();
    }
    // Value context inside an array or an inline table.
    const int value_depth = f.inline_table ? f.depth + kLevelsPerSegment * f.segments : f.depth + 1;
    if (c == '[' || c == '{') {
      advance();
      return open_container(c == '{', value_depth);
    }
    if (c == ']' || c == '}') {
      stack_.pop_back();
      return advance();
    }
    if (c == ',' && f.inline_table) {
      f.in_key = true;
      f.segments = 1;
    }
    advance();
  }

  // Outside any array or inline table: headers, keys, and the start of values.
  void step_top(char c) {
    if (c == '\n') {
      mode_ = Mode::kLineStart;
      segments_ = 1;
      return advance();
    }
    if (c == '"' || c == '\'') {
      if (mode_ == Mode::kLineStart) mode_ = Mode::kKey;
      return skip_string();
    }
    switch (mode_) {
      case Mode::kLineStart:
        if (c == ' ' || c == '\t' || c == '\r') return advance();
        if (c == '[') {
          advance();
          header_array_ = peek() == '[';
          if (header_array_) advance();
          mode_ = Mode::kHeader;
          segments_ = 1;
          return;
        }
        mode_ = Mode::kKey;
        return step_top(c);
      case Mode::kHeader:
        if (c == '.') ++segments_;
        if (c == ']') {
          table_depth_ = kLevelsPerSegment * segments_ + (header_array_ ? 1 : 0);
          check(table_depth_);
          mode_ = Mode::kRest;
        }
        return advance();
      case Mode::kKey:
        if (c == '.') ++segments_;
        if (c == '=') {
          value_depth_ = table_depth_ + kLevelsPerSegment * segments_;
          check(value_depth_);
          mode_ = Mode::kValue;
        }
        return advance();
      case Mode::kValue:
        if (c == '[' || c == '{') {
          advance();
          return open_container(c == '{', value_depth_);
        }
        return advance();
      case Mode::kRest:
        return advance();
    }
  }

  enum class Mode { kLineStart, kHeader, kKey, kValue, kRest };

  std::string_view text_;
  int max_depth_;
  std::size_t i_ = 0;
  std::size_t line_start_ = 0;
  int line_ = 1;
  std::optional<TextPosition> excess_;
  std::vector<Frame> stack_;
  Mode mode_ = Mode::kLineStart;
  int segments_ = 1;
  bool header_array_ = false;
  int table_depth_ = 0;
  int value_depth_ = 0;
};

}  // namespace

std::optional<TextPosition> find_excess_nesting(std::string_view text, int max_depth) {
  return Scanner(text, max_depth).run();
}

}  // namespace cfrp::config::internal
