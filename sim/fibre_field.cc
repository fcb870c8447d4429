#include "sim/fibre_field.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>

// The model is documented in docs/fibre-field.md; the short version:
//
// Lattice. (s, t) = coordinates of the point's (x, y) along the warp direction d = (cos ψ, sin ψ)
// and across it (d⊥ = (−sin ψ, cos ψ)). The material lattice coordinates are displaced:
//   s' = s − v(s, t),   t' = t − u(s, t)
// where u (across the warp) and v (along the warp, i.e. across the weft) are the sums of the
// waviness random fields and the misalignment patch. Warp fibres are the lines t' = const, weft
// fibres the lines s' = const, so their in-plane directions are exactly
//   warp ∝ (1 − ∂u/∂t, ∂u/∂s),   weft ∝ (∂v/∂t, 1 − ∂v/∂s)        (in the (d, d⊥) basis)
// and tows, gaps and striations follow the fibres. Tow (i, j) = (⌊s'/w⌋, ⌊t'/w⌋).

namespace cfrp::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr int kWavinessModes = 24;

// splitmix64: deterministic hashing of (seed, tow index) for per-tow striation phases.
std::uint64_t mix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}
double unit_from_bits(std::uint64_t x) { return static_cast<double>(x >> 11) * 0x1.0p-53; }

// Portable draws (std::normal_distribution is implementation-defined): mt19937_64 + Box–Muller.
class Draws {
 public:
  explicit Draws(std::uint64_t seed) : engine_(seed) {}
  double uniform() { return unit_from_bits(engine_()); }
  double normal() {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }

 private:
  std::mt19937_64 engine_;
};

struct Displacement {
  double value = 0, d_ds = 0, d_dt = 0;
  Displacement& operator+=(const Displacement& o) {
    value += o.value;
    d_ds += o.d_ds;
    d_dt += o.d_dt;
    return *this;
  }
};

// Smooth random field w(s, t) = a·Σ_m cos(k_m·(s, t) + φ_m), k_m ~ N(0, I/ℓ²) (Gaussian
// covariance with correlation length ℓ), φ_m ~ U(0, 2π). `a` is chosen so that the spatial std
// of the slope ∂w/∂s (axis 0) or ∂w/∂t (axis 1) equals slope_std exactly for this draw:
// var = a²·Σ k_axis² / 2.
class RandomField {
 public:
  RandomField() = default;
  RandomField(Draws& draws, double correlation_m, double slope_std, int axis) {
    double sum_k2 = 0;
    for (int m = 0; m < kWavinessModes; ++m) {
      Mode mode;
      mode.ks = draws.normal() / correlation_m;
      mode.kt = draws.normal() / correlation_m;
      mode.phase = 2.0 * kPi * draws.uniform();
      sum_k2 += axis == 0 ? mode.ks * mode.ks : mode.kt * mode.kt;
      modes_.push_back(mode);
    }
    amplitude_ = sum_k2 > 0 ? slope_std / std::sqrt(0.5 * sum_k2) : 0.0;
  }
  Displacement eval(double s, double t) const {
    Displacement d;
    for (const Mode& m : modes_) {
      const double arg = m.ks * s + m.kt * t + m.phase;
      const double c = std::cos(arg), sn = std::sin(arg);
      d.value += c;
      d.d_ds -= sn * m.ks;
      d.d_dt -= sn * m.kt;
    }
    d.value *= amplitude_;
    d.d_ds *= amplitude_;
    d.d_dt *= amplitude_;
    return d;
  }

 private:
  struct Mode {
    double ks = 0, kt = 0, phase = 0;
  };
  std::vector<Mode> modes_;
  double amplitude_ = 0;
};

