// Mesh loading and writing: hostile files (generated here into a temp dir), round trips, and the
// real CAD meshes in $CFRP_DATA_DIR/meshes/.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "geometry/mesh.h"

namespace cfrp::geometry {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

using Tri = std::array<Eigen::Vector3f, 3>;

void append_f32(std::string& s, float v) {
  char b[4];
  std::memcpy(b, &v, 4);  // the test machines are little-endian (x86-64)
  s.append(b, 4);
}

void append_u32(std::string& s, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) s.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

// Binary STL bytes; `count` overrides the triangle count field.
std::string binary_stl(const std::vector<Tri>& tris, const std::string& header_text,
                       std::int64_t count = -1) {
  std::string s = header_text;
  s.resize(80, ' ');
  append_u32(
      s, count >= 0 ? static_cast<std::uint32_t>(count) : static_cast<std::uint32_t>(tris.size()));
  for (const Tri& t : tris) {
    const Eigen::Vector3f n = (t[1] - t[0]).cross(t[2] - t[0]).normalized();
    for (int k = 0; k < 3; ++k) append_f32(s, n[k]);
    for (const auto& v : t) {
      for (int k = 0; k < 3; ++k) append_f32(s, v[k]);
    }
    s.push_back(0);
    s.push_back(0);
  }
  return s;
}

std::string ascii_stl(const std::vector<Tri>& tris) {
  std::string s = "solid test part\n";
  for (const Tri& t : tris) {
    s += "  facet normal 0 0 0\n    outer loop\n";
    for (const auto& v : t) {
      s += "      vertex " + std::to_string(v.x()) + " " + std::to_string(v.y()) + " " +
           std::to_string(v.z()) + "\n";
    }
    s += "    endloop\n  endfacet\n";
  }
  return s + "endsolid test part\n";
}

// A closed tetrahedron with outward (counter-clockwise) faces, in file units.
std::vector<Tri> tetrahedron() {
  const Eigen::Vector3f a(0, 0, 0), b(10, 0, 0), c(0, 10, 0), d(0, 0, 10);
  return {Tri{a, c, b}, Tri{a, b, d}, Tri{a, d, c}, Tri{b, c, d}};
}

std::string ply_ascii(const std::string& vertices, int nv, const std::string& faces, int nf) {
  return "ply\nformat ascii 1.0\ncomment test\nelement vertex " + std::to_string(nv) +
         "\nproperty float x\nproperty float y\nproperty float z\nelement face " +
         std::to_string(nf) + "\nproperty list uchar int vertex_indices\nend_header\n" + vertices +
         faces;
}

const char* kSquareVerts = "0 0 0\n1 0 0\n0 1 0\n1 1 0\n";
const char* kSquareFaces = "3 0 1 2\n3 1 3 2\n";

class MeshIoTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("cfrp_mesh_io_test_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  fs::path write(const std::string& name, const std::string& bytes) {
    const fs::path p = dir_ / name;
    std::ofstream out(p, std::ios::binary);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    EXPECT_TRUE(out.good()) << p;
    return p;
  }

  // Expects load_mesh to throw MeshError naming the file and containing `keyword`.
  void expect_error(const fs::path& p, const std::string& keyword, MeshLoadOptions opt = {}) {
    try {
      const LoadedMesh m = load_mesh(p, opt);
      ADD_FAILURE() << p << ": loaded " << m.mesh.num_faces() << " faces, expected MeshError with '"
                    << keyword << "'";
    } catch (const MeshError& e) {
      EXPECT_THAT(e.what(), HasSubstr(p.filename().string()));
      EXPECT_THAT(e.what(), HasSubstr(keyword));
    } catch (const std::exception& e) {
      ADD_FAILURE() << p << ": threw a non-MeshError: " << e.what();
    }
  }

  fs::path dir_;
};

// --- hostile files ---------------------------------------------------------------------------

TEST_F(MeshIoTest, MissingFile) { expect_error(dir_ / "no_such_part.stl", "not found"); }

TEST_F(MeshIoTest, UnknownExtension) {
  expect_error(write("part.xyz", ascii_stl(tetrahedron())), "unknown extension");
  expect_error(write("part_no_ext", ascii_stl(tetrahedron())), "unknown extension");
}

