// Mesh loading and writing; see geometry/mesh.h for the contract.
//
// STL is parsed here (the format is trivial and assimp's ASCII/binary detection goes by the
// header text, which real CAD exports get wrong). PLY and OBJ go through assimp, with our own
// checks around it: assimp fills a truncated PLY with empty faces and copied vertices instead of
// failing, and its triangulation step aborts (ai_assert) on such faces, so every face is validated
// before any assimp post-processing runs.
//
// Whatever the format, triangles go through one builder: vertices are scaled to metres, checked
// to be finite, degenerate faces (repeated position or area below the threshold) are dropped and
// counted, identical positions are merged (first-use order), and the file's face order is kept.
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <algorithm>
#include <array>
#include <assimp/Importer.hpp>
#include <bit>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <string>
#include <string_view>
#include <system_error>
#include <unordered_map>
#include <utility>
#include <vector>

#include "geometry/mesh.h"

namespace cfrp::geometry {
namespace {

namespace fs = std::filesystem;

[[noreturn]] void fail(const fs::path& path, const std::string& what) {
  throw MeshError("mesh file '" + path.string() + "': " + what);
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

bool iequals(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(a[i])) !=
        std::tolower(static_cast<unsigned char>(b[i]))) {
      return false;
    }
  }
  return true;
}

// A token from a hostile file, shortened and made printable for an error message.
std::string quote(std::string_view tok) {
  std::string out = "'";
  for (std::size_t i = 0; i < tok.size() && i < 40; ++i) {
    const auto c = static_cast<unsigned char>(tok[i]);
    out += (c >= 0x20 && c < 0x7f) ? static_cast<char>(c) : '?';
  }
  if (tok.size() > 40) out += "...";
  return out + "'";
}

std::vector<char> read_whole_file(const fs::path& path) {
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) fail(path, "file not found");
  if (!fs::is_regular_file(st)) fail(path, "not a regular file");
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, "cannot open for reading");
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (size < 0) fail(path, "cannot determine the file size");
  in.seekg(0, std::ios::beg);
  std::vector<char> data(static_cast<std::size_t>(size));
  if (size > 0 && !in.read(data.data(), size)) fail(path, "read error");
  if (data.empty()) fail(path, "file is empty");
  return data;
}

// Little-endian scalar reads/writes independent of the host's byte order.
template <typename T>
T load_le(const char* p) {
  std::array<unsigned char, sizeof(T)> b;
  std::memcpy(b.data(), p, sizeof(T));
  if constexpr (std::endian::native == std::endian::big) std::reverse(b.begin(), b.end());
  return std::bit_cast<T>(b);
}

template <typename T>
void store_le(std::string& out, T v) {
  auto b = std::bit_cast<std::array<char, sizeof(T)>>(v);
  if constexpr (std::endian::native == std::endian::big) std::reverse(b.begin(), b.end());
  out.append(b.data(), b.size());
}

// ---------------------------------------------------------------------------------------------
// The common triangle builder.

struct VertexKey {
  std::array<std::uint32_t, 3> bits;
  bool operator==(const VertexKey&) const = default;
};

struct VertexKeyHash {
  std::size_t operator()(const VertexKey& k) const {
    std::uint64_t h = 1469598103934665603ull;
    for (std::uint32_t b : k.bits) {
      h ^= b;
      h *= 1099511628211ull;
      h ^= h >> 29;
    }
    return static_cast<std::size_t>(h);
  }
};

class MeshBuilder {
 public:
  MeshBuilder(const fs::path& path, const MeshLoadOptions& options)
      : path_(path), options_(options) {}

  // Corners in file units, in file order. `where` names the face for error messages.
  void add_triangle(const std::array<Eigen::Vector3d, 3>& corners_file, const char* what,
                    std::size_t index) {
    std::array<Eigen::Vector3f, 3> p;
    for (int c = 0; c < 3; ++c) {
      p[c] = (corners_file[c] * options_.unit_m).cast<float>();
      if (!corners_file[c].allFinite() || !p[c].allFinite()) {
        fail(path_, std::string(what) + " " + std::to_string(index) + ": vertex " +
                        std::to_string(c) + " is not finite (NaN, inf or out of float range)");
      }
    }
    const Eigen::Vector3d a = p[0].cast<double>(), b = p[1].cast<double>(), c = p[2].cast<double>();
    const double area = 0.5 * (b - a).cross(c - a).norm();
    if (p[0] == p[1] || p[1] == p[2] || p[0] == p[2] || !(area >= options_.min_face_area_m2)) {
      ++dropped_;
      return;
    }
    Eigen::Vector3i face;
    for (int k = 0; k < 3; ++k) face[k] = vertex_index(p[k]);
    faces_.push_back(face);
  }

