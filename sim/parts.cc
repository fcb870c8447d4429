#include "sim/parts.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cassert>
#include <cmath>
#include <functional>
#include <initializer_list>

// Every part is a height-field solid: a top surface z = h(x, y) sampled on a structured grid of
// (nx + 1) × (ny + 1) nodes whose boundary nodes lie on the footprint rectangle, two triangles
// per cell (diagonal chosen to follow the surface), four side walls fanned from the two bottom
// corners of each side, and a bottom of two triangles. Face count = 2·nx·ny + 2(nx + 1) +
// 2(ny + 1) + 2. Top heights are scaled so that max z equals the stated height exactly.

namespace cfrp::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

// Quintic smootherstep: 0 for x ≤ 0, 1 for x ≥ 1, C² in between, max slope 15/8 at x = 1/2.
double smootherstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * x * (x * (x * 6.0 - 15.0) + 10.0);
}

// 1 for |d| ≤ half, 0 for |d| ≥ half + flank, smootherstep flank in between: the flank's foot is
// a concave fillet and its shoulder a convex round.
double plateau(double d, double half, double flank) {
  return 1.0 - smootherstep((std::abs(d) - half) / flank);
}

struct Bump {
  double center, sigma, amplitude;
};

// Node density 1 + Σ a·exp(−((x − c)/σ)²): refines the grid where the surface bends.
double bump_density(double x, const std::vector<Bump>& bumps) {
  double d = 1.0;
  for (const Bump& b : bumps) {
    const double z = (x - b.center) / b.sigma;
    d += b.amplitude * std::exp(-z * z);
  }
  return d;
}

// Inverse of the normalised cumulative of a positive density on [lo, hi]: maps [0, 1] → [lo, hi]
// so that equally spaced arguments give nodes spaced ∝ 1/density.
class InverseCdf {
 public:
  InverseCdf(double lo, double hi, const std::function<double(double)>& density)
      : lo_(lo), dx_((hi - lo) / kSamples), cum_(kSamples + 1, 0.0) {
    for (int k = 0; k < kSamples; ++k) {
      cum_[k + 1] = cum_[k] + density(lo + (k + 0.5) * dx_) * dx_;
    }
    for (double& c : cum_) c /= cum_.back();
  }
  double operator()(double q) const {
    if (q <= 0) return lo_;
    if (q >= 1) return lo_ + kSamples * dx_;
    const auto it = std::lower_bound(cum_.begin(), cum_.end(), q);
    const int k = static_cast<int>(it - cum_.begin()) - 1;
    const double frac = (q - cum_[k]) / (cum_[k + 1] - cum_[k]);
    return lo_ + (k + frac) * dx_;
  }
  double cdf(double x) const {
    const double pos = std::clamp((x - lo_) / dx_, 0.0, static_cast<double>(kSamples));
    const int k = std::min(static_cast<int>(pos), kSamples - 1);
    return cum_[k] + (pos - k) * (cum_[k + 1] - cum_[k]);
  }

 private:
  static constexpr int kSamples = 20000;
  double lo_, dx_;
  std::vector<double> cum_;
};

std::vector<double> graded_nodes(double half, int n, const std::vector<Bump>& bumps) {
  const InverseCdf inv(-half, half, [&](double x) { return bump_density(x, bumps); });
  std::vector<double> nodes(n + 1);
  for (int i = 0; i <= n; ++i) nodes[i] = inv(static_cast<double>(i) / n);
  nodes[0] = -half;
  nodes[n] = half;
  return nodes;
}

// Bumps at both flanks (centre ± offset) of a feature, repeated for each centre.
void add_flank_bumps(std::vector<Bump>& bumps, std::initializer_list<double> centers, double offset,
                     double sigma, double amplitude) {
  for (double c : centers) {
    bumps.push_back({c - offset, sigma, amplitude});
    bumps.push_back({c + offset, sigma, amplitude});
  }
}