TEST_F(MeshIoTest, EmptyFiles) {
  expect_error(write("empty.stl", ""), "empty");
  expect_error(write("empty.ply", ""), "empty");
  expect_error(write("empty.obj", ""), "empty");
}

TEST_F(MeshIoTest, DirectoryIsNotAFile) {
  fs::create_directories(dir_ / "folder.stl");
  expect_error(dir_ / "folder.stl", "not a regular file");
}

TEST_F(MeshIoTest, TruncatedBinaryStl) {
  std::vector<Tri> tris;
  for (int i = 0; i < 10; ++i) {
    const float x = static_cast<float>(i);
    tris.push_back(
        Tri{Eigen::Vector3f(x, 0, 0), Eigen::Vector3f(x + 1, 0, 0), Eigen::Vector3f(x, 1, 0)});
  }
  for (const std::string header : {"binary exported", "solid plate_holes"}) {
    std::string bytes = binary_stl(tris, header);
    bytes.resize(bytes.size() - 20);  // last triangle cut in half
    expect_error(write("cut_" + header.substr(0, 5) + ".stl", bytes), "truncated binary STL");
    bytes.resize(84 + 3);  // header, count and 3 bytes of the first triangle
    expect_error(write("cut_early_" + header.substr(0, 5) + ".stl", bytes), "truncated binary STL");
  }
}

TEST_F(MeshIoTest, FaceCountLargerThanFile) {
  const std::string bytes = binary_stl(tetrahedron(), "solid big", 1000000000);
  expect_error(write("huge_count.stl", bytes), "1000000000 triangles");
  expect_error(write("huge_count2.stl", bytes), "truncated");
}

TEST_F(MeshIoTest, BinaryStlWithTrailingBytes) {
  std::string bytes = binary_stl(tetrahedron(), "exported");
  bytes += std::string(7, '\0');
  expect_error(write("trailing.stl", bytes), "size mismatch");
}

TEST_F(MeshIoTest, TooShortForStl) {
  expect_error(write("short.stl", std::string("\x01\x02\x03", 3)), "too short");
}

TEST_F(MeshIoTest, NonFiniteVertices) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  auto tris = tetrahedron();
  tris[2][1].y() = nan;
  expect_error(write("nan_binary.stl", binary_stl(tris, "solid nan")), "not finite");
  tris = tetrahedron();
  tris[3][0].z() = inf;
  expect_error(write("inf_binary.stl", binary_stl(tris, "x")), "not finite");

  std::string ascii = ascii_stl(tetrahedron());
  ascii.replace(ascii.find("vertex 10.000000"), 16, "vertex nan");
  expect_error(write("nan_ascii.stl", ascii), "not finite");
  ascii = ascii_stl(tetrahedron());
  ascii.replace(ascii.find("vertex 10.000000"), 16, "vertex -inf");
  expect_error(write("inf_ascii.stl", ascii), "not finite");
  ascii = ascii_stl(tetrahedron());
  ascii.replace(ascii.find("vertex 10.000000"), 16, "vertex 1e999");
  expect_error(write("overflow_ascii.stl", ascii), "not finite");
  // Finite in the file, but not in float metres.
  ascii = ascii_stl(tetrahedron());
  ascii.replace(ascii.find("vertex 10.000000"), 16, "vertex 1e300");
  expect_error(write("float_overflow_ascii.stl", ascii), "not finite");

  expect_error(write("nan.ply", ply_ascii("0 0 0\n1 nan 0\n0 1 0\n1 1 0\n", 4, kSquareFaces, 2)),
               "not finite");
  expect_error(write("inf.obj", "v 0 0 0\nv 1 inf 0\nv 0 1 0\nf 1 2 3\n"), "not finite");
}