  std::size_t dropped() const { return dropped_; }

  TriangleMesh finish(std::size_t faces_in_file) {
    if (faces_in_file == 0) fail(path_, "the file has no faces");
    if (faces_.empty()) {
      fail(path_, "no valid face: all " + std::to_string(faces_in_file) +
                      " faces are degenerate (repeated vertices or area below " +
                      std::to_string(options_.min_face_area_m2) + " m^2)");
    }
    try {
      return TriangleMesh(std::move(vertices_), std::move(faces_));
    } catch (const MeshError& e) {
      fail(path_, e.what());
    }
  }

 private:
  int vertex_index(const Eigen::Vector3f& v) {
    VertexKey key;
    for (int k = 0; k < 3; ++k) {
      const float x = v[k] == 0.0f ? 0.0f : v[k];  // -0 and +0 are the same position
      key.bits[k] = std::bit_cast<std::uint32_t>(x);
    }
    const auto [it, inserted] = index_.try_emplace(key, static_cast<int>(vertices_.size()));
    if (inserted) {
      if (vertices_.size() >= static_cast<std::size_t>(std::numeric_limits<int>::max())) {
        fail(path_, "too many vertices");
      }
      vertices_.push_back(v);
    }
    return it->second;
  }

  const fs::path& path_;
  const MeshLoadOptions& options_;
  std::vector<Eigen::Vector3f> vertices_;
  std::vector<Eigen::Vector3i> faces_;
  std::unordered_map<VertexKey, int, VertexKeyHash> index_;
  std::size_t dropped_ = 0;
};

// ---------------------------------------------------------------------------------------------
// STL.

constexpr std::size_t kStlHeaderBytes = 84;    // 80-byte header + uint32 triangle count
constexpr std::size_t kStlTriangleBytes = 50;  // normal, 3 vertices (12 float32) + uint16

LoadedMesh load_binary_stl(const fs::path& path, const std::vector<char>& data,
                           const MeshLoadOptions& options) {
  const std::uint32_t count = load_le<std::uint32_t>(data.data() + 80);
  MeshBuilder builder(path, options);
  for (std::uint32_t t = 0; t < count; ++t) {
    const char* rec = data.data() + kStlHeaderBytes + std::size_t{t} * kStlTriangleBytes;
    std::array<Eigen::Vector3d, 3> corners;
    for (int c = 0; c < 3; ++c) {
      for (int k = 0; k < 3; ++k) {
        corners[c][k] = load_le<float>(rec + 12 + 12 * c + 4 * k);
      }
    }
    builder.add_triangle(corners, "triangle", t);
  }
  LoadedMesh out;
  out.report.format = "stl-binary";
  out.report.faces_in_file = count;
  out.report.degenerate_faces_dropped = builder.dropped();
  out.mesh = builder.finish(count);
  return out;
}

// Whitespace-separated tokens with line numbers.
class TokenCursor {
 public:
  TokenCursor(const char* begin, const char* end) : p_(begin), end_(end) {}

  std::string_view next() {
    skip_space();
    token_line_ = line_;
    const char* start = p_;
    while (p_ < end_ && !is_space(*p_)) ++p_;
    return {start, static_cast<std::size_t>(p_ - start)};
  }
  void skip_line() {
    while (p_ < end_ && *p_ != '\n') ++p_;
  }
  int line() const { return token_line_; }

 private:
  static bool is_space(char c) {
    return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v';
  }
  void skip_space() {
    while (p_ < end_ && is_space(*p_)) {
      if (*p_ == '\n') ++line_;
      ++p_;
    }
  }

  const char* p_;
  const char* end_;
  int line_ = 1;
  int token_line_ = 1;
};

