#include "geometry/mesh.h"

#include <Eigen/Geometry>
#include <cmath>
#include <string>

namespace cfrp::geometry {

TriangleMesh::TriangleMesh(std::vector<Eigen::Vector3f> vertices,
                           std::vector<Eigen::Vector3i> faces)
    : vertices_(std::move(vertices)), faces_(std::move(faces)) {
  const int n = static_cast<int>(vertices_.size());
  for (std::size_t i = 0; i < vertices_.size(); ++i) {
    if (!vertices_[i].allFinite()) {
      throw MeshError("mesh vertex " + std::to_string(i) + " is not finite");
    }
  }
  for (std::size_t f = 0; f < faces_.size(); ++f) {
    for (int c = 0; c < 3; ++c) {
      if (faces_[f][c] < 0 || faces_[f][c] >= n) {
        throw MeshError("mesh face " + std::to_string(f) + " has vertex index " +
                        std::to_string(faces_[f][c]) + " out of range [0, " + std::to_string(n) +
                        ")");
      }
    }
  }
  compute_derived();
}

void TriangleMesh::compute_derived() {
  face_normals_.resize(faces_.size());
  face_areas_.resize(faces_.size());
  vertex_normals_.assign(vertices_.size(), Eigen::Vector3f::Zero());
  std::vector<Eigen::Vector3d> vn(vertices_.size(), Eigen::Vector3d::Zero());
  total_area_ = 0;
  bounds_ = AlignedBox3{};
  for (const auto& v : vertices_) bounds_.extend(v.cast<double>());
  for (std::size_t f = 0; f < faces_.size(); ++f) {
    const Eigen::Vector3d a = vertices_[faces_[f][0]].cast<double>();
    const Eigen::Vector3d b = vertices_[faces_[f][1]].cast<double>();
    const Eigen::Vector3d c = vertices_[faces_[f][2]].cast<double>();
    const Eigen::Vector3d cr = (b - a).cross(c - a);
    const double norm = cr.norm();
    face_areas_[f] = 0.5 * norm;
    total_area_ += face_areas_[f];
    face_normals_[f] = norm > 0 ? Eigen::Vector3f((cr / norm).cast<float>()) : Eigen::Vector3f::Zero();
    for (int k = 0; k < 3; ++k) vn[faces_[f][k]] += cr;  // |cr| = 2 area: area weighting
  }
  for (std::size_t i = 0; i < vn.size(); ++i) {
    const double norm = vn[i].norm();
    vertex_normals_[i] = norm > 0 ? Eigen::Vector3f((vn[i] / norm).cast<float>()) : Eigen::Vector3f::Zero();
  }
  compute_corner_normals();
}

void TriangleMesh::compute_corner_normals() {
  // Faces around each vertex (CSR), then per corner the area-weighted sum over the faces within
  // the crease angle of the corner's own face (itself included).
  const std::size_t nv = vertices_.size(), nf = faces_.size();
  std::vector<std::uint32_t> begin(nv + 1, 0), adj(3 * nf);
  for (const auto& f : faces_) {
    for (int k = 0; k < 3; ++k) ++begin[static_cast<std::size_t>(f[k]) + 1];
  }
  for (std::size_t i = 0; i < nv; ++i) begin[i + 1] += begin[i];
  std::vector<std::uint32_t> fill(begin.begin(), begin.end() - 1);
  for (std::size_t f = 0; f < nf; ++f) {
    for (int k = 0; k < 3; ++k) {
      adj[fill[static_cast<std::size_t>(faces_[f][k])]++] = static_cast<std::uint32_t>(f);
    }
  }
  const double cos_crease = std::cos(kCreaseAngleDeg * 3.14159265358979323846 / 180.0);
  corner_normals_.assign(3 * nf, Eigen::Vector3f::Zero());
  for (std::size_t f = 0; f < nf; ++f) {
    const Eigen::Vector3d nfd = face_normals_[f].cast<double>();
    for (int c = 0; c < 3; ++c) {
      const auto v = static_cast<std::size_t>(faces_[f][c]);
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      for (std::uint32_t a = begin[v]; a < begin[v + 1]; ++a) {
        const std::uint32_t g = adj[a];
        const Eigen::Vector3d ng = face_normals_[g].cast<double>();
        if (g == f || ng.dot(nfd) >= cos_crease) sum += 2.0 * face_areas_[g] * ng;
      }
      const double norm = sum.norm();
      corner_normals_[3 * f + static_cast<std::size_t>(c)] =
          norm > 0 ? Eigen::Vector3f((sum / norm).cast<float>()) : face_normals_[f];
    }
  }
}

TriangleMesh TriangleMesh::transformed(const Eigen::Isometry3d& T_new_old) const {
  std::vector<Eigen::Vector3f> v(vertices_.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    v[i] = (T_new_old * vertices_[i].cast<double>()).cast<float>();
  }
  return TriangleMesh(std::move(v), faces_);
}

}  // namespace cfrp::geometry