TEST_F(MeshIoTest, ZeroFaces) {
  expect_error(write("zero_binary.stl", binary_stl({}, "solid empty")), "no faces");
  expect_error(write("zero_ascii.stl", "solid empty\nendsolid empty\n"), "no faces");
  expect_error(write("zero.ply", ply_ascii(kSquareVerts, 4, "", 0)), "no faces");
  expect_error(write("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "no faces");
}

TEST_F(MeshIoTest, DegenerateFacesAreDroppedAndCounted) {
  auto tris = tetrahedron();
  const Eigen::Vector3f a(0, 0, 0), b(10, 0, 0), c(20, 0, 0);
  tris.insert(tris.begin() + 1, Tri{a, a, b});  // repeated vertex
  tris.insert(tris.begin() + 3, Tri{a, b, c});  // collinear: zero area
  for (const bool binary : {true, false}) {
    const fs::path p = write(binary ? "degenerate_b.stl" : "degenerate_a.stl",
                             binary ? binary_stl(tris, "solid d") : ascii_stl(tris));
    const LoadedMesh m = load_mesh(p);
    EXPECT_EQ(m.report.faces_in_file, 6u);
    EXPECT_EQ(m.report.degenerate_faces_dropped, 2u);
    ASSERT_EQ(m.mesh.num_faces(), 4u);
    EXPECT_EQ(m.mesh.num_vertices(), 4u);
    // The remaining faces keep the file's order.
    const auto tet = tetrahedron();
    for (int f = 0; f < 4; ++f) {
      for (int c2 = 0; c2 < 3; ++c2) {
        EXPECT_TRUE(m.mesh.vertex(f, c2).isApprox(tet[f][c2] * 1e-3f)) << f << " " << c2;
      }
    }
  }
  // A face below the area threshold counts as degenerate too.
  MeshLoadOptions opt;
  opt.min_face_area_m2 = 1.0;  // every tetrahedron face is 50 mm² = 5e-5 m²
  expect_error(write("all_small.stl", binary_stl(tetrahedron(), "x")), "degenerate", opt);
}

TEST_F(MeshIoTest, AllFacesDegenerate) {
  const Eigen::Vector3f a(0, 0, 0), b(1, 0, 0);
  expect_error(write("all_degenerate.stl", binary_stl({Tri{a, a, b}, Tri{a, b, b}}, "solid")),
               "degenerate");
  expect_error(write("all_degenerate.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"), "degenerate");
}

TEST_F(MeshIoTest, IndicesOutOfRange) {
  expect_error(write("oor.ply", ply_ascii(kSquareVerts, 4, "3 0 1 2\n3 1 7 2\n", 2)),
               "out of range");
  expect_error(write("negative.ply", ply_ascii(kSquareVerts, 4, "3 0 1 2\n3 -1 3 2\n", 2)),
               "out of range");
  expect_error(write("oor.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 9 3\n"),
               "out of range");
  expect_error(write("oor_relative.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf -1 -2 -7\n"),
               "out of range");
}

TEST_F(MeshIoTest, GarbageAsciiStl) {
  expect_error(
      write("banana.stl", "solid x\n facet normal 0 0 1\n  outer loop\n   vertex 1 2 banana\n"),
      "line 4");
  expect_error(
      write("banana2.stl", "solid x\n facet normal 0 0 1\n  outer loop\n   vertex 1 2 banana\n"),
      "expected a number");
  expect_error(write("keyword.stl", "solid x\n facet normal 0 0 1\n  outer lop\n"),
               "expected 'loop'");
  expect_error(write("junk_after.stl", ascii_stl(tetrahedron()) + "trailing junk\n"),
               "after 'endsolid'");
  // A quad in an outer loop is not STL.
  std::string quad = ascii_stl({tetrahedron()[0]});
  quad.insert(quad.find("    endloop"), "      vertex 1 1 1\n");
  expect_error(write("quad.stl", quad), "expected 'endloop'");
  // Text without 'solid'.
  expect_error(write("text.stl", "hello world, this is not a mesh at all\n"), "not an STL file");
  // Random bytes.
  std::mt19937 rng(7);
  std::string noise(500, '\0');
  for (char& c : noise) c = static_cast<char>(rng() & 0xff);
  expect_error(write("noise.stl", noise), "binary STL");
}

TEST_F(MeshIoTest, TruncatedAsciiStl) {
  const std::string full = ascii_stl(tetrahedron());
  expect_error(write("cut_ascii.stl", full.substr(0, full.size() / 2)), "truncated");
  expect_error(write("no_endsolid.stl", full.substr(0, full.find("endsolid"))), "endsolid");
}

TEST_F(MeshIoTest, TruncatedPly) {
  expect_error(write("cut.ply", ply_ascii("0 0 0\n1 0 0\n0 1 0\n", 4, "", 2)), "truncated");
  expect_error(write("cut_header.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"), "end_header");
  // Binary PLY declaring far more faces than the file holds.
  std::string bin =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nelement face 4000000000\n"
      "property list uchar int vertex_indices\nend_header\n";
  for (float v : {0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 0.f}) append_f32(bin, v);
  bin.push_back(3);
  for (std::uint32_t i : {0u, 1u, 2u}) append_u32(bin, i);
  expect_error(write("huge_count.ply", bin), "truncated binary PLY");
  expect_error(write("not_ply.ply", "solid x\nendsolid\n"), "not a PLY file");
  std::mt19937 rng(11);
  std::string noise(300, '\0');
  for (char& c : noise) c = static_cast<char>(rng() & 0xff);
  expect_error(write("noise.ply", noise), "not a PLY file");
  expect_error(write("noise_after_magic.ply", "ply\n" + noise), "PLY header");
}

// Seeded random mutations (byte changes, bit flips, truncation, inserted hostile tokens) of
// valid STL/PLY/OBJ files: each either loads into a valid mesh or throws MeshError naming the
// file — never a crash, another exception type, or a mesh with non-finite vertices.
TEST_F(MeshIoTest, MutatedFilesLoadOrThrowMeshError) {
  std::string ply_bin =
      "ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n"
      "property float y\nproperty float z\nelement face 3\n"
      "property list uchar int vertex_indices\nend_header\n";
  for (float v : {0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 0.f, 1.f, 1.f, 0.f, 2.f, 2.f, 1.f}) {
    append_f32(ply_bin, v);
  }
  for (const auto& f : {std::array<std::uint32_t, 3>{0, 1, 2}, {1, 3, 2}, {2, 3, 4}}) {
    ply_bin.push_back(3);
    for (std::uint32_t i : f) append_u32(ply_bin, i);
  }
  const std::vector<std::pair<std::string, std::string>> seeds = {
      {".stl", binary_stl(tetrahedron(), "solid seed")},
      {".stl", ascii_stl(tetrahedron())},
      {".ply", ply_ascii(kSquareVerts, 4, kSquareFaces, 2)},
      {".ply", ply_bin},
      {".obj",
       "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 2 2 1\nf 1 2 3\nf 2 4 3\nf 3/1 4/1 5/1\n"
       "f 1 2 4 5\n"}};
  const char* tokens[] = {" -1 ", " 99999999 ", " nan ", "\n", " 4294967295 ", "3 ", " 1e40 "};
  std::mt19937 rng(99);
  int loaded = 0, rejected = 0;
  for (int it = 0; it < 1500; ++it) {
    const auto& [ext, seed] = seeds[rng() % seeds.size()];
    std::string d = seed;
    const unsigned kind = rng() % 4;
    for (unsigned m = 0, n = 1 + rng() % 8; m < n && !d.empty(); ++m) {
      const std::size_t p = rng() % d.size();
      if (kind == 0) d[p] = static_cast<char>(rng() & 0xff);
      if (kind == 1) d[p] = static_cast<char>(d[p] ^ (1 << (rng() % 8)));
      if (kind == 2) d.resize(p);
      if (kind == 3) d.insert(p, tokens[rng() % 7]);
    }
    const fs::path path = write("mutant_" + std::to_string(it) + ext, d);
    try {
      const LoadedMesh m = load_mesh(path);
      ASSERT_GT(m.mesh.num_faces(), 0u);
      for (const auto& v : m.mesh.vertices()) ASSERT_TRUE(v.allFinite()) << path;
      ++loaded;
    } catch (const MeshError& e) {
      ASSERT_THAT(e.what(), HasSubstr(path.filename().string()));
      ++rejected;
    }
    fs::remove(path);
  }
  EXPECT_GT(loaded, 50);
  EXPECT_GT(rejected, 500);
}

// --- good files ------------------------------------------------------------------------------

TEST_F(MeshIoTest, BinaryStlWithSolidHeaderIsBinary) {
  const LoadedMesh m = load_mesh(write("solid_header.stl", binary_stl(tetrahedron(), "solid x")));
  EXPECT_EQ(m.report.format, "stl-binary");
  EXPECT_EQ(m.mesh.num_faces(), 4u);
}

TEST_F(MeshIoTest, AsciiStlMergesVerticesAndKeepsOrientation) {
  const LoadedMesh m = load_mesh(write("tet.STL", ascii_stl(tetrahedron())));
  EXPECT_EQ(m.report.format, "stl-ascii");
  EXPECT_EQ(m.report.faces_in_file, 4u);
  EXPECT_EQ(m.report.degenerate_faces_dropped, 0u);
  ASSERT_EQ(m.mesh.num_faces(), 4u);
  EXPECT_EQ(m.mesh.num_vertices(), 4u);  // 12 corners merged into 4 vertices
  // Closed and consistently oriented: every directed edge appears once, its reverse once.
  std::map<std::pair<int, int>, int> edges;
  for (const auto& f : m.mesh.faces()) {
    for (int k = 0; k < 3; ++k) ++edges[{f[k], f[(k + 1) % 3]}];
  }
  for (const auto& [e, n] : edges) {
    EXPECT_EQ(n, 1);
    EXPECT_EQ(edges.count({e.second, e.first}), 1u);
  }
  // Outward normals: each face normal points away from the centroid.
  const Eigen::Vector3f centre(2.5e-3f, 2.5e-3f, 2.5e-3f);
  for (std::size_t f = 0; f < 4; ++f) {
    EXPECT_GT(m.mesh.face_normals()[f].dot(m.mesh.vertex(static_cast<int>(f), 0) - centre), 0);
  }
  // Vertex normal of the corner at the origin points into the negative octant.
  EXPECT_TRUE(m.mesh.vertex_normals()[m.mesh.faces()[0][0]].isApprox(
      Eigen::Vector3f(-1, -1, -1).normalized(), 1e-5f));
  EXPECT_NEAR(m.mesh.total_area(), (3 * 50 + 50 * std::sqrt(3.0)) * 1e-6, 1e-9);
}

TEST_F(MeshIoTest, AsciiStlVariants) {
  // Uppercase keywords, CRLF, '+' signs, two solids in one file.
  const std::string s =
      "SOLID a\r\nFACET NORMAL 0 0 1\r\nOUTER LOOP\r\nVERTEX +0 0 0\r\nVERTEX 1 0 0\r\n"
      "VERTEX 0 +1.0e+000 0\r\nENDLOOP\r\nENDFACET\r\nENDSOLID a\r\n"
      "solid b\nfacet normal nan nan nan\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\n"
      "endloop\nendfacet\nendsolid\n";
  const LoadedMesh m = load_mesh(write("variants.stl", s));
  EXPECT_EQ(m.mesh.num_faces(), 2u);
  EXPECT_EQ(m.mesh.num_vertices(), 4u);
}

TEST_F(MeshIoTest, UnitsScaleVertices) {
  MeshLoadOptions opt;
  opt.unit_m = parse_length_unit("in");
  const LoadedMesh m = load_mesh(write("tet_in.stl", binary_stl(tetrahedron(), "inch")), opt);
  EXPECT_NEAR(m.mesh.bounds().size().x(), 10 * 0.0254, 1e-7);
  opt.unit_m = -1;
  expect_error(write("tet_bad_unit.stl", binary_stl(tetrahedron(), "x")), "unit_m", opt);
}

TEST_F(MeshIoTest, PlyAndObjThroughAssimp) {
  const LoadedMesh ply =
      load_mesh(write("square.ply", ply_ascii(kSquareVerts, 4, kSquareFaces, 2)));
  EXPECT_EQ(ply.report.format, "ply");
  ASSERT_EQ(ply.mesh.num_faces(), 2u);
  EXPECT_EQ(ply.mesh.num_vertices(), 4u);
  EXPECT_TRUE(ply.mesh.vertex(1, 1).isApprox(Eigen::Vector3f(1e-3f, 1e-3f, 0)));

  const LoadedMesh obj =
      load_mesh(write("square.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n"));
  EXPECT_EQ(obj.report.format, "obj");
  ASSERT_EQ(obj.mesh.num_faces(), 2u);
  EXPECT_EQ(obj.mesh.num_vertices(), 4u);  // assimp de-indexes OBJ; positions are merged again
  EXPECT_TRUE(obj.mesh.vertex(1, 1).isApprox(Eigen::Vector3f(1e-3f, 1e-3f, 0)));

  // A quad is triangulated; faces_in_file counts the file's polygons.
  const LoadedMesh quad =
      load_mesh(write("quad.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"));
  EXPECT_EQ(quad.report.faces_in_file, 1u);
  EXPECT_EQ(quad.mesh.num_faces(), 2u);
  EXPECT_NEAR(quad.mesh.total_area(), 1e-6, 1e-12);
  for (const auto& n : quad.mesh.face_normals()) EXPECT_NEAR(n.z(), 1.0f, 1e-6f);

  expect_error(write("lines.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nl 1 2\nf 1 2 3\n"),
               "need at least 3");
}

// A wavy grid of triangles with a fixed seed, in metres.
TriangleMesh wavy_grid(int n) {
  std::mt19937 rng(12345);
  std::uniform_real_distribution<float> jitter(-0.3f, 0.3f);
  std::vector<Eigen::Vector3f> v;
  std::vector<Eigen::Vector3i> f;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      v.emplace_back((i + jitter(rng)) * 2e-3f, (j + jitter(rng)) * 2e-3f,
                     0.01f * std::sin(0.3f * static_cast<float>(i + j)));
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      f.emplace_back(a, b, d);
      f.emplace_back(a, d, c);
    }
  }
  return TriangleMesh(std::move(v), std::move(f));
}

