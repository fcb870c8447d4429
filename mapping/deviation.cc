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
#include <unordered_map>

#include "mapping/coverage.h"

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

NominalField load_nominal_field(const std::filesystem::path& path,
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
    int ix = -1, iy = -1, iz = -1, iwx = -1, iwy = -1, iwz = -1;
    for (std::size_t i = 0; i < face_it->props.size(); ++i) {
      const auto& n = face_it->props[i].name;
      if (face_it->props[i].count_type.empty()) {
        if (n == "fx") ix = static_cast<int>(i);
        if (n == "fy") iy = static_cast<int>(i);
        if (n == "fz") iz = static_cast<int>(i);
        if (n == "wx") iwx = static_cast<int>(i);
        if (n == "wy") iwy = static_cast<int>(i);
        if (n == "wz") iwz = static_cast<int>(i);
      }
    }
    if (ix < 0 || iy < 0 || iz < 0) throw std::runtime_error("no fx/fy/fz face properties");
    const bool has_other = iwx >= 0 || iwy >= 0 || iwz >= 0;
    if (has_other && (iwx < 0 || iwy < 0 || iwz < 0))
      throw std::runtime_error("only some of the wx/wy/wz face properties (the other yarn axis)");
    if (face_it->count != mesh.num_faces())
      throw std::runtime_error("has " + std::to_string(face_it->count) + " faces but the mesh has " +
                               std::to_string(mesh.num_faces()));
    NominalField out;
    out.axis.reserve(face_it->count);
    if (has_other) out.other.reserve(face_it->count);
    for (auto e = elements.begin(); e != elements.end(); ++e) {
      const bool is_face = e == face_it;
      for (std::size_t r = 0; r < e->count; ++r) {
        double v[3] = {0, 0, 0}, w[3] = {0, 0, 0};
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
            if (static_cast<int>(i) == iwx) w[0] = x;
            if (static_cast<int>(i) == iwy) w[1] = x;
            if (static_cast<int>(i) == iwz) w[2] = x;
          }
        }
        if (!is_face) continue;
        const Eigen::Vector3d d(v[0], v[1], v[2]);
        if (!d.allFinite() || d.norm() == 0)
          throw std::runtime_error("face " + std::to_string(r) + " has a zero or non-finite direction");
        out.axis.push_back(d.normalized().cast<float>());
        if (has_other) {
          const Eigen::Vector3d o(w[0], w[1], w[2]);
          if (!o.allFinite())
            throw std::runtime_error("face " + std::to_string(r) + " has a non-finite wx/wy/wz");
          out.other.push_back(o.norm() > 1e-6 ? Eigen::Vector3f(o.normalized().cast<float>())
                                              : Eigen::Vector3f::Zero());
        }
      }
      if (is_face) break;  // later elements are not needed
    }
    return out;
  } catch (const std::runtime_error& e) {
    throw std::runtime_error(where + e.what());
  }
}

const Eigen::Vector3f& nearer_axis(const Eigen::Vector3f& d, const Eigen::Vector3f& a,
                                   const Eigen::Vector3f& b, const Eigen::Vector3f& n) {
  if (b.squaredNorm() == 0) return a;
  return axial_deviation_rad(d, b, n) < axial_deviation_rad(d, a, n) ? b : a;  // NaN: a
}