// Misalignment patch. Profile b(r) = (1 − r²/R²)² for r < R (b(0) = 1, b(R) = b'(R) = 0). The
// warp's across displacement is u(a, c) = T·∫_{−A}^{a} b dσ with T = tan δ, A² = R² − c² (a along
// the warp from the patch centre, c across), so ∂u/∂a = T·b: the warp turns by atan(T·b /
// (1 − ∂u/∂c)), exactly δ at the centre (∂u/∂c = 0 there) and 0 outside the disc. Downstream of
// the disc the tows stay shifted sideways by the integrated deviation (direction unchanged).
// The weft gets the same with the axes swapped and −T (a rotation by +δ turns d⊥ towards −d).
Displacement patch_displacement(double a, double c, double radius, double tan_delta) {
  Displacement d;
  const double r2 = radius * radius;
  const double big_a2 = r2 - c * c;
  if (big_a2 <= 0) return d;
  const double big_a = std::sqrt(big_a2);
  const double x = std::clamp(a, -big_a, big_a);
  auto p4 = [&](double s) {  // ∫ (A² − s²)² ds
    return big_a2 * big_a2 * s - 2.0 / 3.0 * big_a2 * s * s * s + std::pow(s, 5) / 5.0;
  };
  auto p2 = [&](double s) { return big_a2 * s - s * s * s / 3.0; };  // ∫ (A² − s²) ds
  const double inv_r4 = 1.0 / (r2 * r2);
  d.value = tan_delta * inv_r4 * (p4(x) - p4(-big_a));
  const double inside = std::abs(a) < big_a ? (big_a2 - a * a) : 0.0;
  d.d_ds = tan_delta * inv_r4 * inside * inside;
  d.d_dt = tan_delta * inv_r4 * (-4.0 * c) * (p2(x) - p2(-big_a));
  return d;
}

long long floor_div(double x, double w) { return static_cast<long long>(std::floor(x / w)); }
long long pos_mod(long long a, long long m) { return ((a % m) + m) % m; }

// Tangent-plane projection of the in-plane direction d (MODELS.md A): f_t = normalize(d − (d·n)n).
// Where the surface is (nearly) perpendicular to d (|d·n| → 1, a wall facing the fibres) the
// projection vanishes; the fallback is the limit reached when the wall tilts about the horizontal
// axis d × Z: f_t = normalize(n × (d × Z)) — the fibre runs down the wall in the vertical plane
// that contains d, as a drape over an edge does.
Vector3d drape(const Vector3d& d, const Vector3d& n) {
  Vector3d ft = d - d.dot(n) * n;
  const double norm = ft.norm();
  if (norm > 1e-6) return ft / norm;
  ft = n.cross(d.cross(Vector3d::UnitZ()));
  const double norm2 = ft.norm();
  if (norm2 > 1e-9) return ft / norm2;
  return n.unitOrthogonal();  // unreachable for horizontal d; keeps f unit and tangent
}

class ProceduralField final : public FibreField {
 public:
  explicit ProceduralField(const FibreFieldConfig& c)
      : type_(c.type),
        dir_(std::cos(c.angle_deg * kDeg), std::sin(c.angle_deg * kDeg)),
        tow_m_(c.tow_width_mm * 1e-3),
        crimp_rad_(c.type == FibreFieldType::kUnidirectional ? 0.0 : c.crimp_deg * kDeg),
        gap_half_m_(0.5 * c.gap_width_mm * 1e-3),
        contrast_(c.texture_contrast),
        seed_(c.seed),
        patch_radius_m_(c.patch.radius_mm * 1e-3),
        patch_tan_(std::tan(c.patch.delta_deg * kDeg)) {
    const Vector2d center(c.patch.center_x_mm * 1e-3, c.patch.center_y_mm * 1e-3);
    patch_s_ = center.dot(dir_);
    patch_t_ = center.dot(perp(dir_));
    if (c.waviness_std_deg > 0) {
      Draws draws(c.seed);
      const double slope = std::tan(c.waviness_std_deg * kDeg);
      const double corr = c.waviness_correlation_mm * 1e-3;
      warp_wave_ = RandomField(draws, corr, slope, 0);
      weft_wave_ = RandomField(draws, corr, slope, 1);
      waviness_ = true;
    }
  }