struct HeightField {
  int nx = 0, ny = 0;
  std::vector<Vector2d> xy;  // node (i, j) at j·(nx + 1) + i; orientation-preserving in (i, j)
  std::function<double(double, double)> height;
};

HeightField tensor_grid(const std::vector<double>& xs, const std::vector<double>& ys,
                        std::function<double(double, double)> height) {
  HeightField hf;
  hf.nx = static_cast<int>(xs.size()) - 1;
  hf.ny = static_cast<int>(ys.size()) - 1;
  hf.height = std::move(height);
  hf.xy.reserve(xs.size() * ys.size());
  for (double y : ys) {
    for (double x : xs) hf.xy.emplace_back(x, y);
  }
  return hf;
}

double cross2(const Vector2d& a, const Vector2d& b, const Vector2d& c) {
  const Vector2d u = b - a, w = c - a;
  return u.x() * w.y() - u.y() * w.x();
}

// Smallest interior angle of a planar triangle (rad).
double min_angle(const Vector2d& a, const Vector2d& b, const Vector2d& c) {
  auto angle = [](const Vector2d& p, const Vector2d& q, const Vector2d& r) {
    const Vector2d u = (q - p).normalized(), w = (r - p).normalized();
    return std::acos(std::clamp(u.dot(w), -1.0, 1.0));
  };
  return std::min({angle(a, b, c), angle(b, c, a), angle(c, a, b)});
}

class SolidBuilder {
 public:
  int add_vertex(const Vector3d& p) {
    vertices_.push_back(p.cast<float>());
    return static_cast<int>(vertices_.size()) - 1;
  }
  // Adds the triangle wound so that its normal has a positive component along `outward`.
  void add_face(int a, int b, int c, const Vector3d& outward) {
    const Vector3d pa = vertices_[a].cast<double>();
    const Vector3d nrm = (vertices_[b].cast<double>() - pa).cross(vertices_[c].cast<double>() - pa);
    if (nrm.dot(outward) < 0) std::swap(b, c);
    faces_.emplace_back(a, b, c);
  }
  const Eigen::Vector3f& vertex(int i) const { return vertices_[i]; }
  geometry::TriangleMesh build() { return {std::move(vertices_), std::move(faces_)}; }

 private:
  std::vector<Eigen::Vector3f> vertices_;
  std::vector<Eigen::Vector3i> faces_;
};