LoadedMesh load_ascii_stl(const fs::path& path, const std::vector<char>& data,
                          const MeshLoadOptions& options) {
  TokenCursor cur(data.data(), data.data() + data.size());
  const auto at = [&](const std::string& what) -> std::string {
    return "ASCII STL line " + std::to_string(cur.line()) + ": " + what;
  };
  const auto expect = [&](std::string_view keyword) {
    const std::string_view tok = cur.next();
    if (tok.empty())
      fail(path, at("file ends early (truncated), expected '" + std::string(keyword) + "'"));
    if (!iequals(tok, keyword)) {
      fail(path, at("expected '" + std::string(keyword) + "', got " + quote(tok)));
    }
  };
  const auto number = [&]() -> double {
    std::string_view tok = cur.next();
    if (tok.empty()) fail(path, at("file ends early (truncated), expected a number"));
    std::string_view digits = tok;
    if (digits.size() > 1 && digits.front() == '+') digits.remove_prefix(1);
    double v = 0;
    const auto [ptr, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), v);
    if (ec == std::errc::result_out_of_range) {
      fail(path, at("number " + quote(tok) + " is out of range (not finite)"));
    }
    if (ec != std::errc() || ptr != digits.data() + digits.size()) {
      fail(path, at("expected a number, got " + quote(tok)));
    }
    return v;
  };

  expect("solid");
  cur.skip_line();  // the solid's name
  MeshBuilder builder(path, options);
  std::size_t facets = 0;
  for (;;) {
    const std::string_view tok = cur.next();
    if (tok.empty()) fail(path, at("file ends without 'endsolid' (truncated)"));
    if (iequals(tok, "endsolid")) {
      cur.skip_line();
      const std::string_view after = cur.next();
      if (after.empty()) break;
      if (!iequals(after, "solid")) {
        fail(path,
             at("expected 'solid' or the end of the file after 'endsolid', got " + quote(after)));
      }
      cur.skip_line();
      continue;
    }
    if (!iequals(tok, "facet")) {
      fail(path, at("expected 'facet' or 'endsolid', got " + quote(tok)));
    }
    expect("normal");
    for (int k = 0; k < 3; ++k) number();  // recomputed from the vertices; may be nan in files
    expect("outer");
    expect("loop");
    std::array<Eigen::Vector3d, 3> corners;
    for (int c = 0; c < 3; ++c) {
      expect("vertex");
      for (int k = 0; k < 3; ++k) {
        corners[c][k] = number();
        if (!std::isfinite(corners[c][k])) {
          fail(path, at("vertex coordinate is not finite (NaN or inf)"));
        }
      }
    }
    expect("endloop");
    expect("endfacet");
    builder.add_triangle(corners, "facet", facets);
    ++facets;
  }
  LoadedMesh out;
  out.report.format = "stl-ascii";
  out.report.faces_in_file = facets;
  out.report.degenerate_faces_dropped = builder.dropped();
  out.mesh = builder.finish(facets);
  return out;
}

// True when the first bytes look like text (no control bytes other than whitespace).
bool looks_like_text(const std::vector<char>& data) {
  const std::size_t n = std::min<std::size_t>(data.size(), 1024);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(data[i]);
    if (c < 0x20 && c != '\n' && c != '\r' && c != '\t' && c != '\f' && c != '\v') return false;
    if (c == 0x7f) return false;
  }
  return true;
}

bool starts_with_solid(const std::vector<char>& data) {
  std::size_t i = 0;
  while (i < data.size() && std::isspace(static_cast<unsigned char>(data[i]))) ++i;
  return data.size() - i >= 5 && iequals(std::string_view(data.data() + i, 5), "solid");
}