  FibreSample sample(const Vector3d& p_part, const Vector3d& n_part, int /*face*/) const override {
    Vector3d n = n_part;
    const double nn = n.norm();
    n = nn > 1e-12 && std::isfinite(nn) ? Vector3d(n / nn) : Vector3d::UnitZ();

    const Vector2d q(p_part.x(), p_part.y());
    const double s = q.dot(dir_), t = q.dot(perp(dir_));
    const bool woven = type_ != FibreFieldType::kUnidirectional;
    Displacement u, v;  // u: across the warp; v: along the warp (across the weft)
    if (waviness_) {
      u += warp_wave_.eval(s, t);
      if (woven) v += weft_wave_.eval(s, t);
    }
    if (patch_radius_m_ > 0) {
      const double a = s - patch_s_, c = t - patch_t_;
      u += patch_displacement(a, c, patch_radius_m_, patch_tan_);
      if (woven) {
        const Displacement w = patch_displacement(c, a, patch_radius_m_, -patch_tan_);
        v += Displacement{w.value, w.d_dt, w.d_ds};  // swap the derivative axes back
      }
    }
    const double sp = s - v.value, tp = t - u.value;
    const Vector2d warp(1.0 - u.d_dt, u.d_ds), weft(v.d_dt, 1.0 - v.d_ds);

    Vector2d dir_st = warp;
    double across = tp;
    int family = 0;
    double tilt = 0;
    if (woven) {
      const long long period = type_ == FibreFieldType::kPlainWeave ? 2 : 4;
      const long long i = floor_div(sp, tow_m_), j = floor_div(tp, tow_m_);
      const long long k = pos_mod(i + j, period);
      const double float_len = tow_m_ * static_cast<double>(period / 2);
      double pos;  // along the visible tow from its float's start, metres
      if (k < period / 2) {
        pos = (static_cast<double>(k) + sp / tow_m_ - static_cast<double>(i)) * tow_m_;
      } else {
        dir_st = weft;
        across = sp;
        family = 1;
        pos = (static_cast<double>(k - period / 2) + tp / tow_m_ - static_cast<double>(j)) * tow_m_;
      }
      // Crimp: the tow rises towards its float's centre and dives at its ends; with s measured
      // from the float centre along +f_t, θ(s) = −θ_c·sin(π s / ℓ_float).
      tilt = -crimp_rad_ * std::sin(kPi * (pos - 0.5 * float_len) / float_len);
    }
    const Vector2d dxy = (dir_st.x() * dir_ + dir_st.y() * perp(dir_)).normalized();

    FibreSample out;
    const Vector3d ft = drape(Vector3d(dxy.x(), dxy.y(), 0.0), n);
    out.direction = (std::cos(tilt) * ft + std::sin(tilt) * n).normalized();

    // Gaps: centred on the tow boundaries of the visible family, total width gap_width.
    const double to_boundary = std::abs(across - tow_m_ * std::round(across / tow_m_));
    out.coverage = to_boundary < gap_half_m_ ? 0.0 : 1.0;

    // Texture A = 1 + c·(0.6·striations − 0.4·edge darkening) ∈ [1 − c, 1 + 0.6c].
    if (contrast_ > 0) {
      const long long tow = floor_div(across, tow_m_);
      const double in_tow = across - static_cast<double>(tow) * tow_m_;
      const std::uint64_t h = mix64(
          seed_ ^ mix64(static_cast<std::uint64_t>(tow) * 2 + static_cast<std::uint64_t>(family)));
      const double ph1 = 2.0 * kPi * unit_from_bits(h), ph2 = 2.0 * kPi * unit_from_bits(mix64(h));
      const double stri = (std::sin(2.0 * kPi * in_tow / 0.35e-3 + ph1) +
                           0.5 * std::sin(2.0 * kPi * in_tow / 0.13e-3 + ph2)) /
                          1.5;
      const double edge_dist = std::max(0.0, std::min(in_tow, tow_m_ - in_tow) - gap_half_m_);
      const double e = edge_dist / (0.12 * tow_m_);
      out.texture = 1.0 + contrast_ * (0.6 * stri - 0.4 * std::exp(-e * e));
    }
    return out;
  }

 private:
  static Vector2d perp(const Vector2d& d) { return {-d.y(), d.x()}; }

  FibreFieldType type_;
  Vector2d dir_;
  double tow_m_, crimp_rad_, gap_half_m_, contrast_;
  std::uint64_t seed_;
  double patch_radius_m_, patch_tan_, patch_s_ = 0, patch_t_ = 0;
  bool waviness_ = false;
  RandomField warp_wave_, weft_wave_;
};

// ------------------------------------------------------------------------------------------
// Per-face field from a PLY file.

class PerFaceField final : public FibreField {
 public:
  PerFaceField(std::vector<Eigen::Vector3f> directions, std::vector<float> coverage)
      : directions_(std::move(directions)), coverage_(std::move(coverage)) {}
  FibreSample sample(const Vector3d&, const Vector3d&, int face) const override {
    FibreSample s;
    if (face < 0 || static_cast<std::size_t>(face) >= directions_.size()) {
      s.coverage = 0.0;  // unknown face: resin, never a crash on the render path
      return s;
    }
    s.direction = directions_[static_cast<std::size_t>(face)].cast<double>();
    s.coverage = coverage_[static_cast<std::size_t>(face)];
    return s;
  }