geometry::TriangleMesh build_solid(const HeightField& hf, double size_x, double size_y,
                                   double size_z) {
  const int nx = hf.nx, ny = hf.ny, row = nx + 1;
  const double hx = 0.5 * size_x, hy = 0.5 * size_y;
  std::vector<Vector2d> xy = hf.xy;
  std::vector<double> z(xy.size());
  // Boundary nodes exactly on the footprint rectangle.
  for (int j = 0; j <= ny; ++j) {
    xy[j * row].x() = -hx;
    xy[j * row + nx].x() = hx;
  }
  for (int i = 0; i <= nx; ++i) {
    xy[i].y() = -hy;
    xy[ny * row + i].y() = hy;
  }
  double zmax = 0;
  for (std::size_t k = 0; k < xy.size(); ++k) {
    z[k] = hf.height(xy[k].x(), xy[k].y());
    zmax = std::max(zmax, z[k]);
  }
  assert(zmax > 0);
  const double scale = size_z / zmax;

  SolidBuilder b;
  for (std::size_t k = 0; k < xy.size(); ++k) b.add_vertex({xy[k].x(), xy[k].y(), z[k] * scale});

  // Top: per cell, the diagonal whose midpoint lies closer to the true surface (both triangles
  // must be counter-clockwise in XY), unless it makes a sliver (min angle < half the other
  // choice's); ties (flat or planar cells) go to the shorter diagonal.
  const Vector3d up = Vector3d::UnitZ();
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      const int v00 = j * row + i, v10 = v00 + 1, v01 = v00 + row, v11 = v01 + 1;
      const bool a_ok =
          cross2(xy[v00], xy[v10], xy[v11]) > 0 && cross2(xy[v00], xy[v11], xy[v01]) > 0;
      const bool b_ok =
          cross2(xy[v00], xy[v10], xy[v01]) > 0 && cross2(xy[v10], xy[v11], xy[v01]) > 0;
      assert(a_ok || b_ok);
      bool use_a = a_ok;
      if (a_ok && b_ok) {
        const Vector2d ma = 0.5 * (xy[v00] + xy[v11]), mb = 0.5 * (xy[v10] + xy[v01]);
        const double ea = std::abs(hf.height(ma.x(), ma.y()) - 0.5 * (z[v00] + z[v11]));
        const double eb = std::abs(hf.height(mb.x(), mb.y()) - 0.5 * (z[v10] + z[v01]));
        const double qa =
            std::min(min_angle(xy[v00], xy[v10], xy[v11]), min_angle(xy[v00], xy[v11], xy[v01]));
        const double qb =
            std::min(min_angle(xy[v00], xy[v10], xy[v01]), min_angle(xy[v10], xy[v11], xy[v01]));
        if (qa < 0.5 * qb || qb < 0.5 * qa) {  // avoid slivers (e.g. corners of circular rings)
          use_a = qa > qb;
        } else if (std::abs(ea - eb) > 1e-7) {
          use_a = ea < eb;
        } else {
          const double la = (b.vertex(v11) - b.vertex(v00)).squaredNorm();
          const double lb = (b.vertex(v01) - b.vertex(v10)).squaredNorm();
          use_a = la <= lb * (1 + 1e-9);
        }
      }
      if (use_a) {
        b.add_face(v00, v10, v11, up);
        b.add_face(v00, v11, v01, up);
      } else {
        b.add_face(v00, v10, v01, up);
        b.add_face(v10, v11, v01, up);
      }
    }
  }

  // Bottom corners and bottom (two triangles).
  const int c00 = b.add_vertex({-hx, -hy, 0}), c10 = b.add_vertex({hx, -hy, 0});
  const int c11 = b.add_vertex({hx, hy, 0}), c01 = b.add_vertex({-hx, hy, 0});
  b.add_face(c00, c11, c10, -up);
  b.add_face(c00, c01, c11, -up);

  // Side walls: the top boundary polyline T_0..T_m is fanned from the bottom corner under T_0
  // (first half) and under T_m (second half), closed by (B_0, B_m, T_k): m + 1 triangles.
  auto wall = [&](const std::vector<int>& top, int b_first, int b_last, const Vector3d& outward) {
    const int m = static_cast<int>(top.size()) - 1, k = m / 2;
    for (int i = 0; i < m; ++i) b.add_face(i < k ? b_first : b_last, top[i], top[i + 1], outward);
    b.add_face(b_first, b_last, top[k], outward);
  };
  std::vector<int> side;
  for (int i = 0; i <= nx; ++i) side.push_back(i);
  wall(side, c00, c10, -Vector3d::UnitY());
  side.clear();
  for (int i = 0; i <= nx; ++i) side.push_back(ny * row + i);
  wall(side, c01, c11, Vector3d::UnitY());
  side.clear();
  for (int j = 0; j <= ny; ++j) side.push_back(j * row);
  wall(side, c00, c01, -Vector3d::UnitX());
  side.clear();
  for (int j = 0; j <= ny; ++j) side.push_back(j * row + nx);
  wall(side, c10, c11, Vector3d::UnitX());
  return b.build();
}

// ---------------------------------------------------------------------------------------------
// Three Hills: 400 × 400 mm plate 5 mm thick with three rectangular hills (plateau + smooth
// smootherstep flanks, max slope 38–48°), the tallest reaching 20 mm.

struct Hill {
  double cx, cy, half_x, half_y, height, flank;
};