LoadedMesh load_stl(const fs::path& path, const std::vector<char>& data,
                    const MeshLoadOptions& options) {
  // Binary iff the size matches the triangle count exactly; the header text is no evidence
  // (CAD tools write "solid ..." into binary headers).
  std::uint64_t count = 0, expected = 0;
  if (data.size() >= kStlHeaderBytes) {
    count = load_le<std::uint32_t>(data.data() + 80);
    expected = kStlHeaderBytes + count * kStlTriangleBytes;
    if (expected == data.size()) return load_binary_stl(path, data, options);
  }
  if (starts_with_solid(data) && looks_like_text(data)) return load_ascii_stl(path, data, options);
  if (data.size() < kStlHeaderBytes) {
    fail(path, "not an STL file: " + std::to_string(data.size()) +
                   " bytes is too short for a binary STL (84-byte header) and it is not ASCII "
                   "STL (truncated?)");
  }
  if (looks_like_text(data)) {
    fail(path,
         "not an STL file: text that does not start with 'solid', and not binary (the "
         "size does not match a triangle count)");
  }
  if (expected > data.size()) {
    fail(path, "truncated binary STL: the header says " + std::to_string(count) +
                   " triangles, which needs " + std::to_string(expected) +
                   " bytes, but the file has " + std::to_string(data.size()) + " bytes");
  }
  fail(path, "binary STL size mismatch: the header says " + std::to_string(count) + " triangles (" +
                 std::to_string(expected) + " bytes) but the file has " +
                 std::to_string(data.size()) + " bytes (trailing data or a corrupt count)");
}

// ---------------------------------------------------------------------------------------------
// PLY header check (before assimp sees the file) and assimp import for PLY / OBJ.

struct PlyElement {
  std::string name;
  double count = 0;
  double fixed_bytes = 0;     // scalar properties plus list count fields, per element
  double min_tokens = 0;      // ASCII tokens per element, at least
  double list_min_bytes = 0;  // for a face list, 3 indices at least
};

struct PlyHeader {
  std::string format;
  std::vector<PlyElement> elements;
  std::size_t data_offset = 0;
  double faces = 0;
};

int ply_type_bytes(std::string_view t) {
  static const std::pair<std::string_view, int> kTypes[] = {
      {"char", 1},   {"int8", 1},    {"uchar", 1},  {"uint8", 1},  {"short", 2}, {"int16", 2},
      {"ushort", 2}, {"uint16", 2},  {"int", 4},    {"int32", 4},  {"uint", 4},  {"uint32", 4},
      {"float", 4},  {"float32", 4}, {"double", 8}, {"float64", 8}};
  for (const auto& [name, bytes] : kTypes) {
    if (t == name) return bytes;
  }
  return 0;
}