 private:
  std::vector<Eigen::Vector3f> directions_;  // unit
  std::vector<float> coverage_;
};

struct PlyType {
  int size = 0;
  char kind = 0;  // 'i' signed, 'u' unsigned, 'f' floating
};

bool parse_ply_type(const std::string& name, PlyType& type) {
  static const std::pair<const char*, PlyType> kTypes[] = {
      {"char", {1, 'i'}},  {"int8", {1, 'i'}},    {"uchar", {1, 'u'}},  {"uint8", {1, 'u'}},
      {"short", {2, 'i'}}, {"int16", {2, 'i'}},   {"ushort", {2, 'u'}}, {"uint16", {2, 'u'}},
      {"int", {4, 'i'}},   {"int32", {4, 'i'}},   {"uint", {4, 'u'}},   {"uint32", {4, 'u'}},
      {"float", {4, 'f'}}, {"float32", {4, 'f'}}, {"double", {8, 'f'}}, {"float64", {8, 'f'}},
  };
  for (const auto& [n, t] : kTypes) {
    if (name == n) {
      type = t;
      return true;
    }
  }
  return false;
}

struct PlyProperty {
  std::string name;
  PlyType type;
  bool is_list = false;
  PlyType count_type;
};

struct PlyElement {
  std::string name;
  std::size_t count = 0;
  std::vector<PlyProperty> properties;
};

enum class PlyFormat { kAscii, kBinaryLittle, kBinaryBig };

class PlyReader {
 public:
  explicit PlyReader(const std::filesystem::path& path) : path_(path) {
    in_.open(path, std::ios::binary);
    if (!in_) fail("cannot open the file (missing or unreadable)");
    read_header();
  }

  [[noreturn]] void fail(const std::string& what) const {
    throw std::runtime_error("fibre field file '" + path_.string() + "': " + what);
  }

  const std::vector<PlyElement>& elements() const { return elements_; }

  double read(const PlyType& type) {
    if (format_ == PlyFormat::kAscii) {
      std::string token;
      if (!(in_ >> token)) fail("truncated data (unexpected end of file)");
      const char* begin = token.c_str();
      char* end = nullptr;
      const double value = std::strtod(begin, &end);
      if (end == begin || *end != '\0') fail("data value '" + token + "' is not a number");
      return value;
    }
    unsigned char bytes[8];
    if (!in_.read(reinterpret_cast<char*>(bytes), type.size)) {
      fail("truncated data (unexpected end of file)");
    }
    const bool file_little = format_ == PlyFormat::kBinaryLittle;
    if (file_little != (std::endian::native == std::endian::little)) {
      std::reverse(bytes, bytes + type.size);
    }
    switch (type.kind) {
      case 'f':
        if (type.size == 4) {
          float f;
          std::memcpy(&f, bytes, 4);
          return f;
        } else {
          double d;
          std::memcpy(&d, bytes, 8);
          return d;
        }
      case 'i': {
        std::int64_t v = 0;
        if (type.size == 1) {
          std::int8_t x;
          std::memcpy(&x, bytes, 1);
          v = x;
        }
        if (type.size == 2) {
          std::int16_t x;
          std::memcpy(&x, bytes, 2);
          v = x;
        }
        if (type.size == 4) {
          std::int32_t x;
          std::memcpy(&x, bytes, 4);
          v = x;
        }
        return static_cast<double>(v);
      }
      default: {
        std::uint64_t v = 0;
        if (type.size == 1) {
          std::uint8_t x;
          std::memcpy(&x, bytes, 1);
          v = x;
        }
        if (type.size == 2) {
          std::uint16_t x;
          std::memcpy(&x, bytes, 2);
          v = x;
        }
        if (type.size == 4) {
          std::uint32_t x;
          std::memcpy(&x, bytes, 4);
          v = x;
        }
        return static_cast<double>(v);
      }
    }
  }

