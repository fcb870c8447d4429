#include "mapping/deviation.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <numbers>
#include <sstream>
#include <stdexcept>
#include <string>

namespace cfrp::mapping {

namespace {

enum class PlyFormat { kAscii, kLittle, kBig };

struct PlyProperty {
  std::string name;
  std::string type;            // scalar type, or the item type of a list
  std::string count_type;      // non-empty for lists
};
struct PlyElement {
  std::string name;
  std::size_t count = 0;
  std::vector<PlyProperty> props;
};

int type_size(const std::string& t) {
  if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
  if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
  if (t == "int" || t == "uint" || t == "int32" || t == "uint32" || t == "float" ||
      t == "float32")
    return 4;
  if (t == "double" || t == "float64") return 8;
  return 0;
}

double read_binary(std::istream& in, const std::string& t, PlyFormat f) {
  unsigned char b[8];
  const int n = type_size(t);
  in.read(reinterpret_cast<char*>(b), n);
  if (!in) throw std::runtime_error("truncated data");
  if ((f == PlyFormat::kBig) == (std::endian::native == std::endian::little)) std::reverse(b, b + n);
  const auto as = [&]<typename T>(T) {
    T v;
    std::memcpy(&v, b, sizeof(T));
    return static_cast<double>(v);
  };
  if (t == "char" || t == "int8") return as(std::int8_t{});
  if (t == "uchar" || t == "uint8") return as(std::uint8_t{});
  if (t == "short" || t == "int16") return as(std::int16_t{});
  if (t == "ushort" || t == "uint16") return as(std::uint16_t{});
  if (t == "int" || t == "int32") return as(std::int32_t{});
  if (t == "uint" || t == "uint32") return as(std::uint32_t{});
  if (t == "float" || t == "float32") return as(float{});
  return as(double{});
}

double read_value(std::istream& in, const std::string& t, PlyFormat f) {
  if (f != PlyFormat::kAscii) return read_binary(in, t, f);
  double v;
  if (!(in >> v)) throw std::runtime_error("truncated or malformed ASCII data");
  return v;
}

}  // namespace

std::vector<Eigen::Vector3f> load_nominal_field(const std::filesystem::path& path,
                                                const geometry::TriangleMesh& mesh) {
  const std::string where = "nominal fibre field '" + path.string() + "': ";
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(where + "cannot open the file");
  try {
    std::string line;
    std::getline(in, line);
    if (line != "ply" && line != "ply\r") throw std::runtime_error("not a PLY file");
    PlyFormat fmt = PlyFormat::kAscii;
    std::vector<PlyElement> elements;
    bool header_done = false;
    while (std::getline(in, line)) {
      if (!line.empty() && line.back() == '\r') line.pop_back();
      std::istringstream ls(line);
      std::string word;
      ls >> word;
      if (word == "format") {
        std::string f;
        ls >> f;
        if (f == "ascii") fmt = PlyFormat::kAscii;
        else if (f == "binary_little_endian") fmt = PlyFormat::kLittle;
        else if (f == "binary_big_endian") fmt = PlyFormat::kBig;
        else throw std::runtime_error("unknown format '" + f + "'");
      } else if (word == "element") {
        PlyElement e;
        ls >> e.name >> e.count;
        if (!ls) throw std::runtime_error("malformed element line '" + line + "'");
        elements.push_back(e);
      } else if (word == "property") {
        if (elements.empty()) throw std::runtime_error("property before any element");
        PlyProperty p;
        std::string t;
        ls >> t;
        if (t == "list") {
          ls >> p.count_type >> p.type >> p.name;
          if (type_size(p.count_type) == 0) throw std::runtime_error("unknown type in '" + line + "'");
        } else {
          p.type = t;
          ls >> p.name;
        }
        if (!ls || type_size(p.type) == 0)
          throw std::runtime_error("unknown property type in '" + line + "'");
        elements.back().props.push_back(p);
      } else if (word == "end_header") {
        header_done = true;
        break;
      }
    }
    if (!header_done) throw std::runtime_error("malformed header (no end_header)");
    const auto face_it = std::find_if(elements.begin(), elements.end(),
                                      [](const PlyElement& e) { return e.name == "face"; });
    if (face_it == elements.end()) throw std::runtime_error("no face element");
    int ix = -1, iy = -1, iz = -1;
    for (std::size_t i = 0; i < face_it->props.size(); ++i) {
      const auto& n = face_it->props[i].name;
      if (face_it->props[i].count_type.empty()) {
        if (n == "fx") ix = static_cast<int>(i);
        if (n == "fy") iy = static_cast<int>(i);
        if (n == "fz") iz = static_cast<int>(i);
      }
    }
    if (ix < 0 || iy < 0 || iz < 0) throw std::runtime_error("no fx/fy/fz face properties");
    if (face_it->count != mesh.num_faces())
      throw std::runtime_error("has " + std::to_string(face_it->count) + " faces but the mesh has " +
                               std::to_string(mesh.num_faces()));
    std::vector<Eigen::Vector3f> out;
    out.reserve(face_it->count);
    for (auto e = elements.begin(); e != elements.end(); ++e) {
      const bool is_face = e == face_it;
      for (std::size_t r = 0; r < e->count; ++r) {
        double v[3] = {0, 0, 0};
        for (std::size_t i = 0; i < e->props.size(); ++i) {
          const auto& p = e->props[i];
          if (!p.count_type.empty()) {
            const auto n = static_cast<std::size_t>(read_value(in, p.count_type, fmt));
            for (std::size_t k = 0; k < n; ++k) read_value(in, p.type, fmt);
            continue;
          }
          const double x = read_value(in, p.type, fmt);
          if (is_face) {
            if (static_cast<int>(i) == ix) v[0] = x;
            if (static_cast<int>(i) == iy) v[1] = x;
            if (static_cast<int>(i) == iz) v[2] = x;
          }
        }
        if (!is_face) continue;
        const Eigen::Vector3d d(v[0], v[1], v[2]);
        if (!d.allFinite() || d.norm() == 0)
          throw std::runtime_error("face " + std::to_string(r) + " has a zero or non-finite direction");
        out.push_back(d.normalized().cast<float>());
      }
      if (is_face) break;  // later elements are not needed
    }
    return out;
  } catch (const std::runtime_error& e) {
    throw std::runtime_error(where + e.what());
  }
}

double axial_deviation_rad(const Eigen::Vector3f& d, const Eigen::Vector3f& f,
                           const Eigen::Vector3f& n) {
  Eigen::Vector3d a = d.cast<double>(), b = f.cast<double>();
  const Eigen::Vector3d nn = n.cast<double>();
  if (nn.squaredNorm() > 0) {
    const Eigen::Vector3d u = nn.normalized();
    a -= a.dot(u) * u;
    b -= b.dot(u) * u;
  }
  const double la = a.norm(), lb = b.norm();
  if (!(la > 1e-9 && lb > 1e-9)) return std::numeric_limits<double>::quiet_NaN();
  const double c = std::min(1.0, std::abs(a.dot(b)) / (la * lb));
  // atan2 form is accurate near 0 where acos is not.
  const double s = a.cross(b).norm() / (la * lb);
  return std::atan2(s, c);
}

DeviationReport compute_deviation(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                  const std::vector<Eigen::Vector3f>& nominal,
                                  const DeviationConfig& config) {
  if (nominal.size() != mesh.num_faces())
    throw std::invalid_argument("deviation: nominal field has " + std::to_string(nominal.size()) +
                                " faces but the mesh has " + std::to_string(mesh.num_faces()));
  DeviationReport rep;
  const std::size_t nf = mesh.num_faces();
  rep.faces.assign(nf, {});
  std::vector<double> face_sum(nf, 0.0);
  std::vector<std::uint32_t> face_fail(nf, 0);
  const double tol = config.tolerance_deg;
  std::vector<float> valid;
  map.for_each_voxel([&](const FusedVoxel& v) {
    ++rep.voxels;
    if (v.triangle_id < 0 || static_cast<std::size_t>(v.triangle_id) >= nf) {
      ++rep.voxels_skipped;
      rep.voxel_deg.push_back(NAN);
      return;
    }
    const auto f = static_cast<std::size_t>(v.triangle_id);
    const Eigen::Vector3f n =
        config.mode == DeviationMode::kInPlane ? v.normal : Eigen::Vector3f::Zero();
    const double dev = axial_deviation_rad(v.direction, nominal[f], n) * 180 / std::numbers::pi;
    if (!std::isfinite(dev)) {
      ++rep.voxels_skipped;
      rep.voxel_deg.push_back(NAN);
      return;
    }
    rep.voxel_deg.push_back(static_cast<float>(dev));
    valid.push_back(static_cast<float>(dev));
    auto& fd = rep.faces[f];
    ++fd.voxels;
    face_sum[f] += dev;
    fd.max_deg = std::max(fd.max_deg, static_cast<float>(dev));
    if (dev > tol) {
      ++face_fail[f];
      ++rep.voxels_failed;
    }
  });
  const double s2 = map.config().voxel_size_m * map.config().voxel_size_m;
  rep.failed_area_voxels_m2 = static_cast<double>(rep.voxels_failed) * s2;
  for (std::size_t f = 0; f < nf; ++f) {
    auto& fd = rep.faces[f];
    if (fd.voxels == 0) continue;
    fd.mean_deg = static_cast<float>(face_sum[f] / fd.voxels);
    fd.fail_fraction = static_cast<float>(face_fail[f]) / static_cast<float>(fd.voxels);
    fd.pass = fd.mean_deg <= tol;
    rep.faces_failed += fd.pass ? 0 : 1;
    rep.failed_area_faces_m2 += mesh.face_areas()[f] * fd.fail_fraction;
  }
  if (!valid.empty()) {
    double sum = 0, sum2 = 0;
    for (float d : valid) {
      sum += d;
      sum2 += static_cast<double>(d) * d;
    }
    rep.mean_deg = sum / static_cast<double>(valid.size());
    rep.rms_deg = std::sqrt(sum2 / static_cast<double>(valid.size()));
    std::sort(valid.begin(), valid.end());
    const auto at = [&](double q) {
      return valid[std::min(valid.size() - 1, static_cast<std::size_t>(q * static_cast<double>(valid.size())))];
    };
    rep.median_deg = at(0.5);
    rep.p95_deg = at(0.95);
    rep.max_deg = valid.back();
  }
  return rep;
}

}  // namespace cfrp::mapping
