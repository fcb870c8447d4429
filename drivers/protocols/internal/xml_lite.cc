#include "drivers/protocols/internal/xml_lite.h"

namespace cfrp::drivers::internal {
namespace {

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; }
bool is_name_start(char c) { return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || c == '_'; }
bool is_name_char(char c) {
  return is_name_start(c) || (c >= '0' && c <= '9') || c == '-' || c == '.';
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

class Cursor {
 public:
  explicit Cursor(std::string_view s) : s_(s) {}
  bool done() const { return i_ >= s_.size(); }
  char peek() const { return done() ? '\0' : s_[i_]; }
  bool starts_with(std::string_view p) const { return s_.substr(i_).starts_with(p); }
  void advance(std::size_t n = 1) { i_ += n; }
  void skip_space() {
    while (!done() && is_space(s_[i_])) ++i_;
  }
  std::size_t pos() const { return i_; }
  std::string_view slice(std::size_t a, std::size_t b) const { return s_.substr(a, b - a); }
  bool name(std::string_view& out) {
    if (!is_name_start(peek())) return false;
    const std::size_t a = i_;
    while (!done() && is_name_char(s_[i_])) ++i_;
    out = s_.substr(a, i_ - a);
    return true;
  }

 private:
  std::string_view s_;
  std::size_t i_ = 0;
};

bool valid_chars(std::string_view text) {
  // Character data may contain entity references; bare '<' is already excluded by the caller,
  // and '&' must start one of the predefined entities.
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '&') {
      const std::string_view rest = text.substr(i);
      if (!(rest.starts_with("&amp;") || rest.starts_with("&lt;") || rest.starts_with("&gt;") ||
            rest.starts_with("&quot;") || rest.starts_with("&apos;"))) {
        return false;
      }
    } else if (static_cast<unsigned char>(text[i]) < 0x20 && !is_space(text[i])) {
      return false;
    }
  }
  return true;
}

}  // namespace

bool XmlLite::parse(std::string_view xml) {
  count_ = 0;
  attribute_count_ = 0;
  Cursor c(xml);
  auto fail = [this] {
    count_ = 0;
    attribute_count_ = 0;
    return false;
  };
  c.skip_space();
  if (c.starts_with("<?xml")) {
    const std::size_t end = xml.find("?>", c.pos());
    if (end == std::string_view::npos) return fail();
    c.advance(end + 2 - c.pos());
    c.skip_space();
  }
  std::array<int, kMaxDepth> stack{};
  int depth = 0;
  bool root_closed = false;
  std::size_t text_start = 0;
  while (!c.done()) {
    if (c.peek() != '<') {
      if (depth == 0) {  // only whitespace outside the root
        if (!is_space(c.peek())) return fail();
        c.advance();
        continue;
      }
      const std::size_t a = c.pos();
      while (!c.done() && c.peek() != '<') c.advance();
      const std::string_view text = trim(c.slice(a, c.pos()));
      if (!text.empty()) {
        if (!valid_chars(text)) return fail();
        Element& e =
            elements_[static_cast<std::size_t>(stack[static_cast<std::size_t>(depth - 1)])];
        if (!e.text.empty()) return fail();  // text split by children: not in our messages
        e.text = text;
      }
      (void)text_start;
      continue;
    }
    c.advance();  // '<'
    if (c.peek() == '/') {
      c.advance();
      std::string_view name;
      if (depth == 0 || !c.name(name)) return fail();
      const Element& open =
          elements_[static_cast<std::size_t>(stack[static_cast<std::size_t>(depth - 1)])];
      if (name != open.name) return fail();
      c.skip_space();
      if (c.peek() != '>') return fail();
      c.advance();
      if (--depth == 0) root_closed = true;
      continue;
    }
    if (root_closed || depth >= kMaxDepth || count_ >= kMaxElements) return fail();
    Element e;
    if (!c.name(e.name)) return fail();
    e.parent = depth > 0 ? stack[static_cast<std::size_t>(depth - 1)] : -1;
    e.first_attribute = attribute_count_;
    bool self_closing = false;
    for (;;) {
      const bool had_space = is_space(c.peek());
      c.skip_space();
      if (c.peek() == '/') {
        c.advance();
        if (c.peek() != '>') return fail();
        c.advance();
        self_closing = true;
        break;
      }
      if (c.peek() == '>') {
        c.advance();
        break;
      }
      if (!had_space || attribute_count_ >= kMaxAttributes) return fail();
      Attribute a;
      if (!c.name(a.name)) return fail();
      c.skip_space();
      if (c.peek() != '=') return fail();
      c.advance();
      c.skip_space();
      const char quote = c.peek();
      if (quote != '"' && quote != '\'') return fail();
      c.advance();
      const std::size_t v0 = c.pos();
      while (!c.done() && c.peek() != quote) {
        if (c.peek() == '<') return fail();
        c.advance();
      }
      if (c.done()) return fail();
      a.value = c.slice(v0, c.pos());
      c.advance();  // closing quote
      if (!valid_chars(a.value)) return fail();
      for (int k = e.first_attribute; k < attribute_count_; ++k) {
        if (attributes_[static_cast<std::size_t>(k)].name == a.name) return fail();  // duplicate
      }
      attributes_[static_cast<std::size_t>(attribute_count_++)] = a;
    }
    e.attribute_count = attribute_count_ - e.first_attribute;
    const int index = count_++;
    elements_[static_cast<std::size_t>(index)] = e;
    if (self_closing) {
      if (depth == 0) root_closed = true;
    } else {
      stack[static_cast<std::size_t>(depth++)] = index;
    }
  }
  if (depth != 0 || !root_closed) return fail();
  return true;
}

int XmlLite::child(int parent, std::string_view name) const {
  for (int i = parent + 1; i < count_; ++i) {
    const Element& e = elements_[static_cast<std::size_t>(i)];
    if (e.parent == parent && e.name == name) return i;
  }
  return -1;
}

const std::string_view* XmlLite::attribute(int i, std::string_view name) const {
  const Element& e = elements_[static_cast<std::size_t>(i)];
  for (int k = e.first_attribute; k < e.first_attribute + e.attribute_count; ++k) {
    if (attributes_[static_cast<std::size_t>(k)].name == name) {
      return &attributes_[static_cast<std::size_t>(k)].value;
    }
  }
  return nullptr;
}

}  // namespace cfrp::drivers::internal