  // Reads one item's list count, validating it.
  std::size_t read_count(const PlyProperty& p) {
    const double c = read(p.count_type);
    if (!(c >= 0) || c > 1e6 || c != std::floor(c)) {
      fail("invalid list length " + std::to_string(c) + " in property '" + p.name + "'");
    }
    return static_cast<std::size_t>(c);
  }

 private:
  void read_header() {
    std::string line;
    auto next_line = [&]() {
      if (!std::getline(in_, line)) fail("truncated header (no end_header)");
      if (!line.empty() && line.back() == '\r') line.pop_back();
    };
    next_line();
    if (line != "ply") fail("not a PLY file (first line is not 'ply')");
    bool have_format = false;
    for (;;) {
      next_line();
      std::istringstream ls(line);
      std::string key;
      ls >> key;
      if (key.empty() || key == "comment" || key == "obj_info") continue;
      if (key == "end_header") break;
      if (key == "format") {
        std::string fmt, version;
        ls >> fmt >> version;
        if (fmt == "ascii") {
          format_ = PlyFormat::kAscii;
        } else if (fmt == "binary_little_endian") {
          format_ = PlyFormat::kBinaryLittle;
        } else if (fmt == "binary_big_endian") {
          format_ = PlyFormat::kBinaryBig;
        } else {
          fail("unknown PLY format '" + fmt +
               "' (valid: ascii, binary_little_endian, binary_big_endian)");
        }
        have_format = true;
      } else if (key == "element") {
        PlyElement e;
        long long count = -1;
        ls >> e.name >> count;
        if (e.name.empty() || count < 0) fail("malformed header line '" + line + "'");
        e.count = static_cast<std::size_t>(count);
        elements_.push_back(e);
      } else if (key == "property") {
        if (elements_.empty()) fail("property before any element: '" + line + "'");
        PlyProperty p;
        std::string type;
        ls >> type;
        if (type == "list") {
          std::string ct, it;
          ls >> ct >> it >> p.name;
          p.is_list = true;
          if (!parse_ply_type(ct, p.count_type) || !parse_ply_type(it, p.type)) {
            fail("unknown property type in '" + line + "'");
          }
        } else {
          ls >> p.name;
          if (!parse_ply_type(type, p.type)) fail("unknown property type in '" + line + "'");
        }
        if (p.name.empty()) fail("malformed header line '" + line + "'");
        elements_.back().properties.push_back(p);
      } else {
        fail("unknown header line '" + line + "'");
      }
    }
    if (!have_format) fail("header has no format line");
  }

  std::filesystem::path path_;
  std::ifstream in_;
  PlyFormat format_ = PlyFormat::kAscii;
  std::vector<PlyElement> elements_;
};

template <typename T>
void put(std::ofstream& out, T value) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if constexpr (std::endian::native != std::endian::little) std::reverse(bytes, bytes + sizeof(T));
  out.write(reinterpret_cast<const char*>(bytes), sizeof(T));
}

std::string format_vec(const Eigen::Vector3d& v) {
  std::ostringstream os;
  os << '(' << v.x() << ", " << v.y() << ", " << v.z() << ')';
  return os.str();
}

}  // namespace

std::vector<std::string> FibreFieldConfig::validate() const {
  std::vector<std::string> errors;
  auto check = [&](bool ok, const std::string& name, double value, const std::string& rule) {
    if (!ok) {
      std::ostringstream os;
      os << name << " = " << value << ": " << rule;
      errors.push_back(os.str());
    }
  };
  switch (type) {
    case FibreFieldType::kUnidirectional:
    case FibreFieldType::kPlainWeave:
    case FibreFieldType::kTwill:
      break;
    default:
      errors.push_back("type: unknown FibreFieldType value");
  }
  check(std::isfinite(angle_deg), "angle_deg", angle_deg, "must be finite");
  check(std::isfinite(tow_width_mm) && tow_width_mm > 0, "tow_width_mm", tow_width_mm,
        "must be > 0 (typical 2–5)");
  check(std::isfinite(crimp_deg) && std::abs(crimp_deg) < 30, "crimp_deg", crimp_deg,
        "must be in (−30, 30) (typical 2–8)");
  check(std::isfinite(waviness_std_deg) && waviness_std_deg >= 0 && waviness_std_deg < 20,
        "waviness_std_deg", waviness_std_deg, "must be in [0, 20) (typical 1–3)");
  check(std::isfinite(waviness_correlation_mm) &&
            (waviness_correlation_mm > 0 || waviness_std_deg == 0),
        "waviness_correlation_mm", waviness_correlation_mm, "must be > 0 when waviness is on");
  check(std::isfinite(gap_width_mm) && gap_width_mm >= 0 &&
            !(std::isfinite(tow_width_mm) && tow_width_mm > 0 && gap_width_mm >= tow_width_mm),
        "gap_width_mm", gap_width_mm, "must be in [0, tow_width_mm)");
  check(std::isfinite(texture_contrast) && texture_contrast >= 0 && texture_contrast < 1,
        "texture_contrast", texture_contrast, "must be in [0, 1)");
  check(std::isfinite(patch.center_x_mm), "patch.center_x_mm", patch.center_x_mm, "must be finite");
  check(std::isfinite(patch.center_y_mm), "patch.center_y_mm", patch.center_y_mm, "must be finite");
  check(std::isfinite(patch.radius_mm) && patch.radius_mm >= 0, "patch.radius_mm", patch.radius_mm,
        "must be >= 0 (0 disables the patch)");
  check(std::isfinite(patch.delta_deg) && std::abs(patch.delta_deg) < 45, "patch.delta_deg",
        patch.delta_deg, "must be in (−45, 45)");
  return errors;
}