const Eigen::Vector3f& NominalField::nearest(std::size_t face, const Eigen::Vector3f& d,
                                             const Eigen::Vector3f& n) const {
  return other.empty() ? axis[face] : nearer_axis(d, axis[face], other[face], n);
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

namespace {

void check_nominal(const NominalField& nominal, std::size_t faces) {
  if (nominal.num_faces() != faces || (!nominal.other.empty() && nominal.other.size() != faces))
    throw std::invalid_argument("deviation: nominal field has " +
                                std::to_string(nominal.num_faces()) + " faces (" +
                                std::to_string(nominal.other.size()) + " other axes) but the mesh has " +
                                std::to_string(faces));
}

}  // namespace

DeviationReport compute_deviation(const geometry::TriangleMesh& mesh, const FusionMap& map,
                                  const NominalField& nominal, const DeviationConfig& config) {
  check_nominal(nominal, mesh.num_faces());
  DeviationReport rep;
  const std::size_t nf = mesh.num_faces();
  rep.faces.assign(nf, {});
  std::vector<double> face_sum(nf, 0.0);
  std::vector<std::uint32_t> face_fail(nf, 0);
  const double tol = config.tolerance_deg;
  std::vector<float> valid;
  map.for_each_voxel([&](const FusedVoxel& v) {
    ++rep.voxels;
    if (!v.fibre || v.triangle_id < 0 || static_cast<std::size_t>(v.triangle_id) >= nf) {
      ++rep.voxels_skipped;
      rep.voxel_deg.push_back(NAN);
      return;
    }
    const auto f = static_cast<std::size_t>(v.triangle_id);
    const Eigen::Vector3f n =
        config.mode == DeviationMode::kInPlane ? v.normal : Eigen::Vector3f::Zero();
    const double dev =
        axial_deviation_rad(v.direction, nominal.nearest(f, v.direction, n), n) * 180 / std::numbers::pi;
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

double signed_axial_deviation_rad(const Eigen::Vector3f& d, const Eigen::Vector3f& f,
                                  const Eigen::Vector3f& n) {
  const Eigen::Vector3d nn = n.cast<double>();
  if (!(nn.squaredNorm() > 0)) return std::numeric_limits<double>::quiet_NaN();
  const Eigen::Vector3d u = nn.normalized();
  Eigen::Vector3d a = d.cast<double>(), b = f.cast<double>();
  a -= a.dot(u) * u;
  b -= b.dot(u) * u;
  const double la = a.norm(), lb = b.norm();
  if (!(la > 1e-9 && lb > 1e-9)) return std::numeric_limits<double>::quiet_NaN();
  // angle from b to a about u, in (−π, π]; axial: reduce to (−π/2, π/2].
  double t = std::atan2(u.dot(b.cross(a)), a.dot(b));
  if (t > std::numbers::pi / 2) t -= std::numbers::pi;
  if (t <= -std::numbers::pi / 2) t += std::numbers::pi;
  return t;
}

std::vector<std::string> RegionalDeviationConfig::validate() const {
  std::vector<std::string> p;
  if (!(period_deg == 180 || period_deg == 90))
    p.push_back("deviation.period_deg must be 180 (one fibre family) or 90 (an orthogonal fabric), got " +
                std::to_string(period_deg));
  if (!(tolerance_deg >= 0 && tolerance_deg < period_deg / 2))
    p.push_back("deviation.tolerance_deg must be in [0, " + std::to_string(period_deg / 2) +
                "), got " + std::to_string(tolerance_deg));
  if (!(smoothing_radius_m >= 0 && smoothing_radius_m <= 0.1))
    p.push_back("deviation.smoothing_radius_m must be in [0, 0.1] m, got " +
                std::to_string(smoothing_radius_m));
  if (!(max_normal_angle_deg >= 0 && max_normal_angle_deg <= 180))
    p.push_back("deviation.max_normal_angle_deg must be in [0, 180], got " +
                std::to_string(max_normal_angle_deg));
  if (!(min_region_area_m2 >= 0 && std::isfinite(min_region_area_m2)))
    p.push_back("deviation.min_region_area_m2 must be finite and >= 0, got " +
                std::to_string(min_region_area_m2));
  return p;
}

namespace {

// 21 bits per axis, biased: keys of cells / voxels within ±2²⁰.
inline std::uint64_t pack_key(const Eigen::Vector3i& k) {
  const auto u = [](int c) {
    return static_cast<std::uint64_t>(static_cast<std::int64_t>(c) + (std::int64_t{1} << 20)) &
           ((std::uint64_t{1} << 21) - 1);
  };
  return u(k.x()) | (u(k.y()) << 21) | (u(k.z()) << 42);
}

}  // namespace

RegionalDeviationReport regional_deviation(std::span<const DeviationSample> samples,
                                           const RegionalDeviationConfig& config) {
  if (const auto problems = config.validate(); !problems.empty()) {
    std::string msg = "invalid regional deviation config:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
  const std::size_t n = samples.size();
  RegionalDeviationReport rep;
  rep.samples = n;
  rep.smoothed_deg.assign(n, NAN);
  rep.region.assign(n, -1);
  constexpr double kDeg = 180 / std::numbers::pi;
  std::vector<std::uint32_t> valid;
  valid.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    const auto& s = samples[i];
    if (std::isfinite(s.signed_rad) && s.point.allFinite() && s.normal.allFinite() &&
        std::isfinite(s.area_m2) && s.area_m2 >= 0) {
      valid.push_back(static_cast<std::uint32_t>(i));
      rep.area_m2 += s.area_m2;
    } else {
      ++rep.samples_skipped;
    }
  }
  // 1–2. Smoothed signed angle over the neighbourhood (uniform grid of cells of the radius; a
  // sample's neighbours lie in the 27 cells around its own): the weighted median of the angles
  // about their circular mean (period P: angles m·θ with m = 2π/P on the unit circle).
  const double period = config.period_deg * std::numbers::pi / 180;
  const double mult = 2 * std::numbers::pi / period;
  const auto wrap = [period](double t) {  // into (−P/2, P/2]
    t -= period * std::round(t / period);
    return t <= -period / 2 ? t + period : t;
  };
  std::vector<float> smoothed(n, NAN);
  const double r = config.smoothing_radius_m;
  if (r <= 0) {
    for (std::uint32_t i : valid) smoothed[i] = static_cast<float>(wrap(samples[i].signed_rad));
  } else {
    const float r2 = static_cast<float>(r * r);
    const float cos_max =
        static_cast<float>(std::cos(config.max_normal_angle_deg * std::numbers::pi / 180));
    const double inv = 1 / r;
    std::vector<std::pair<std::uint64_t, std::uint32_t>> cell(valid.size());
    for (std::size_t k = 0; k < valid.size(); ++k) {
      const Eigen::Vector3f& p = samples[valid[k]].point;
      cell[k] = {pack_key(Eigen::Vector3i(static_cast<int>(std::floor(p.x() * inv)),
                                          static_cast<int>(std::floor(p.y() * inv)),
                                          static_cast<int>(std::floor(p.z() * inv)))),
                 valid[k]};
    }
    std::sort(cell.begin(), cell.end());
    // Angle, weight and the weighted point on the circle of every sample, in cell order
    // (contiguous reads in the loop).
    struct Item {
      Eigen::Vector3f p, nrm;
      float theta, w, c, s;
    };
    std::vector<Item> items(cell.size());
    for (std::size_t k = 0; k < cell.size(); ++k) {
      const auto& sm = samples[cell[k].second];
      const double t = wrap(sm.signed_rad);
      items[k] = {sm.point,
                  sm.normal,
                  static_cast<float>(t),
                  sm.area_m2,
                  static_cast<float>(sm.area_m2 * std::cos(mult * t)),
                  static_cast<float>(sm.area_m2 * std::sin(mult * t))};
    }
    std::unordered_map<std::uint64_t, std::pair<std::uint32_t, std::uint32_t>> range;
    range.reserve(cell.size() / 8 + 16);
    for (std::size_t k = 0; k < cell.size();) {
      std::size_t e = k;
      while (e < cell.size() && cell[e].first == cell[k].first) ++e;
      range[cell[k].first] = {static_cast<std::uint32_t>(k), static_cast<std::uint32_t>(e)};
      k = e;
    }
    constexpr std::uint64_t kM = (std::uint64_t{1} << 21) - 1;
    std::vector<std::pair<std::uint32_t, std::uint32_t>> near;
    std::vector<std::uint32_t> nb;                  // the neighbours of one sample
    std::vector<std::pair<float, float>> offsets;   // (θ − centre wrapped, w)
    for (const auto& [key, own] : range) {
      const int cx = static_cast<int>(key & kM), cy = static_cast<int>((key >> 21) & kM),
                cz = static_cast<int>((key >> 42) & kM);
      near.clear();
      for (int dz = -1; dz <= 1; ++dz)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            const int x = cx + dx, y = cy + dy, z = cz + dz;
            if (x < 0 || y < 0 || z < 0 || x > static_cast<int>(kM) || y > static_cast<int>(kM) ||
                z > static_cast<int>(kM))
              continue;
            const auto it = range.find(static_cast<std::uint64_t>(x) |
                                       (static_cast<std::uint64_t>(y) << 21) |
                                       (static_cast<std::uint64_t>(z) << 42));
            if (it != range.end()) near.push_back(it->second);
          }
      for (std::uint32_t k = own.first; k < own.second; ++k) {
        const Item& a = items[k];
        double c = 0, s = 0, wsum = 0;
        nb.clear();
        for (const auto& [b0, b1] : near)
          for (std::uint32_t m = b0; m < b1; ++m) {
            const Item& b = items[m];
            if ((b.p - a.p).squaredNorm() > r2 || b.nrm.dot(a.nrm) < cos_max) continue;
            c += b.c;
            s += b.s;
            wsum += b.w;
            nb.push_back(m);
          }
        // All weights 0 (zero-area samples), or no direction: the sample's own angle.
        if (!(wsum > 0) || (c == 0 && s == 0)) {
          smoothed[cell[k].second] = a.theta;
          continue;
        }
        // The circular mean is pulled towards 0 by outliers spread over the period (pixels
        // straddling tow boundaries: their weight adds to c, not to s); the weighted median
        // of the offsets from it is not.
        const double centre = std::atan2(s, c) / mult;
        offsets.clear();
        for (std::uint32_t m : nb)
          offsets.emplace_back(static_cast<float>(wrap(items[m].theta - centre)), items[m].w);
        std::sort(offsets.begin(), offsets.end());
        double acc = 0, med = offsets.back().first;
        for (const auto& [off, w] : offsets) {
          acc += w;
          if (acc >= 0.5 * wsum) {
            med = off;
            break;
          }
        }
        smoothed[cell[k].second] = static_cast<float>(wrap(centre + med));
      }
    }
  }
  // 3. Failing samples, connected through the 26 neighbours of the voxel grid.
  const double tol = config.tolerance_deg / kDeg;
  std::unordered_map<std::uint64_t, std::uint32_t> failing;
  for (std::uint32_t i : valid) {
    rep.smoothed_deg[i] = static_cast<float>(std::abs(smoothed[i]) * kDeg);
    if (std::abs(smoothed[i]) > tol) {
      ++rep.samples_failed;
      failing.emplace(pack_key(samples[i].key), i);
    }
  }
  std::vector<std::uint32_t> order;  // failing samples ascending (deterministic regions)
  order.reserve(failing.size());
  for (std::uint32_t i : valid)
    if (std::abs(smoothed[i]) > tol) order.push_back(i);
  std::vector<std::uint8_t> done(n, 0);
  std::vector<std::uint32_t> stack, members;
  struct Found {
    DeviationRegion r;
    std::vector<std::uint32_t> members;
  };
  std::vector<Found> found;
  for (std::uint32_t i0 : order) {
    if (done[i0]) continue;
    members.clear();
    stack.assign(1, i0);
    done[i0] = 1;
    while (!stack.empty()) {
      const std::uint32_t i = stack.back();
      stack.pop_back();
      members.push_back(i);
      const Eigen::Vector3i& k = samples[i].key;
      for (int dz = -1; dz <= 1; ++dz)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            if (dx == 0 && dy == 0 && dz == 0) continue;
            const auto it = failing.find(pack_key(k + Eigen::Vector3i(dx, dy, dz)));
            if (it == failing.end() || done[it->second]) continue;
            done[it->second] = 1;
            stack.push_back(it->second);
          }
    }
    DeviationRegion g;
    g.box_min = Eigen::Vector3f::Constant(INFINITY);
    g.box_max = Eigen::Vector3f::Constant(-INFINITY);
    Eigen::Vector3d cen = Eigen::Vector3d::Zero();
    double sum_abs = 0, sum_signed = 0;
    for (std::uint32_t i : members) {
      const auto& s = samples[i];
      const double w = s.area_m2;
      g.area_m2 += w;
      cen += w * s.point.cast<double>();
      sum_abs += w * std::abs(smoothed[i]);
      sum_signed += w * smoothed[i];
      g.max_deg = std::max(g.max_deg, static_cast<float>(std::abs(smoothed[i]) * kDeg));
      g.box_min = g.box_min.cwiseMin(s.point);
      g.box_max = g.box_max.cwiseMax(s.point);
    }
    g.voxels = static_cast<std::uint32_t>(members.size());
    if (g.area_m2 > 0) {
      g.centroid = (cen / g.area_m2).cast<float>();
      g.mean_deg = static_cast<float>(sum_abs / g.area_m2 * kDeg);
      g.mean_signed_deg = static_cast<float>(sum_signed / g.area_m2 * kDeg);
    }
    if (g.area_m2 < config.min_region_area_m2) {
      ++rep.small_regions;
      rep.small_regions_area_m2 += g.area_m2;
      continue;
    }
    found.push_back({g, members});
  }
  std::stable_sort(found.begin(), found.end(),
                   [](const Found& a, const Found& b) { return a.r.area_m2 > b.r.area_m2; });
  for (std::size_t g = 0; g < found.size(); ++g) {
    for (std::uint32_t i : found[g].members) rep.region[i] = static_cast<std::int32_t>(g);
    rep.failed_area_m2 += found[g].r.area_m2;
    rep.regions.push_back(found[g].r);
  }
  return rep;
}

std::vector<DeviationSample> deviation_samples(const geometry::TriangleMesh& mesh,
                                               const FusionMap& map, const NominalField& nominal,
                                               std::span<const float> face_fraction) {
  const std::size_t nf = mesh.num_faces();
  check_nominal(nominal, nf);
  std::vector<float> computed;
  if (face_fraction.empty()) {
    computed = compute_coverage(mesh, map).face_fraction;
    face_fraction = computed;
  }
  if (face_fraction.size() != nf)
    throw std::invalid_argument("deviation: face_fraction has " +
                                std::to_string(face_fraction.size()) + " entries but the mesh has " +
                                std::to_string(nf) + " faces");
  std::vector<std::uint32_t> per_face(nf, 0);
  std::vector<DeviationSample> out;
  out.reserve(map.num_voxels());
  map.for_each_voxel([&](const FusedVoxel& v) {
    DeviationSample s;
    s.key = v.key;
    s.point = v.point;
    s.normal = v.normal;
    s.triangle_id = v.triangle_id;
    if (v.fibre && v.triangle_id >= 0 && static_cast<std::size_t>(v.triangle_id) < nf) {
      const auto f = static_cast<std::size_t>(v.triangle_id);
      s.signed_rad = static_cast<float>(signed_axial_deviation_rad(
          v.direction, nominal.nearest(f, v.direction, v.normal), v.normal));
      ++per_face[f];
    }
    out.push_back(s);
  });
  // The fibre voxels of a face share its covered area (that of its "no fibre" voxels too: the
  // fibre around a gap stands for the gap).
  for (auto& s : out) {
    if (s.triangle_id < 0 || static_cast<std::size_t>(s.triangle_id) >= nf) continue;
    const auto f = static_cast<std::size_t>(s.triangle_id);
    if (per_face[f] == 0) continue;
    s.area_m2 = static_cast<float>(mesh.face_areas()[f] * face_fraction[f] / per_face[f]);
  }
  return out;
}

RegionalDeviationReport compute_regional_deviation(const geometry::TriangleMesh& mesh,
                                                   const FusionMap& map,
                                                   const NominalField& nominal,
                                                   const RegionalDeviationConfig& config,
                                                   std::span<const float> face_fraction) {
  const auto samples = deviation_samples(mesh, map, nominal, face_fraction);
  RegionalDeviationConfig c = config;
  c.period_deg = nominal.other.empty() ? 180 : 90;
  return regional_deviation(samples, c);
}

}  // namespace cfrp::mapping