void expect_same_mesh(const TriangleMesh& a, const TriangleMesh& b, float tol_m) {
  ASSERT_EQ(a.num_faces(), b.num_faces());
  EXPECT_EQ(a.num_vertices(), b.num_vertices());
  float worst = 0;
  for (std::size_t f = 0; f < a.num_faces(); ++f) {
    for (int c = 0; c < 3; ++c) {
      worst = std::max(worst, (a.vertex(static_cast<int>(f), c) - b.vertex(static_cast<int>(f), c))
                                  .cwiseAbs()
                                  .maxCoeff());
    }
  }
  EXPECT_LE(worst, tol_m);
  EXPECT_NEAR(a.total_area(), b.total_area(), 1e-6 * a.total_area());
}

TEST_F(MeshIoTest, PlyRoundTrip) {
  const TriangleMesh mesh = wavy_grid(30);
  for (const char* unit : {"mm", "m", "in"}) {
    const double u = parse_length_unit(unit);
    const fs::path p = dir_ / (std::string("grid_") + unit + ".ply");
    write_ply(mesh, p, u);
    std::ifstream in(p, std::ios::binary);
    std::string head(300, '\0');
    in.read(head.data(), 300);
    EXPECT_THAT(head, HasSubstr("format binary_little_endian 1.0\n"));
    EXPECT_THAT(head, HasSubstr("property float x\nproperty float y\nproperty float z\n"));
    EXPECT_THAT(head, HasSubstr("property list uchar int vertex_indices\nend_header\n"));
    MeshLoadOptions opt;
    opt.unit_m = u;
    const LoadedMesh back = load_mesh(p, opt);
    EXPECT_EQ(back.report.format, "ply");
    EXPECT_EQ(back.report.degenerate_faces_dropped, 0u);
    expect_same_mesh(mesh, back.mesh, 1e-8f);
  }
  // The file unit is applied: a mm file read as metres is 1000× larger.
  write_ply(mesh, dir_ / "grid.ply", 1e-3);
  MeshLoadOptions as_m;
  as_m.unit_m = 1.0;
  EXPECT_NEAR(load_mesh(dir_ / "grid.ply", as_m).mesh.bounds().size().x(),
              1000 * mesh.bounds().size().x(), 1e-3);
}