std::unique_ptr<FibreField> make_fibre_field(const FibreFieldConfig& config) {
  const std::vector<std::string> errors = config.validate();
  if (!errors.empty()) {
    std::string msg = "invalid fibre field config:";
    for (const std::string& e : errors) msg += "\n  " + e;
    throw std::invalid_argument(msg);
  }
  return std::make_unique<ProceduralField>(config);
}

FibreFieldConfig fibre_field_preset(const std::string& name) {
  static const std::string kValid =
      "valid presets: ud0, ud45, ud90, ud<angle deg> (e.g. ud30, ud-22.5), weave (0/90 plain), "
      "twill (±45 2/2); append +patch for a 5° misalignment patch (radius 30 mm) at the origin";
  std::string base = name;
  bool patch = false;
  constexpr std::string_view kPatch = "+patch";
  if (base.size() > kPatch.size() && base.ends_with(kPatch)) {
    base.resize(base.size() - kPatch.size());
    patch = true;
  }
  FibreFieldConfig c;
  if (base == "weave") {
    c.type = FibreFieldType::kPlainWeave;
    c.angle_deg = 0;
  } else if (base == "twill") {
    c.type = FibreFieldType::kTwill;
    c.angle_deg = 45;
  } else if (base.size() > 2 && base.starts_with("ud")) {
    c.type = FibreFieldType::kUnidirectional;
    c.crimp_deg = 0;
    double angle = 0;
    const char* first = base.data() + 2;
    const char* last = base.data() + base.size();
    const auto [ptr, ec] = std::from_chars(first, last, angle);
    if (ec != std::errc() || ptr != last || !std::isfinite(angle)) {
      throw std::invalid_argument("unknown fibre field preset '" + name + "'; " + kValid);
    }
    c.angle_deg = angle;
  } else {
    throw std::invalid_argument("unknown fibre field preset '" + name + "'; " + kValid);
  }
  if (patch) {
    c.patch.radius_mm = 30;
    c.patch.delta_deg = 5;
  }
  return c;
}

