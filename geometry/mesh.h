// Triangle mesh of a part in its CAD frame ("part"), in metres.
//
// Faces are counter-clockwise seen from outside: the face normal (v1 - v0) × (v2 - v0) points out
// of the material, towards where a camera may look from. Vertex normals are area-weighted means
// of the adjacent face normals. Corner normals (the shading normals interpolated over a face by
// every projector, the renderer and the ground truth) respect creases: the normal at corner c of
// face f is the area-weighted mean of the normals of the faces around that vertex that are
// within kCreaseAngleDeg of f's own normal, so a sharp CAD edge (a plate's rim, a flange) keeps
// its faces' normals instead of a 45° average across the edge. Loading keeps the file's face
// order, so face index = triangle id everywhere (projectors, ground truth, fusion statistics).
//
// Thread-compatible value type; a const TriangleMesh may be shared between threads.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <limits>
#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

namespace cfrp::geometry {

struct AlignedBox3 {
  Eigen::Vector3d min = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d max = Eigen::Vector3d::Constant(-std::numeric_limits<double>::infinity());
  Eigen::Vector3d size() const { return max - min; }
  Eigen::Vector3d center() const { return 0.5 * (min + max); }
  void extend(const Eigen::Vector3d& p) {
    min = min.cwiseMin(p);
    max = max.cwiseMax(p);
  }
};

// Adjacent faces whose normals differ by more than this are not smoothed into each other's
// corner normals (a feature edge of the CAD model).
inline constexpr double kCreaseAngleDeg = 45.0;

class TriangleMesh {
 public:
  TriangleMesh() = default;
  // Takes vertices (m) and faces (vertex indices). Throws MeshError if an index is out of range
  // or a vertex is not finite. Computes normals, areas and bounds.
  TriangleMesh(std::vector<Eigen::Vector3f> vertices, std::vector<Eigen::Vector3i> faces);

  const std::vector<Eigen::Vector3f>& vertices() const { return vertices_; }
  const std::vector<Eigen::Vector3i>& faces() const { return faces_; }
  const std::vector<Eigen::Vector3f>& face_normals() const { return face_normals_; }
  const std::vector<Eigen::Vector3f>& vertex_normals() const { return vertex_normals_; }
  // Unit normal at corner c of face f: corner_normals()[3 f + c] (see the top of this file).
  const std::vector<Eigen::Vector3f>& corner_normals() const { return corner_normals_; }
  const Eigen::Vector3f& corner_normal(int face, int corner) const {
    return corner_normals_[3 * static_cast<std::size_t>(face) + static_cast<std::size_t>(corner)];
  }
  const std::vector<double>& face_areas() const { return face_areas_; }  // m²
  const AlignedBox3& bounds() const { return bounds_; }
  std::size_t num_faces() const { return faces_.size(); }
  std::size_t num_vertices() const { return vertices_.size(); }
  double total_area() const { return total_area_; }  // m²

  Eigen::Vector3f vertex(int face, int corner) const { return vertices_[faces_[face][corner]]; }

  // Returns a copy with every vertex mapped through T_new_old (rotation + translation).
  TriangleMesh transformed(const Eigen::Isometry3d& T_new_old) const;

 private:
  void compute_derived();
  void compute_corner_normals();

  std::vector<Eigen::Vector3f> vertices_;
  std::vector<Eigen::Vector3i> faces_;
  std::vector<Eigen::Vector3f> face_normals_;
  std::vector<Eigen::Vector3f> vertex_normals_;
  std::vector<Eigen::Vector3f> corner_normals_;
  std::vector<double> face_areas_;
  AlignedBox3 bounds_;
  double total_area_ = 0;
};

// Every mesh loading or writing problem: the message names the file and what is wrong.
class MeshError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct MeshLoadOptions {
  // Length of one file unit in metres: 1e-3 for mm, 0.0254 for inches, 1 for m. STL has no unit
  // field, so the caller must say (from config or the command line).
  double unit_m = 1e-3;
  // Faces with area below this (m²) or with repeated vertex indices are dropped and counted.
  double min_face_area_m2 = 1e-14;
};

struct MeshLoadReport {
  std::size_t faces_in_file = 0;
  std::size_t degenerate_faces_dropped = 0;
  std::string format;  // "stl-ascii", "stl-binary", "ply", "obj", ...
};

struct LoadedMesh {
  TriangleMesh mesh;
  MeshLoadReport report;
};

// Loads STL (ASCII and binary, including binary files whose header starts with "solid"), PLY and
// OBJ. Throws MeshError for a missing file, an unknown extension, truncated or inconsistent
// files, non-finite vertices, indices out of range, and a mesh with no valid face.
LoadedMesh load_mesh(const std::filesystem::path& path, const MeshLoadOptions& options = {});

// Writes binary little-endian PLY / binary STL in the given unit (default mm). Throws MeshError.
void write_ply(const TriangleMesh& mesh, const std::filesystem::path& path, double unit_m = 1e-3);
void write_stl(const TriangleMesh& mesh, const std::filesystem::path& path, double unit_m = 1e-3);

// Parses a unit name: "m", "mm", "cm", "in"/"inch". Throws std::invalid_argument otherwise.
double parse_length_unit(const std::string& name);

}  // namespace cfrp::geometry