TEST_F(MeshIoTest, StlRoundTrip) {
  const TriangleMesh mesh = wavy_grid(30);
  const fs::path p = dir_ / "grid.stl";
  write_stl(mesh, p, 1e-3);
  EXPECT_EQ(fs::file_size(p), 84 + 50 * mesh.num_faces());
  const LoadedMesh back = load_mesh(p);
  EXPECT_EQ(back.report.format, "stl-binary");
  expect_same_mesh(mesh, back.mesh, 1e-8f);
  // Merging restores the shared vertices, so vertex normals agree with the original's.
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    for (int c = 0; c < 3; ++c) {
      const Eigen::Vector3f n0 = mesh.vertex_normals()[mesh.faces()[f][c]];
      const Eigen::Vector3f n1 = back.mesh.vertex_normals()[back.mesh.faces()[f][c]];
      ASSERT_GT(n0.dot(n1), 1 - 1e-5f) << f;
    }
  }
}

TEST_F(MeshIoTest, WriteErrorsNameTheFile) {
  const TriangleMesh mesh = wavy_grid(2);
  const fs::path p = dir_ / "no_such_dir" / "out.ply";
  try {
    write_ply(mesh, p);
    ADD_FAILURE() << "write_ply into a missing directory succeeded";
  } catch (const MeshError& e) {
    EXPECT_THAT(e.what(), HasSubstr("out.ply"));
  }
  EXPECT_THROW(write_stl(mesh, dir_ / "no_such_dir" / "out.stl"), MeshError);
  EXPECT_THROW(write_stl(mesh, dir_ / "x.stl", 0.0), MeshError);
  EXPECT_THROW(write_ply(TriangleMesh(), dir_ / "empty.ply"), MeshError);
}