PlyHeader check_ply_header(const fs::path& path, const std::vector<char>& data) {
  PlyHeader h;
  const std::string_view start(data.data(), std::min<std::size_t>(data.size(), 4));
  if (start != "ply\n" && start != "ply\r" && start != "PLY\n" && start != "PLY\r") {
    fail(path, "not a PLY file (does not start with 'ply')");
  }
  std::size_t pos = 0;
  int line_no = 0;
  bool saw_magic = false, saw_end = false;
  bool has_x = false, has_y = false, has_z = false, has_indices = false;
  while (pos < data.size() && !saw_end) {
    std::size_t eol = pos;
    while (eol < data.size() && data[eol] != '\n') ++eol;
    if (eol == data.size()) fail(path, "PLY header has no 'end_header' line (truncated?)");
    std::string line(data.data() + pos, eol - pos);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    pos = eol + 1;
    ++line_no;
    if (line_no > 10000) fail(path, "PLY header is too long");
    std::vector<std::string> w;
    {
      std::size_t i = 0;
      while (i < line.size()) {
        while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
        const std::size_t s = i;
        while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
        if (i > s) w.push_back(line.substr(s, i - s));
      }
    }
    const auto bad = [&](const std::string& what) {
      fail(path, "PLY header line " + std::to_string(line_no) + ": " + what);
    };
    if (!saw_magic) {
      if (w.size() != 1 || lower(w[0]) != "ply") {
        fail(path, "not a PLY file (does not start with 'ply')");
      }
      saw_magic = true;
      continue;
    }
    if (w.empty() || w[0] == "comment" || w[0] == "obj_info") continue;
    if (w[0] == "format") {
      if (w.size() != 3 ||
          (w[1] != "ascii" && w[1] != "binary_little_endian" && w[1] != "binary_big_endian")) {
        bad("unknown format " + quote(line));
      }
      h.format = w[1];
    } else if (w[0] == "element") {
      if (w.size() != 3) bad("malformed element line " + quote(line));
      PlyElement e;
      e.name = w[1];
      std::uint64_t n = 0;
      const auto [ptr, ec] = std::from_chars(w[2].data(), w[2].data() + w[2].size(), n);
      if (ec != std::errc() || ptr != w[2].data() + w[2].size()) {
        bad("element count " + quote(w[2]) + " is not a non-negative integer");
      }
      e.count = static_cast<double>(n);
      h.elements.push_back(e);
    } else if (w[0] == "property") {
      if (h.elements.empty()) bad("property before any element");
      PlyElement& e = h.elements.back();
      if (w.size() == 3) {
        const int bytes = ply_type_bytes(w[1]);
        if (bytes == 0) bad("unknown property type " + quote(w[1]));
        e.fixed_bytes += bytes;
        e.min_tokens += 1;
        if (e.name == "vertex") {
          has_x = has_x || w[2] == "x";
          has_y = has_y || w[2] == "y";
          has_z = has_z || w[2] == "z";
        }
      } else if (w.size() == 5 && w[1] == "list") {
        const int count_bytes = ply_type_bytes(w[2]), item_bytes = ply_type_bytes(w[3]);
        if (count_bytes == 0 || item_bytes == 0) bad("unknown list type in " + quote(line));
        e.fixed_bytes += count_bytes;
        e.min_tokens += 1;
        if (e.name == "face" && (w[4] == "vertex_indices" || w[4] == "vertex_index")) {
          has_indices = true;
          e.list_min_bytes += 3.0 * item_bytes;
          e.min_tokens += 3;
        }
      } else {
        bad("malformed property line " + quote(line));
      }
    } else if (w[0] == "end_header") {
      saw_end = true;
    } else {
      bad("unknown keyword " + quote(w[0]));
    }
  }
  if (!saw_end) fail(path, "PLY header has no 'end_header' line (truncated?)");
  if (h.format.empty()) fail(path, "PLY header has no 'format' line");
  double vertices = -1;
  for (const PlyElement& e : h.elements) {
    if (e.name == "vertex") vertices = e.count;
    if (e.name == "face") h.faces = e.count;
  }
  if (vertices < 0 || !has_x || !has_y || !has_z) {
    fail(path, "PLY header declares no 'vertex' element with x, y, z properties");
  }
  if (h.faces == 0) fail(path, "the file has no faces (PLY 'face' element missing or empty)");
  if (!has_indices) {
    fail(path, "PLY 'face' element has no 'vertex_indices' list property");
  }
  h.data_offset = pos;

  // The body must be large enough for the declared counts (catches truncated files and counts
  // larger than the file before assimp allocates for them).
  const double body_bytes = static_cast<double>(data.size() - pos);
  if (h.format == "ascii") {
    double needed = 0;
    for (const PlyElement& e : h.elements) needed += e.count * e.min_tokens;
    double tokens = 0;
    bool in_token = false;
    for (std::size_t i = pos; i < data.size(); ++i) {
      const bool space = std::isspace(static_cast<unsigned char>(data[i])) != 0;
      if (!space && !in_token) ++tokens;
      in_token = !space;
    }
    if (tokens < needed) {
      fail(path, "truncated ASCII PLY: the header declares elements needing at least " +
                     std::to_string(static_cast<std::uint64_t>(needed)) +
                     " numbers, the body has " +
                     std::to_string(static_cast<std::uint64_t>(tokens)));
    }
  } else {
    double needed = 0;
    for (const PlyElement& e : h.elements) needed += e.count * (e.fixed_bytes + e.list_min_bytes);
    if (body_bytes < needed) {
      fail(path, "truncated binary PLY: the header declares elements needing at least " +
                     std::to_string(static_cast<std::uint64_t>(needed)) + " bytes, the body has " +
                     std::to_string(static_cast<std::uint64_t>(body_bytes)));
    }
  }
  return h;
}