constexpr Hill kHills[] = {
    {-0.105, 0.000, 0.040, 0.120, 0.0150, 0.025},
    {0.075, 0.085, 0.055, 0.045, 0.0100, 0.020},
    {0.075, -0.095, 0.055, 0.050, 0.0125, 0.030},
};

}  // namespace

geometry::TriangleMesh make_three_hills() {
  constexpr double kSize = 0.4, kHeight = 0.02, kPlate = 0.005;
  std::vector<Bump> bx, by;
  for (const Hill& h : kHills) {
    add_flank_bumps(bx, {h.cx}, h.half_x + 0.5 * h.flank, 0.5 * h.flank, 2.0);
    add_flank_bumps(by, {h.cy}, h.half_y + 0.5 * h.flank, 0.5 * h.flank, 2.0);
  }
  auto height = [](double x, double y) {
    double z = kPlate;
    for (const Hill& h : kHills) {
      z += h.height * plateau(x - h.cx, h.half_x, h.flank) * plateau(y - h.cy, h.half_y, h.flank);
    }
    return z;
  };
  return build_solid(
      tensor_grid(graded_nodes(kSize / 2, 54, bx), graded_nodes(kSize / 2, 53, by), height), kSize,
      kSize, kHeight);
}

// Spherical Bump: 700 × 700 mm plate 10 mm thick, a sphere of radius 110 mm centred on the plate
// top (apex at 120 mm), blended into the plate by a 25 mm torus fillet. The grid is a square
// grid mapped so that its concentric square rings become circles near the bump (graded by the
// profile's arc length) and relax to squares at the plate's edge.
geometry::TriangleMesh make_spherical_bump() {
  constexpr double kSize = 0.7, kHeight = 0.12, kPlate = 0.01;
  constexpr double kRadius = 0.11, kFillet = 0.025;
  constexpr int kN = 55;
  const double half = kSize / 2;
  // Fillet circle (profile plane): centre (r_c, plate + fillet), tangent to the plate and to the
  // sphere; the sphere/fillet tangent point is at r_t.
  const double r_c = std::sqrt((kRadius + kFillet) * (kRadius + kFillet) - kFillet * kFillet);
  const double r_t = kRadius * r_c / (kRadius + kFillet);
  auto profile = [=](double r) {
    if (r <= r_t) return kPlate + std::sqrt(std::max(0.0, kRadius * kRadius - r * r));
    if (r < r_c) {
      const double d = r_c - r;
      return kPlate + kFillet - std::sqrt(std::max(0.0, kFillet * kFillet - d * d));
    }
    return kPlate;
  };
  auto slope = [=](double r) {
    if (r <= r_t) return r / std::sqrt(std::max(1e-12, kRadius * kRadius - r * r));
    if (r < r_c) {
      const double d = r_c - r;
      return d / std::sqrt(std::max(1e-12, kFillet * kFillet - d * d));
    }
    return 0.0;
  };
  auto density = [=](double r) {
    if (r <= r_c) return std::sqrt(1.0 + std::min(100.0, slope(r) * slope(r)));
    const double z = (r - r_c) / 0.03;
    return 0.5 + 0.5 * std::exp(-z * z);
  };
  const InverseCdf radius_of(0.0, half, density);
  const double rho_blend = radius_of.cdf(r_c + 0.03);

  HeightField hf;
  hf.nx = hf.ny = kN;
  hf.height = [=](double x, double y) { return profile(std::hypot(x, y)); };
  for (int j = 0; j <= kN; ++j) {
    for (int i = 0; i <= kN; ++i) {
      const double u = -1.0 + 2.0 * i / kN, v = -1.0 + 2.0 * j / kN;
      const double rho = std::max(std::abs(u), std::abs(v));
      const double len = std::hypot(u, v);
      if (len < 1e-12) {
        hf.xy.emplace_back(0.0, 0.0);
        continue;
      }
      const double w = smootherstep((rho - rho_blend) / (1.0 - rho_blend));
      const double r = (1.0 - w) * radius_of(rho) + w * half * len;
      hf.xy.emplace_back(u / len * r, v / len * r);
    }
  }
  return build_solid(hf, kSize, kSize, kHeight);
}