TEST(MeshIoUnitTest, ParseLengthUnit) {
  EXPECT_EQ(parse_length_unit("m"), 1.0);
  EXPECT_EQ(parse_length_unit("mm"), 1e-3);
  EXPECT_EQ(parse_length_unit("cm"), 1e-2);
  EXPECT_EQ(parse_length_unit("in"), 0.0254);
  EXPECT_EQ(parse_length_unit("inch"), 0.0254);
  EXPECT_THROW(parse_length_unit("feet"), std::invalid_argument);
  EXPECT_THROW(parse_length_unit(""), std::invalid_argument);
  EXPECT_THROW(parse_length_unit("MM "), std::invalid_argument);
}

// --- real CAD meshes -------------------------------------------------------------------------

fs::path data_dir() {
  const char* env = std::getenv("CFRP_DATA_DIR");
  return env != nullptr && *env != '\0' ? fs::path(env) : fs::path(CFRP_DEFAULT_DATA_DIR);
}

struct RealMesh {
  const char* file;
  const char* format;
  std::size_t triangles;
  double unit_m;
  Eigen::Vector3d size_file_units;
  double size_tol_file_units;
  bool closed;  // closed and consistently oriented after merging (teapot and featuretype are not)
};

class MeshIoRealDataTest : public ::testing::TestWithParam<RealMesh> {};