LoadedMesh load_with_assimp(const fs::path& path, const std::vector<char>& data,
                            const std::string& format, const MeshLoadOptions& options) {
  double ply_faces = -1;
  if (format == "ply") ply_faces = check_ply_header(path, data).faces;

  Assimp::Importer importer;
  // No post-processing yet beyond validation (which rejects indices out of range and scenes
  // without meshes): triangulation runs only after our own checks below.
  const aiScene* scene = importer.ReadFile(path.string(), aiProcess_ValidateDataStructure);
  if (scene == nullptr) {
    std::string why = importer.GetErrorString();
    if (why.find("contains no faces") != std::string::npos ||
        why.find("mNumMeshes is 0") != std::string::npos) {
      why += " (the file has no faces)";
    }
    fail(path, "cannot read " + format + ": " + why);
  }
  if (scene->mNumMeshes == 0) fail(path, "the file has no faces");

  std::size_t faces_in_file = 0;
  bool has_polygons = false;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* mesh = scene->mMeshes[m];
    for (unsigned v = 0; v < mesh->mNumVertices; ++v) {
      const aiVector3D& p = mesh->mVertices[v];
      if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z)) {
        fail(path, "vertex " + std::to_string(v) + " is not finite (NaN or inf)");
      }
    }
    for (unsigned f = 0; f < mesh->mNumFaces; ++f) {
      const aiFace& face = mesh->mFaces[f];
      if (face.mNumIndices < 3) {
        fail(path, "face " + std::to_string(faces_in_file + f) + " has " +
                       std::to_string(face.mNumIndices) +
                       " vertex indices, need at least 3 (truncated file, or points/lines)");
      }
      for (unsigned k = 0; k < face.mNumIndices; ++k) {
        if (face.mIndices[k] >= mesh->mNumVertices) {
          fail(path, "face " + std::to_string(faces_in_file + f) + " has vertex index " +
                         std::to_string(face.mIndices[k]) + " out of range [0, " +
                         std::to_string(mesh->mNumVertices) + ")");
        }
      }
      has_polygons = has_polygons || face.mNumIndices > 3;
    }
    faces_in_file += mesh->mNumFaces;
  }
  if (faces_in_file == 0) fail(path, "the file has no faces");
  if (ply_faces >= 0 && static_cast<double>(faces_in_file) != ply_faces) {
    fail(path, "PLY header declares " + std::to_string(static_cast<std::uint64_t>(ply_faces)) +
                   " faces but " + std::to_string(faces_in_file) +
                   " could be read (truncated or corrupt)");
  }
  if (has_polygons) {
    scene = importer.ApplyPostProcessing(aiProcess_Triangulate);
    if (scene == nullptr) {
      fail(path, std::string("cannot triangulate polygons: ") + importer.GetErrorString());
    }
  }

  MeshBuilder builder(path, options);
  std::size_t triangle = 0;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* mesh = scene->mMeshes[m];
    for (unsigned f = 0; f < mesh->mNumFaces; ++f) {
      const aiFace& face = mesh->mFaces[f];
      if (face.mNumIndices != 3) continue;  // points/lines split off by triangulation
      std::array<Eigen::Vector3d, 3> corners;
      for (int c = 0; c < 3; ++c) {
        const aiVector3D& p = mesh->mVertices[face.mIndices[c]];
        corners[c] = Eigen::Vector3d(p.x, p.y, p.z);
      }
      builder.add_triangle(corners, "triangle", triangle++);
    }
  }
  LoadedMesh out;
  out.report.format = format;
  out.report.faces_in_file = faces_in_file;
  out.report.degenerate_faces_dropped = builder.dropped();
  out.mesh = builder.finish(faces_in_file);
  return out;
}

// ---------------------------------------------------------------------------------------------
// Writing.

void check_unit(const fs::path& path, double unit_m) {
  if (!std::isfinite(unit_m) || !(unit_m > 0)) {
    fail(path, "unit must be a positive length in metres (got " + std::to_string(unit_m) + ")");
  }
}

Eigen::Vector3f to_file_unit(const fs::path& path, const Eigen::Vector3f& v_m, double unit_m) {
  const Eigen::Vector3f v = (v_m.cast<double>() / unit_m).cast<float>();
  if (!v.allFinite()) fail(path, "vertex not finite in the file unit");
  return v;
}