std::unique_ptr<FibreField> load_fibre_field(const std::filesystem::path& path,
                                             const geometry::TriangleMesh& mesh) {
  PlyReader reader(path);
  const auto& elements = reader.elements();
  const auto face_it = std::find_if(elements.begin(), elements.end(),
                                    [](const PlyElement& e) { return e.name == "face"; });
  if (face_it == elements.end()) {
    reader.fail("no 'face' element (needs face properties fx fy fz, optional coverage)");
  }
  const PlyElement& face = *face_it;
  int ix = -1, iy = -1, iz = -1, ic = -1, iv = -1;
  for (std::size_t k = 0; k < face.properties.size(); ++k) {
    const PlyProperty& p = face.properties[k];
    const int idx = static_cast<int>(k);
    if (p.is_list) {
      if (p.name == "vertex_indices" || p.name == "vertex_index") iv = idx;
      continue;
    }
    if (p.name == "fx") ix = idx;
    if (p.name == "fy") iy = idx;
    if (p.name == "fz") iz = idx;
    if (p.name == "coverage") ic = idx;
  }
  if (ix < 0 || iy < 0 || iz < 0) {
    reader.fail("face element lacks property fx, fy or fz (needs fx fy fz, optional coverage)");
  }
  if (face.count != mesh.num_faces()) {
    reader.fail("has " + std::to_string(face.count) + " faces but the mesh has " +
                std::to_string(mesh.num_faces()) + " (face order and count must match the mesh)");
  }
  // Skip the elements stored before the faces.
  for (auto it = elements.begin(); it != face_it; ++it) {
    for (std::size_t item = 0; item < it->count; ++item) {
      for (const PlyProperty& p : it->properties) {
        const std::size_t n = p.is_list ? reader.read_count(p) : 1;
        for (std::size_t m = 0; m < n; ++m) reader.read(p.type);
      }
    }
  }
  std::vector<Eigen::Vector3f> dirs(face.count);
  std::vector<float> coverage(face.count, 1.0f);
  std::vector<double> values(face.properties.size(), 0.0);
  for (std::size_t f = 0; f < face.count; ++f) {
    for (std::size_t k = 0; k < face.properties.size(); ++k) {
      const PlyProperty& p = face.properties[k];
      if (p.is_list) {
        const std::size_t n = reader.read_count(p);
        if (static_cast<int>(k) == iv && n != 3) {
          reader.fail("face " + std::to_string(f) + " has " + std::to_string(n) +
                      " vertices (triangles only, matching the mesh)");
        }
        for (std::size_t m = 0; m < n; ++m) reader.read(p.type);
      } else {
        values[k] = reader.read(p.type);
      }
    }
    const Eigen::Vector3d d(values[ix], values[iy], values[iz]);
    if (!d.allFinite()) {
      reader.fail("face " + std::to_string(f) + ": direction " + format_vec(d) + " is not finite");
    }
    const double norm = d.norm();
    if (!(norm > 1e-6)) {
      reader.fail("face " + std::to_string(f) + ": direction " + format_vec(d) +
                  " is zero (needs a non-zero fibre axis)");
    }
    dirs[f] = (d / norm).cast<float>();
    if (ic >= 0) {
      const double c = values[ic];
      if (!(c >= 0 && c <= 1)) {
        reader.fail("face " + std::to_string(f) + ": coverage " + std::to_string(c) +
                    " is outside [0, 1]");
      }
      coverage[f] = static_cast<float>(c);
    }
  }
  return std::make_unique<PerFaceField>(std::move(dirs), std::move(coverage));
}

void write_fibre_field(const std::filesystem::path& path, const geometry::TriangleMesh& mesh,
                       const FibreField& field) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) {
    throw std::runtime_error("fibre field file '" + path.string() + "': cannot open for writing");
  }
  out << "ply\nformat binary_little_endian 1.0\n"
      << "comment cfrp-inspect fibre field (docs/fibre-field.md); vertices in metres, part frame\n"
      << "element vertex " << mesh.num_vertices() << "\n"
      << "property float x\nproperty float y\nproperty float z\n"
      << "element face " << mesh.num_faces() << "\n"
      << "property list uchar int vertex_indices\n"
      << "property float fx\nproperty float fy\nproperty float fz\nproperty float coverage\n"
      << "end_header\n";
  for (const Eigen::Vector3f& v : mesh.vertices()) {
    for (int k = 0; k < 3; ++k) put<float>(out, v[k]);
  }
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const Eigen::Vector3i& idx = mesh.faces()[f];
    const int fi = static_cast<int>(f);
    const Vector3d centroid =
        (mesh.vertex(fi, 0).cast<double>() + mesh.vertex(fi, 1).cast<double>() +
         mesh.vertex(fi, 2).cast<double>()) /
        3.0;
    Vector3d n = mesh.face_normals()[f].cast<double>();
    if (n.squaredNorm() < 0.5) n = Vector3d::UnitZ();
    const FibreSample s = field.sample(centroid, n, fi);
    put<std::uint8_t>(out, 3);
    for (int k = 0; k < 3; ++k) put<std::int32_t>(out, idx[k]);
    for (int k = 0; k < 3; ++k) put<float>(out, static_cast<float>(s.direction[k]));
    put<float>(out, static_cast<float>(s.coverage));
  }
  out.flush();
  if (!out) throw std::runtime_error("fibre field file '" + path.string() + "': write failed");
}

}  // namespace cfrp::sim