TEST_P(MeshIoRealDataTest, CountsAndBoundingBox) {
  const RealMesh& r = GetParam();
  const fs::path p = data_dir() / "meshes" / r.file;
  if (!fs::exists(p))
    GTEST_SKIP() << "real mesh data not found at " << p
                 << " (set CFRP_DATA_DIR to the shared data directory)";
  MeshLoadOptions opt;
  opt.unit_m = r.unit_m;
  const LoadedMesh m = load_mesh(p, opt);
  EXPECT_EQ(m.report.format, r.format);
  EXPECT_EQ(m.report.faces_in_file, r.triangles);
  EXPECT_EQ(m.mesh.num_faces() + m.report.degenerate_faces_dropped, r.triangles);
  EXPECT_LE(m.report.degenerate_faces_dropped, r.triangles / 100);
  // Merged: far fewer vertices than corners.
  EXPECT_LT(m.mesh.num_vertices(), m.mesh.num_faces());
  const Eigen::Vector3d size = m.mesh.bounds().size() / r.unit_m;
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(size[k], r.size_file_units[k], r.size_tol_file_units) << r.file << " axis " << k;
  }
  EXPECT_GT(m.mesh.total_area(), 0);
  for (const auto& n : m.mesh.face_normals()) ASSERT_NEAR(n.norm(), 1.0f, 1e-4f);
  if (!r.closed) return;
  // Closed and consistently oriented once identical vertices are merged: every directed edge
  // occurs once and its reverse once.
  std::map<std::pair<int, int>, int> edges;
  for (const auto& f : m.mesh.faces()) {
    for (int k = 0; k < 3; ++k) ++edges[{f[k], f[(k + 1) % 3]}];
  }
  std::size_t bad_edges = 0;
  for (const auto& [e, n] : edges) {
    if (n != 1 || edges.count({e.second, e.first}) != 1) ++bad_edges;
  }
  EXPECT_EQ(bad_edges, 0u) << r.file;
}