// Writes to a temporary file beside `path` and renames it, so a failed write never leaves a
// half-written file under the final name.
void write_file_atomically(const fs::path& path, const std::string& bytes) {
  fs::path tmp = path;
  tmp += ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) fail(path, "cannot open for writing");
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.flush();
    if (!out) {
      std::error_code ec;
      fs::remove(tmp, ec);
      fail(path, "write error");
    }
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    fail(path, "cannot rename the written file into place: " + ec.message());
  }
}

}  // namespace

LoadedMesh load_mesh(const std::filesystem::path& path, const MeshLoadOptions& options) {
  if (!std::isfinite(options.unit_m) || !(options.unit_m > 0)) {
    fail(path, "MeshLoadOptions::unit_m must be a positive length in metres (got " +
                   std::to_string(options.unit_m) + ")");
  }
  if (!(options.min_face_area_m2 >= 0)) {
    fail(path, "MeshLoadOptions::min_face_area_m2 must be >= 0");
  }
  const std::string ext = lower(path.extension().string());
  if (ext != ".stl" && ext != ".ply" && ext != ".obj") {
    fail(path, "unknown extension " + quote(path.extension().string()) +
                   " (supported: .stl, .ply, .obj)");
  }
  const std::vector<char> data = read_whole_file(path);
  if (ext == ".stl") return load_stl(path, data, options);
  return load_with_assimp(path, data, ext.substr(1), options);
}

void write_ply(const TriangleMesh& mesh, const std::filesystem::path& path, double unit_m) {
  check_unit(path, unit_m);
  if (mesh.num_faces() == 0) fail(path, "refusing to write a mesh with no faces");
  std::string out =
      "ply\nformat binary_little_endian 1.0\ncomment cfrp-inspect mesh, unit " +
      std::to_string(unit_m) + " m\nelement vertex " + std::to_string(mesh.num_vertices()) +
      "\nproperty float x\nproperty float y\nproperty float z\nelement face " +
      std::to_string(mesh.num_faces()) + "\nproperty list uchar int vertex_indices\nend_header\n";
  out.reserve(out.size() + mesh.num_vertices() * 12 + mesh.num_faces() * 13);
  for (const Eigen::Vector3f& v_m : mesh.vertices()) {
    const Eigen::Vector3f v = to_file_unit(path, v_m, unit_m);
    for (int k = 0; k < 3; ++k) store_le<float>(out, v[k]);
  }
  for (const Eigen::Vector3i& f : mesh.faces()) {
    store_le<std::uint8_t>(out, 3);
    for (int k = 0; k < 3; ++k) store_le<std::int32_t>(out, f[k]);
  }
  write_file_atomically(path, out);
}

void write_stl(const TriangleMesh& mesh, const std::filesystem::path& path, double unit_m) {
  check_unit(path, unit_m);
  if (mesh.num_faces() == 0) fail(path, "refusing to write a mesh with no faces");
  if (mesh.num_faces() > std::numeric_limits<std::uint32_t>::max()) {
    fail(path, "too many faces for binary STL");
  }
  // The header must not start with "solid" (readers that go by the header would take it for
  // ASCII).
  std::string header = "binary STL written by cfrp-inspect, unit " + std::to_string(unit_m) + " m";
  header.resize(80, ' ');
  std::string out = header;
  out.reserve(kStlHeaderBytes + mesh.num_faces() * kStlTriangleBytes);
  store_le<std::uint32_t>(out, static_cast<std::uint32_t>(mesh.num_faces()));
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const Eigen::Vector3f& n = mesh.face_normals()[f];
    for (int k = 0; k < 3; ++k) store_le<float>(out, n[k]);
    for (int c = 0; c < 3; ++c) {
      const Eigen::Vector3f v = to_file_unit(path, mesh.vertex(static_cast<int>(f), c), unit_m);
      for (int k = 0; k < 3; ++k) store_le<float>(out, v[k]);
    }
    store_le<std::uint16_t>(out, 0);
  }
  write_file_atomically(path, out);
}

double parse_length_unit(const std::string& name) {
  if (name == "m") return 1.0;
  if (name == "mm") return 1e-3;
  if (name == "cm") return 1e-2;
  if (name == "in" || name == "inch") return 0.0254;
  throw std::invalid_argument("unknown length unit " + quote(name) +
                              " (valid: m, mm, cm, in, inch)");
}

}  // namespace cfrp::geometry