// Complex Part: 900 × 900 mm, automotive-like inner panel. A 50 mm flange at 20 mm rises through
// a filleted wall (≈ 70–78°) into a saddle-shaped pocket floor z = 0.10 + 0.23 (x² − y²) m,
// stiffened by four ribs along Y and two along X (10 mm wide tops, 46 mm tall, ≈ 84° flanks with
// fillets at the foot) and a round boss (Ø 60 mm, 60 mm tall). Ribs self-occlude at oblique views.
geometry::TriangleMesh make_complex_part() {
  constexpr double kSize = 0.9, kHeight = 0.16;
  constexpr double kFlange = 0.02, kPocketHalf = 0.36, kWallFlank = 0.04;
  constexpr double kRibWindowHalf = 0.32, kRibWindowFlank = 0.03;
  constexpr double kRibHalf = 0.005, kRibFlank = 0.008, kRibHeight = 0.046;
  constexpr double kRibsX[] = {-0.24, -0.08, 0.08, 0.24};  // ribs along Y at these x
  constexpr double kRibsY[] = {-0.12, 0.12};               // ribs along X at these y
  constexpr double kBossX = -0.16, kBossY = 0.24, kBossHalf = 0.03, kBossFlank = 0.012;
  constexpr double kBossHeight = 0.06;
  auto height = [=](double x, double y) {
    const double window = plateau(x, kPocketHalf, kWallFlank) * plateau(y, kPocketHalf, kWallFlank);
    const double saddle = 0.10 + 0.23 * (x * x - y * y);
    double feat = 0;
    for (double rx : kRibsX)
      feat = std::max(feat, kRibHeight * plateau(x - rx, kRibHalf, kRibFlank));
    for (double ry : kRibsY)
      feat = std::max(feat, kRibHeight * plateau(y - ry, kRibHalf, kRibFlank));
    feat = std::max(
        feat, kBossHeight * plateau(std::hypot(x - kBossX, y - kBossY), kBossHalf, kBossFlank));
    feat *=
        plateau(x, kRibWindowHalf, kRibWindowFlank) * plateau(y, kRibWindowHalf, kRibWindowFlank);
    return kFlange + window * (saddle + feat - kFlange);
  };
  std::vector<Bump> bx, by;
  const double rib_off = kRibHalf + 0.5 * kRibFlank;
  for (double rx : kRibsX) add_flank_bumps(bx, {rx}, rib_off, 0.006, 4.0);
  for (double ry : kRibsY) add_flank_bumps(by, {ry}, rib_off, 0.006, 4.0);
  for (auto* b : {&bx, &by}) {
    add_flank_bumps(*b, {0.0}, kPocketHalf + 0.5 * kWallFlank, 0.02, 2.0);
    add_flank_bumps(*b, {0.0}, kRibWindowHalf + 0.5 * kRibWindowFlank, 0.015, 1.0);
  }
  add_flank_bumps(bx, {kBossX}, kBossHalf + 0.5 * kBossFlank, 0.008, 3.0);
  add_flank_bumps(by, {kBossY}, kBossHalf + 0.5 * kBossFlank, 0.008, 3.0);
  return build_solid(
      tensor_grid(graded_nodes(kSize / 2, 201, bx), graded_nodes(kSize / 2, 201, by), height),
      kSize, kSize, kHeight);
}

const std::vector<std::string>& part_names() {
  static const std::vector<std::string> kNames = {"three_hills", "spherical_bump", "complex_part"};
  return kNames;
}

std::optional<geometry::TriangleMesh> make_named_part(const std::string& name) {
  if (name == "three_hills") return make_three_hills();
  if (name == "spherical_bump") return make_spherical_bump();
  if (name == "complex_part") return make_complex_part();
  return std::nullopt;
}

}  // namespace cfrp::sim