INSTANTIATE_TEST_SUITE_P(
    Shared, MeshIoRealDataTest,
    ::testing::Values(
        RealMesh{
            "1002_tray_bottom.STL", "stl-ascii", 4520, 1e-3, {355.6, 3.175, 355.6}, 1e-3, true},
        RealMesh{"plate_holes.STL", "stl-binary", 1252, 1e-3, {203.2, 304.8, 12.7}, 1e-3, true},
        // The README rounds: featuretype is 1.375 in thick, the teapot 63.17 × 39.31 × 29.48.
        RealMesh{"featuretype.STL", "stl-binary", 3476, 0.0254, {5.0, 2.5, 1.375}, 1e-4, false},
        RealMesh{"teapot.stl", "stl-binary", 894, 1e-3, {63.1697, 39.3084, 29.4813}, 1e-3, false}),
    [](const ::testing::TestParamInfo<RealMesh>& param_info) {
      std::string name;
      for (const char* c = param_info.param.file; *c != '\0' && *c != '.'; ++c) {
        name += std::isalnum(static_cast<unsigned char>(*c)) ? *c : '_';
      }
      return name;
    });

// Corner normals: a sharp edge keeps each side's face normal; a smooth tessellation equals the
// vertex normals.
TEST(MeshCornerNormalsTest, SharpEdgesKeepFaceNormalsSmoothSurfacesAverage) {
  // An L-shaped fold: a 10 × 10 mm square in z = 0 (normal +Z) and one in x = 0.01 (normal +X)
  // sharing the edge x = 0.01: a 90° crease.
  const TriangleMesh fold({{0, 0, 0}, {0.01f, 0, 0}, {0.01f, 0.01f, 0}, {0, 0.01f, 0},
                           {0.01f, 0, -0.01f}, {0.01f, 0.01f, -0.01f}},
                          {{0, 1, 2}, {0, 2, 3}, {1, 4, 5}, {1, 5, 2}});
  ASSERT_EQ(fold.corner_normals().size(), 12u);
  for (int f = 0; f < 4; ++f) {
    for (int c = 0; c < 3; ++c) {
      EXPECT_TRUE(fold.corner_normal(f, c).isApprox(fold.face_normals()[f], 1e-6f))
          << "face " << f << " corner " << c;
    }
  }
  // The averaged vertex normal on the crease is far off both faces: what corner normals avoid.
  EXPECT_LT(fold.vertex_normals()[1].dot(Eigen::Vector3f::UnitZ()), std::cos(0.35f));

  // A gently curved strip (5° between neighbouring facets): corner normals = vertex normals.
  std::vector<Eigen::Vector3f> v;
  std::vector<Eigen::Vector3i> faces;
  for (int i = 0; i <= 8; ++i) {
    const double a = (i - 4) * 5.0 * 3.14159265358979323846 / 180.0;
    v.emplace_back(static_cast<float>(std::sin(a)), 0.0f, static_cast<float>(std::cos(a)));
    v.emplace_back(static_cast<float>(std::sin(a)), 1.0f, static_cast<float>(std::cos(a)));
  }
  for (int i = 0; i < 8; ++i) {
    faces.emplace_back(2 * i, 2 * i + 3, 2 * i + 1);
    faces.emplace_back(2 * i, 2 * i + 2, 2 * i + 3);
  }
  const TriangleMesh strip(v, faces);
  for (std::size_t f = 0; f < strip.num_faces(); ++f) {
    ASSERT_GT(strip.face_normals()[f].z(), 0.9f);  // outward (+Z side)
    for (int c = 0; c < 3; ++c) {
      const int vi = strip.faces()[f][c];
      EXPECT_TRUE(strip.corner_normal(static_cast<int>(f), c)
                      .isApprox(strip.vertex_normals()[static_cast<std::size_t>(vi)], 1e-6f));
    }
  }
}

}  // namespace
}  // namespace cfrp::geometry
