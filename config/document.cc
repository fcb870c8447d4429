#include "config/document.h"

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <set>
#include <system_error>

#include "config/internal/nesting_scan.h"
#include "config/internal/state.h"

namespace cfrp::config {
namespace {

[[noreturn]] void fail(std::string file, int line, int column, std::string message) {
  throw ConfigError({Issue{std::move(file), line, column, "", std::move(message)}});
}

std::unique_ptr<internal::DocumentState> parse(std::string_view text, std::string name,
                                               std::filesystem::path base_dir) {
  if (text.size() > kMaxFileBytes) {
    fail(name, 0, 0,
         "file too large (" + std::to_string(text.size()) + " bytes, at most " +
             std::to_string(kMaxFileBytes) + ")");
  }
  // toml++ recurses over the tree after parsing; screen the depth first (nesting_scan.h).
  if (auto pos = internal::find_excess_nesting(text, kMaxNestingDepth)) {
    fail(name, pos->line, pos->column,
         "nesting too deep (at most " + std::to_string(kMaxNestingDepth) +
             " levels of tables and arrays)");
  }
  auto state = std::make_unique<internal::DocumentState>();
  state->name = name;
  state->base_dir = std::move(base_dir);
  try {
    state->root = toml::parse(text, std::string_view(name));
  } catch (const toml::parse_error& e) {
    fail(name, static_cast<int>(e.source().begin.line), static_cast<int>(e.source().begin.column),
         std::string(e.description()));
  }
  return state;
}

bool nodes_equal(const toml::node& a, const toml::node& b);

bool tables_equal(const toml::table& a, const toml::table& b) {
  if (a.size() != b.size()) return false;
  for (const auto& [k, v] : a) {
    const toml::node* w = b.get(k.str());
    if (!w || !nodes_equal(v, *w)) return false;
  }
  return true;
}

bool nodes_equal(const toml::node& a, const toml::node& b) {
  if (a.type() != b.type()) return false;
  if (const auto* t = a.as_table()) return tables_equal(*t, *b.as_table());
  if (const auto* arr = a.as_array()) {
    const auto& other = *b.as_array();
    if (arr->size() != other.size()) return false;
    for (std::size_t i = 0; i < arr->size(); ++i) {
      if (!nodes_equal((*arr)[i], other[i])) return false;
    }
    return true;
  }
  // Same scalar type: compare the values (formatting flags such as hex do not count).
  return a.visit([&b](const auto& x) {
    using T = std::remove_cvref_t<decltype(x)>;
    if constexpr (toml::is_value<T>) {
      return x.get() == static_cast<const T&>(b).get();
    } else {
      return false;  // tables and arrays handled above
    }
  });
}

}  // namespace

Document::Document(std::unique_ptr<internal::DocumentState> state) : state_(std::move(state)) {}
Document::Document(Document&&) noexcept = default;
Document& Document::operator=(Document&&) noexcept = default;
Document::~Document() = default;

Document Document::from_file(const std::filesystem::path& path) {
  const std::string name = path.string();
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) fail(name, 0, 0, "cannot read: is a directory");
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(name, 0, 0, std::string("cannot open: ") + std::strerror(errno));
  std::string text(kMaxFileBytes + 1, '\0');
  in.read(text.data(), static_cast<std::streamsize>(text.size()));
  if (in.bad()) fail(name, 0, 0, "read error");
  text.resize(static_cast<std::size_t>(in.gcount()));
  if (text.size() > kMaxFileBytes) {
    fail(name, 0, 0, "file too large (at most " + std::to_string(kMaxFileBytes) + " bytes)");
  }
  return Document(parse(text, name, path.parent_path()));
}

Document Document::from_string(std::string_view toml, std::string name) {
  return Document(parse(toml, std::move(name), {}));
}

Table Document::root() const { return Table(state_.get(), state_->state_for(&state_->root, "")); }

void Document::finish() const {
  root();  // registers the root table so that unread top-level keys are reported
  state_->check_unknown_keys("");
  if (!state_->issues.empty()) throw ConfigError(state_->issues);
}

const std::string& Document::name() const { return state_->name; }

std::vector<std::string> changed_tables(const Document& a, const Document& b) {
  const toml::table& ra = a.state_->root;
  const toml::table& rb = b.state_->root;
  std::set<std::string> changed;
  for (const auto& [k, v] : ra) {
    const toml::node* w = rb.get(k.str());
    if (!w || !nodes_equal(v, *w)) changed.emplace(k.str());
  }
  for (const auto& [k, v] : rb) {
    if (!ra.contains(k.str())) changed.emplace(k.str());
  }
  return {changed.begin(), changed.end()};
}

}  // namespace cfrp::config
