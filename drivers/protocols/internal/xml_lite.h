// A small strict XML parser for the RSI messages: elements, attributes ("..." or '...'), text,
// self-closing tags, an optional <?xml ...?> prolog and whitespace. No comments, CDATA, DTDs,
// namespaces or entity references other than the five predefined ones (&amp; &lt; &gt; &quot;
// &apos;), which are rejected in values we read as numbers anyway. Fixed capacity, no
// allocation: views point into the caller's buffer, which must outlive the document.
// Thread-compatible.
#pragma once

#include <array>
#include <cstddef>
#include <string_view>

namespace cfrp::drivers::internal {

class XmlLite {
 public:
  static constexpr int kMaxElements = 64;
  static constexpr int kMaxAttributes = 128;
  static constexpr int kMaxDepth = 8;

  struct Attribute {
    std::string_view name, value;
  };
  struct Element {
    std::string_view name;
    std::string_view text;  // trimmed character data directly inside (empty if none)
    int parent = -1;
    int first_attribute = 0;
    int attribute_count = 0;
  };

  // Parses a whole document with exactly one root element. False on any violation (the
  // document is then empty).
  bool parse(std::string_view xml);

  int size() const { return count_; }
  const Element& element(int i) const { return elements_[static_cast<std::size_t>(i)]; }
  // First child of `parent` named `name`, or -1.
  int child(int parent, std::string_view name) const;
  // Attribute value of element i, or nullptr.
  const std::string_view* attribute(int i, std::string_view name) const;

 private:
  std::array<Element, kMaxElements> elements_{};
  std::array<Attribute, kMaxAttributes> attributes_{};
  int count_ = 0;
  int attribute_count_ = 0;
};

}  // namespace cfrp::drivers::internal
