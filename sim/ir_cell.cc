#include "sim/ir_cell.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <random>
#include <stdexcept>
#include <thread>

#include "sim/thermal_model.h"

namespace cfrp::sim {
namespace {

constexpr double kPi = std::numbers::pi;

std::uint64_t mix(std::uint64_t a, std::uint64_t b) {
  std::uint64_t z = a * 0x9E3779B97F4A7C15ull + b + 0x632BE59BD9B4E019ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// Sum of random plane waves with wavelengths in [lo, hi], normalised to unit standard deviation.
struct SmoothField2 {
  struct Wave {
    double kx, ky, phase;
  };
  std::vector<Wave> waves;
  double scale = 0;
  SmoothField2() = default;
  SmoothField2(std::uint64_t seed, double lo_m, double hi_m, int n = 8) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    for (int i = 0; i < n; ++i) {
      const double lambda = lo_m + (hi_m - lo_m) * u01(rng);
      const double a = 2 * kPi * u01(rng);
      waves.push_back(
          {2 * kPi / lambda * std::cos(a), 2 * kPi / lambda * std::sin(a), 2 * kPi * u01(rng)});
    }
    scale = std::sqrt(2.0 / n);
  }
  double operator()(double x, double y) const {
    double s = 0;
    for (const auto& w : waves) s += std::sin(w.kx * x + w.ky * y + w.phase);
    return s * scale;
  }
};

// Periodic smooth function of the arc length s (integer cycles over the perimeter), unit σ.
struct SmoothPeriodic {
  std::vector<std::pair<double, double>> waves;  // (angular frequency, phase)
  double scale = 0;
  SmoothPeriodic() = default;
  SmoothPeriodic(std::uint64_t seed, double perimeter, double lo_m, double hi_m, int n = 6) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    for (int i = 0; i < n; ++i) {
      const double lambda = lo_m + (hi_m - lo_m) * u01(rng);
      const double cycles = std::max(1.0, std::round(perimeter / lambda));
      waves.emplace_back(2 * kPi * cycles / perimeter, 2 * kPi * u01(rng));
    }
    scale = std::sqrt(2.0 / n);
  }
  double operator()(double s) const {
    double v = 0;
    for (const auto& [w, p] : waves) v += std::sin(w * s + p);
    return v * scale;
  }
};

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}

enum class GlueState : std::uint8_t { kAir = 0, kGlue = 1, kThin = 2 };

struct Pore {
  double s, n, r;
};

}  // namespace

const char* to_string(GlueDefectType type) {
  switch (type) {
    case GlueDefectType::kMissing:
      return "missing";
    case GlueDefectType::kThin:
      return "thin";
    case GlueDefectType::kExcess:
      return "excess";
    case GlueDefectType::kPorosity:
      return "porosity";
  }
  return "?";
}

std::vector<std::string> IrCellConfig::validate() const {
  std::vector<std::string> e;
  const auto& b = blade;
  if (!(b.length_m > 0.1 && b.width_m > 0.05 && b.length_m >= b.width_m)) {
    e.push_back("blade: length ≥ width, length > 0.1 m, width > 0.05 m");
  }
  if (!(b.corner_radius_m > glue.bead_inset_m && 2 * b.corner_radius_m < b.width_m)) {
    e.push_back("blade.corner_radius_m must exceed glue.bead_inset_m and be < width/2");
  }
  if (!(b.grid_m > 0 && b.grid_m <= 0.02)) e.push_back("blade.grid_m must be in (0, 0.02]");
  if (!(glue.bead_inset_m > glue.width_m / 2 + glue.width_variation_m &&
        glue.bead_inset_m + glue.width_m < b.flange_width_m + 0.01)) {
    e.push_back("glue bead must lie inside the flange");
  }
  if (!(glue.depth_min_m > 0 && glue.depth_max_m >= glue.depth_min_m)) {
    e.push_back("glue.depth_min_m/max_m must be 0 < min ≤ max");
  }
  for (double g : {glue.gamma_glue, glue.gamma_air, glue.gamma_thin}) {
    if (!(std::abs(g) < 1)) e.push_back("glue.gamma_* must be in (−1, 1)");
  }
  if (camera.width < 16 || camera.height < 16 || camera.width > 4096 || camera.height > 4096) {
    e.push_back("camera size must be 16..4096 px");
  }
  if (!(camera.fps > 0) || camera.frames_after_flash < 8 || camera.pre_flash_frames < 1) {
    e.push_back("camera: fps > 0, frames_after_flash ≥ 8, pre_flash_frames ≥ 1");
  }
  if (!(camera.noise_mk >= 0) || !(camera.k_per_count > 0)) {
    e.push_back("camera: noise_mk ≥ 0, k_per_count > 0");
  }
  if (views < 1 || views > 360) e.push_back("views must be 1..360");
  if (!(standoff_m > 0.05)) e.push_back("standoff_m must be > 0.05");
  if (keyframes < 4 || keyframes > 256) e.push_back("keyframes must be 4..256");
  if (!(texel_m > 0 && texel_m <= 0.005)) e.push_back("texel_m must be in (0, 0.005]");
  if (threads < 1 || threads > 64) e.push_back("threads must be 1..64");
  return e;
}

// ---------------------------------------------------------------------------------------------
// Part model and textures.

struct IrPart::Textures {
  // Bead (nominal: dispenser program, the same for every part; plus this part's variation).
  SmoothPeriodic width_nominal, centre_nominal, width_part;
  SmoothField2 depth_nominal;
  double depth_part_scale = 1.0;
  std::vector<std::vector<Pore>> pores;  // per defect (kPorosity)
  std::vector<GlueDefect> defects;
  double perimeter = 0;
  const GlueConfig* glue = nullptr;

  // Texture grid over the part's XY domain.
  double x0 = 0, y0 = 0, h = 1e-3;
  int nx = 0, ny = 0;
  std::vector<double> t_key;   // keyframe times (s)
  std::vector<cv::Mat> g_key;  // CV_32FC1 per keyframe: blurred interface term
  cv::Mat emissivity;          // CV_32FC1

  double centre(double s) const { return glue->meander_m * centre_nominal(s); }
  double width(double s) const {
    return glue->width_m + glue->width_variation_m * std::clamp(width_nominal(s), -1.5, 1.5) / 1.5 +
           glue->part_variation_m * width_part(s);
  }
  double depth(double x, double y) const {
    const double mid = 0.5 * (glue->depth_min_m + glue->depth_max_m);
    const double amp = 0.5 * (glue->depth_max_m - glue->depth_min_m);
    return (mid + amp * std::tanh(depth_nominal(x, y))) * depth_part_scale;
  }
  double wrap_ds(double ds) const {
    ds = std::fmod(ds, perimeter);
    if (ds < -perimeter / 2) ds += perimeter;
    if (ds >= perimeter / 2) ds -= perimeter;
    return ds;
  }
  // Glue state at (s, n); defect_id = index of the defect that changed it, −1 none.
  GlueState state(double s, double n, int& defect_id) const {
    defect_id = -1;
    const double c = centre(s), w = width(s);
    const bool bead = std::abs(n - c) <= 0.5 * w;
    for (std::size_t i = 0; i < defects.size(); ++i) {
      const GlueDefect& d = defects[i];
      const double ds = wrap_ds(s - d.s_m);
      if (ds < 0 || ds > d.length_m) continue;
      switch (d.type) {
        case GlueDefectType::kMissing:
          if (bead) {
            defect_id = static_cast<int>(i);
            return GlueState::kAir;
          }
          break;
        case GlueDefectType::kThin:
          if (bead) {
            defect_id = static_cast<int>(i);
            return GlueState::kThin;
          }
          break;
        case GlueDefectType::kPorosity:
          if (bead) {
            defect_id = static_cast<int>(i);
            for (const Pore& p : pores[i]) {
              const double a = wrap_ds(s - p.s), b = n - p.n;
              if (a * a + b * b < p.r * p.r) return GlueState::kAir;
            }
            return GlueState::kGlue;
          }
          break;
        case GlueDefectType::kExcess: {
          const double edge = c + d.side * 0.5 * w;
          const double beyond = d.side * (n - edge);
          if (beyond > 0 && beyond <= d.extra_m) {
            defect_id = static_cast<int>(i);
            return GlueState::kGlue;
          }
          break;
        }
      }
    }
    return bead ? GlueState::kGlue : GlueState::kAir;
  }
  float g_at(int key, double x, double y) const {
    const double fx = (x - x0) / h - 0.5, fy = (y - y0) / h - 0.5;
    const int ix = std::clamp(static_cast<int>(std::floor(fx)), 0, nx - 2);
    const int iy = std::clamp(static_cast<int>(std::floor(fy)), 0, ny - 2);
    const double ax = std::clamp(fx - ix, 0.0, 1.0), ay = std::clamp(fy - iy, 0.0, 1.0);
    const cv::Mat& m = g_key[key];
    const float* r0 = m.ptr<float>(iy);
    const float* r1 = m.ptr<float>(iy + 1);
    return static_cast<float>((1 - ay) * ((1 - ax) * r0[ix] + ax * r0[ix + 1]) +
                              ay * ((1 - ax) * r1[ix] + ax * r1[ix + 1]));
  }
  float emissivity_at(double x, double y) const {
    const int ix = std::clamp(static_cast<int>((x - x0) / h), 0, nx - 1);
    const int iy = std::clamp(static_cast<int>((y - y0) / h), 0, ny - 1);
    return emissivity.at<float>(iy, ix);
  }
};

// ---------------------------------------------------------------------------------------------
// Cell: geometry.

namespace {

struct RoundedRect {
  double a, b, r;  // half sizes and corner radius of the bead centre line
  double hx() const { return a - r; }
  double hy() const { return b - r; }
  double perimeter() const { return 4 * hx() + 4 * hy() + 2 * kPi * r; }
};

// First quadrant: local arc length σ from (a, 0) and the signed outward offset.
void quadrant_coords(const RoundedRect& rr, double X, double Y, double& sigma, double& n) {
  const double qx = X - rr.hx(), qy = Y - rr.hy();
  if (qx > 0 && qy > 0) {
    const double th = std::atan2(qy, qx);
    sigma = rr.hy() + rr.r * th;
    n = std::hypot(qx, qy) - rr.r;
  } else if (qx >= qy) {
    sigma = std::max(Y, 0.0);
    n = X - rr.a;
  } else {
    sigma = rr.hy() + rr.r * kPi / 2 + (rr.hx() - std::max(X, 0.0));
    n = Y - rr.b;
  }
}

Eigen::Vector2d quadrant_point(const RoundedRect& rr, double sigma, Eigen::Vector2d& tangent) {
  if (sigma <= rr.hy()) {
    tangent = {0, 1};
    return {rr.a, sigma};
  }
  if (sigma <= rr.hy() + rr.r * kPi / 2) {
    const double th = (sigma - rr.hy()) / rr.r;
    tangent = {-std::sin(th), std::cos(th)};
    return {rr.hx() + rr.r * std::cos(th), rr.hy() + rr.r * std::sin(th)};
  }
  tangent = {-1, 0};
  return {rr.hx() - (sigma - rr.hy() - rr.r * kPi / 2), rr.b};
}

RoundedRect bead_line(const IrCellConfig& c) {
  const double d = c.glue.bead_inset_m;
  return {c.blade.length_m / 2 - d, c.blade.width_m / 2 - d, c.blade.corner_radius_m - d};
}

}  // namespace

Eigen::Vector2d IrCell::perimeter_coords(double x, double y) const {
  const RoundedRect rr = bead_line(config_);
  double sigma = 0, n = 0;
  quadrant_coords(rr, std::abs(x), std::abs(y), sigma, n);
  const double p = rr.perimeter();
  double s = sigma;
  if (x < 0 && y >= 0) s = p / 2 - sigma;
  if (x < 0 && y < 0) s = p / 2 + sigma;
  if (x >= 0 && y < 0) s = p - sigma;
  if (s >= p) s -= p;
  return {s, n};
}

double IrCell::perimeter_m() const { return bead_line(config_).perimeter(); }

double IrCell::surface_z(double x, double y) const {
  const auto& b = config_.blade;
  const double n = perimeter_coords(x, y).y();
  const double d_outline = config_.glue.bead_inset_m - n;  // distance in from the outline
  const double body = smoothstep((d_outline - b.flange_width_m) / b.ramp_m);
  const double xe = x / (0.5 * b.length_m);
  return b.flange_top_m + b.body_height_m * body + b.bend_m * xe * xe;
}

IrCell::IrCell(const IrCellConfig& config) : config_(config) {
  const auto errors = config.validate();
  if (!errors.empty()) {
    std::string msg = "IrCellConfig:";
    for (const auto& e : errors) msg += " " + e + ";";
    throw std::invalid_argument(msg);
  }
  // Mesh: a grid over the rectangle with its corner squares warped onto quarter discs, the top
  // at surface_z, a flat bottom and walls along the boundary.
  const auto& b = config_.blade;
  const int nx = std::max(8, static_cast<int>(std::round(b.length_m / b.grid_m))) + 1;
  const int ny = std::max(8, static_cast<int>(std::round(b.width_m / b.grid_m))) + 1;
  const double ha = b.length_m / 2, hb = b.width_m / 2, r = b.corner_radius_m;
  std::vector<Eigen::Vector3f> v;
  v.reserve(2 * nx * ny);
  auto warp = [&](double x, double y) {
    const double ex = std::abs(x) - (ha - r), ey = std::abs(y) - (hb - r);
    if (ex <= 0 || ey <= 0) return Eigen::Vector2d(x, y);
    const double p = ex / r, q = ey / r;
    const double p2 = p * std::sqrt(1 - q * q / 2), q2 = q * std::sqrt(1 - p * p / 2);
    return Eigen::Vector2d(std::copysign(ha - r + r * p2, x), std::copysign(hb - r + r * q2, y));
  };
  for (int layer = 0; layer < 2; ++layer) {
    for (int j = 0; j < ny; ++j) {
      for (int i = 0; i < nx; ++i) {
        const double x = -ha + b.length_m * i / (nx - 1), y = -hb + b.width_m * j / (ny - 1);
        const Eigen::Vector2d w = warp(x, y);
        const double z = layer == 0 ? surface_z(w.x(), w.y()) : 0.0;
        v.emplace_back(static_cast<float>(w.x()), static_cast<float>(w.y()), static_cast<float>(z));
      }
    }
  }
  auto top = [&](int i, int j) { return j * nx + i; };
  auto bot = [&](int i, int j) { return nx * ny + j * nx + i; };
  std::vector<Eigen::Vector3i> f;
  for (int j = 0; j + 1 < ny; ++j) {
    for (int i = 0; i + 1 < nx; ++i) {
      f.emplace_back(top(i, j), top(i + 1, j), top(i + 1, j + 1));
      f.emplace_back(top(i, j), top(i + 1, j + 1), top(i, j + 1));
      f.emplace_back(bot(i, j), bot(i + 1, j + 1), bot(i + 1, j));
      f.emplace_back(bot(i, j), bot(i, j + 1), bot(i + 1, j + 1));
    }
  }
  // Boundary loop, counter-clockwise seen from +Z.
  std::vector<std::pair<int, int>> loop;
  for (int i = 0; i < nx - 1; ++i) loop.emplace_back(i, 0);
  for (int j = 0; j < ny - 1; ++j) loop.emplace_back(nx - 1, j);
  for (int i = nx - 1; i > 0; --i) loop.emplace_back(i, ny - 1);
  for (int j = ny - 1; j > 0; --j) loop.emplace_back(0, j);
  for (std::size_t k = 0; k < loop.size(); ++k) {
    const auto [ia, ja] = loop[k];
    const auto [ib, jb] = loop[(k + 1) % loop.size()];
    f.emplace_back(bot(ia, ja), bot(ib, jb), top(ib, jb));
    f.emplace_back(bot(ia, ja), top(ib, jb), top(ia, ja));
  }
  mesh_ = geometry::TriangleMesh(std::move(v), std::move(f));
  caster_ = std::make_unique<RayCaster>(mesh_);
}

IrCell::~IrCell() = default;

geometry::PinholeCamera IrCell::camera() const {
  const auto& c = config_.camera;
  geometry::CameraIntrinsics k;
  k.width = c.width;
  k.height = c.height;
  k.fx = c.fx;
  k.fy = c.fy;
  k.cx = (c.width - 1) / 2.0;
  k.cy = (c.height - 1) / 2.0;
  return geometry::PinholeCamera(k);
}

geometry::Pose3 IrCell::view_pose(int i) const {
  const RoundedRect rr = bead_line(config_);
  const double p = rr.perimeter();
  const double s = p * i / config_.views;
  // Point on the centre line at s (quadrant mapping as in perimeter_coords).
  const double q4 = p / 4;
  Eigen::Vector2d t;
  Eigen::Vector2d pt;
  if (s < q4) {
    pt = quadrant_point(rr, s, t);
  } else if (s < 2 * q4) {
    pt = quadrant_point(rr, p / 2 - s, t);
    pt.x() = -pt.x();
    t = {t.x(), -t.y()};
  } else if (s < 3 * q4) {
    pt = quadrant_point(rr, s - p / 2, t);
    pt = -pt;
    t = -t;
  } else {
    pt = quadrant_point(rr, p - s, t);
    pt.y() = -pt.y();
    t = {-t.x(), t.y()};
  }
  const double e = 1e-3;
  const double z = surface_z(pt.x(), pt.y());
  const Eigen::Vector3d normal =
      Eigen::Vector3d(-(surface_z(pt.x() + e, pt.y()) - surface_z(pt.x() - e, pt.y())) / (2 * e),
                      -(surface_z(pt.x(), pt.y() + e) - surface_z(pt.x(), pt.y() - e)) / (2 * e),
                      1.0)
          .normalized();
  const Eigen::Vector3d target(pt.x(), pt.y(), z);
  return geometry::look_at(target + config_.standoff_m * normal, target,
                           Eigen::Vector3d(t.x(), t.y(), 0.0));
}

geometry::Pose3 IrCell::reported_view_pose(int i, std::uint64_t seed) const {
  std::mt19937_64 rng(mix(seed, 7919 + i));
  std::normal_distribution<double> n01(0.0, 1.0);
  const Eigen::Vector3d dt(n01(rng), n01(rng), n01(rng));
  const Eigen::Vector3d dr(n01(rng), n01(rng), n01(rng));
  geometry::Pose3 T = view_pose(i);
  T.translation() += config_.pose_noise_m * dt;
  const double angle = config_.pose_noise_rad * dr.norm();
  if (angle > 0) T.linear() = T.linear() * Eigen::AngleAxisd(angle, dr.normalized()).matrix();
  return T;
}

std::vector<GlueDefect> IrCell::random_defects(std::uint64_t seed, int count) const {
  std::mt19937_64 rng(mix(seed, 31337));
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double p = perimeter_m();
  std::vector<GlueDefect> out;
  const double start = p * u01(rng);
  for (int i = 0; i < count; ++i) {
    GlueDefect d;
    d.type = static_cast<GlueDefectType>((i + static_cast<int>(seed)) % 4);
    // Spread along the bead with jitter, at least ~100 mm apart.
    d.s_m = std::fmod(start + p * (i + 0.3 * u01(rng)) / count, p);
    switch (d.type) {
      case GlueDefectType::kMissing:
        d.length_m = 0.015 + 0.025 * u01(rng);
        break;
      case GlueDefectType::kThin:
        d.length_m = 0.020 + 0.030 * u01(rng);
        break;
      case GlueDefectType::kExcess:
        d.length_m = 0.030 + 0.030 * u01(rng);
        d.extra_m = 0.004 + 0.004 * u01(rng);
        d.side = u01(rng) < 0.5 ? -1 : 1;
        break;
      case GlueDefectType::kPorosity:
        d.length_m = 0.020 + 0.020 * u01(rng);
        d.pore_radius_m = 0.6e-3 + 0.6e-3 * u01(rng);
        break;
    }
    d.seed = mix(seed, 100 + i);
    out.push_back(d);
  }
  return out;
}

IrPart IrCell::make_part(std::uint64_t seed, std::vector<GlueDefect> defects) const {
  auto tex = std::make_shared<IrPart::Textures>();
  const double p = perimeter_m();
  const auto& g = config_.glue;
  tex->glue = &config_.glue;
  tex->perimeter = p;
  // Nominal bead and skin: fixed seeds (the part type); this part's variation: `seed`.
  tex->width_nominal = SmoothPeriodic(11, p, 0.10, 0.30);
  tex->centre_nominal = SmoothPeriodic(12, p, 0.15, 0.40);
  tex->depth_nominal = SmoothField2(13, 0.25, 0.8);
  tex->width_part = SmoothPeriodic(mix(seed, 1), p, 0.05, 0.20);
  {
    std::mt19937_64 rng(mix(seed, 2));
    std::normal_distribution<double> n01(0.0, 1.0);
    tex->depth_part_scale = 1.0 + 0.02 * n01(rng);
  }
  tex->defects = std::move(defects);
  tex->pores.resize(tex->defects.size());
  for (std::size_t i = 0; i < tex->defects.size(); ++i) {
    const GlueDefect& d = tex->defects[i];
    if (d.type != GlueDefectType::kPorosity) continue;
    std::mt19937_64 rng(d.seed);
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    const double smid = d.s_m + d.length_m / 2;
    const double w = tex->width(smid), c = tex->centre(smid);
    const double area = d.length_m * w;
    double covered = 0;
    while (covered < d.void_fraction * area * 1.3) {  // overlaps: aim a bit above
      const double r = d.pore_radius_m * (0.5 + u01(rng));
      tex->pores[i].push_back({d.s_m + d.length_m * u01(rng), c + w * (u01(rng) - 0.5), r});
      covered += kPi * r * r;
    }
  }
  // Texture grid.
  const auto& b = config_.blade;
  tex->h = config_.texel_m;
  tex->x0 = -b.length_m / 2 - 0.004;
  tex->y0 = -b.width_m / 2 - 0.004;
  tex->nx = static_cast<int>(std::ceil((b.length_m + 0.008) / tex->h));
  tex->ny = static_cast<int>(std::ceil((b.width_m + 0.008) / tex->h));
  const int nx = tex->nx, ny = tex->ny;
  cv::Mat depth(ny, nx, CV_32FC1), frac_glue(ny, nx, CV_32FC1), frac_thin(ny, nx, CV_32FC1);
  const double flange_n = g.bead_inset_m - b.flange_width_m - 0.003;  // n inside the flange
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      const double xc = tex->x0 + (i + 0.5) * tex->h, yc = tex->y0 + (j + 0.5) * tex->h;
      depth.at<float>(j, i) = static_cast<float>(tex->depth(xc, yc));
      const Eigen::Vector2d sn = perimeter_coords(xc, yc);
      float fg = 0, ft = 0;
      if (sn.y() > flange_n) {
        constexpr int kSub = 4;
        for (int sj = 0; sj < kSub; ++sj) {
          for (int si = 0; si < kSub; ++si) {
            const double x = tex->x0 + (i + (si + 0.5) / kSub) * tex->h;
            const double y = tex->y0 + (j + (sj + 0.5) / kSub) * tex->h;
            const Eigen::Vector2d q = perimeter_coords(x, y);
            int id = -1;
            const GlueState st = tex->state(q.x(), q.y(), id);
            if (st == GlueState::kGlue) fg += 1.f / (kSub * kSub);
            if (st == GlueState::kThin) ft += 1.f / (kSub * kSub);
          }
        }
      }
      frac_glue.at<float>(j, i) = fg;
      frac_thin.at<float>(j, i) = ft;
    }
  }
  // Interface term per class on a depth table, at each keyframe time.
  const auto& cam = config_.camera;
  const double dt = 1.0 / cam.fps;
  const double t_end = cam.frames_after_flash * dt;
  const int nk = config_.keyframes;
  tex->t_key.resize(nk);
  for (int k = 0; k < nk; ++k) tex->t_key[k] = dt * std::pow(t_end / dt, k / (nk - 1.0));
  constexpr double kLmin = 0.1e-3, kLstep = 0.01e-3;
  constexpr int kLn = 300;  // 0.1 … 3.1 mm
  const double gammas[3] = {g.gamma_air, g.gamma_glue, g.gamma_thin};
  std::mt19937_64 erng(mix(seed, 3));
  std::normal_distribution<float> en(0.f, 1.f);
  tex->emissivity.create(ny, nx, CV_32FC1);
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      tex->emissivity.at<float>(j, i) = static_cast<float>(
          config_.flash.emissivity * (1.0 + config_.flash.emissivity_noise * en(erng)));
    }
  }
  tex->g_key.resize(nk);
  std::vector<float> table(3 * kLn);
  for (int k = 0; k < nk; ++k) {
    const double t = tex->t_key[k];
    for (int c = 0; c < 3; ++c) {
      for (int l = 0; l < kLn; ++l) {
        ThermalLayer layer{g.effusivity, g.diffusivity_z_m2_s, kLmin + l * kLstep, gammas[c]};
        table[c * kLn + l] = static_cast<float>(interface_factor(layer, t) - 1.0);
      }
    }
    cv::Mat gk(ny, nx, CV_32FC1);
    for (int j = 0; j < ny; ++j) {
      const float* dr = depth.ptr<float>(j);
      const float* fgr = frac_glue.ptr<float>(j);
      const float* ftr = frac_thin.ptr<float>(j);
      float* out = gk.ptr<float>(j);
      for (int i = 0; i < nx; ++i) {
        const float fl = std::clamp(static_cast<float>((dr[i] - kLmin) / kLstep), 0.f,
                                    static_cast<float>(kLn - 1.001));
        const int l = static_cast<int>(fl);
        const float a = fl - static_cast<float>(l);
        auto lookup = [&](int c) {
          return (1 - a) * table[c * kLn + l] + a * table[c * kLn + l + 1];
        };
        const float fa = 1.f - fgr[i] - ftr[i];
        out[i] = fa * lookup(0) + fgr[i] * lookup(1) + ftr[i] * lookup(2);
      }
    }
    const double sx = std::sqrt(2 * g.lateral_x_m2_s * t) / tex->h;
    const double sy = std::sqrt(2 * g.lateral_y_m2_s * t) / tex->h;
    if (sx > 0.3 || sy > 0.3) {
      cv::GaussianBlur(gk, gk, cv::Size(0, 0), std::max(sx, 0.3), std::max(sy, 0.3),
                       cv::BORDER_REPLICATE);
    }
    tex->g_key[k] = gk;
  }
  IrPart part;
  part.defects = tex->defects;
  part.seed = seed;
  part.textures = tex;
  return part;
}

// ---------------------------------------------------------------------------------------------
// View renderer.

struct IrViewRenderer::Impl {
  const IrCell* cell = nullptr;
  std::shared_ptr<const IrPart::Textures> tex;
  int width = 0, height = 0;
  int pre = 0, n_after = 0;
  double dt = 0, flash_s = 0;
  std::vector<float> amplitude;       // counts per unit of the base factor (0: background)
  std::vector<float> offset;          // counts
  std::vector<std::vector<float>> g;  // per keyframe, per pixel
  std::vector<float> noise_table;     // unit normal
  std::uint64_t seed = 0;
  float noise_counts = 0;
  int threads = 1;
};

namespace {

// Ray-casts a grid of pixel positions (u0 + i, v0 + j), i < w, j < h, through the undistorted
// pinhole camera at T_part_camera.
std::vector<RayHit> cast_grid(const RayCaster& caster, const geometry::CameraIntrinsics& k,
                              const geometry::Pose3& T, double u0, double v0, int w, int h) {
  std::vector<RayHit> hits(static_cast<std::size_t>(w) * h);
  const Eigen::Vector3f o = T.translation().cast<float>();
  const Eigen::Matrix3f R = T.linear().cast<float>();
  for (int j = 0; j < h; ++j) {
    for (int i0 = 0; i0 < w; i0 += 8) {
      Eigen::Vector3f dirs[8];
      bool valid[8];
      RayHit out[8];
      for (int l = 0; l < 8; ++l) {
        const int i = std::min(i0 + l, w - 1);
        const Eigen::Vector3f r(static_cast<float>((u0 + i - k.cx) / k.fx),
                                static_cast<float>((v0 + j - k.cy) / k.fy), 1.f);
        dirs[l] = R * r.normalized();
        valid[l] = i0 + l < w;
      }
      caster.intersect8(o, dirs, valid, out);
      for (int l = 0; l < 8 && i0 + l < w; ++l) {
        hits[static_cast<std::size_t>(j) * w + i0 + l] = out[l];
      }
    }
  }
  return hits;
}

}  // namespace

IrViewRenderer::IrViewRenderer(const IrCell& cell, const IrPart& part, int view, std::uint64_t seed)
    : impl_(std::make_unique<Impl>()) {
  if (!part.textures) throw std::invalid_argument("IrViewRenderer: part not made by IrCell");
  if (view < 0 || view >= cell.config().views) {
    throw std::invalid_argument("IrViewRenderer: view out of range");
  }
  Impl& m = *impl_;
  const IrCellConfig& cfg = cell.config();
  m.cell = &cell;
  m.tex = part.textures;
  m.width = cfg.camera.width;
  m.height = cfg.camera.height;
  m.pre = cfg.camera.pre_flash_frames;
  m.n_after = cfg.camera.frames_after_flash;
  m.dt = 1.0 / cfg.camera.fps;
  m.flash_s = cfg.flash.duration_s;
  m.seed = mix(seed, mix(part.seed, static_cast<std::uint64_t>(view)));
  m.noise_counts = static_cast<float>(cfg.camera.noise_mk * 1e-3 / cfg.camera.k_per_count);
  m.threads = cfg.threads;
  const geometry::PinholeCamera cam = cell.camera();
  const auto& k = cam.intrinsics();
  const geometry::Pose3 T = cell.view_pose(view);
  const RayCaster& caster = *cell.caster_;
  const auto& mesh = cell.mesh();
  const std::size_t n_px = static_cast<std::size_t>(m.width) * m.height;
  const auto hits = cast_grid(caster, k, T, 0.0, 0.0, m.width, m.height);
  const auto corners = cast_grid(caster, k, T, -0.5, -0.5, m.width + 1, m.height + 1);
  const Eigen::Vector3f o = T.translation().cast<float>();
  const Eigen::Matrix3f R = T.linear().cast<float>();

  truth_.foreground = cv::Mat::zeros(m.height, m.width, CV_8UC1);
  truth_.glue = cv::Mat::zeros(m.height, m.width, CV_8UC1);
  truth_.defect = cv::Mat::zeros(m.height, m.width, CV_8UC1);
  truth_.defect_label = cv::Mat::zeros(m.height, m.width, CV_16UC1);
  truth_.footprint_m2 = cv::Mat::zeros(m.height, m.width, CV_32FC1);
  truth_.skin_depth_m = cv::Mat::zeros(m.height, m.width, CV_32FC1);
  m.amplitude.assign(n_px, 0.f);
  m.offset.assign(n_px, 0.f);
  const int nk = static_cast<int>(m.tex->t_key.size());
  m.g.assign(nk, std::vector<float>(n_px, 0.f));

  std::mt19937_64 rng(mix(m.seed, 5));
  std::normal_distribution<float> n01(0.f, 1.f);
  const SmoothField2 heating(mix(m.seed, 6), 1.0, 3.0, 6);  // over normalised image coords
  const auto& fl = cfg.flash;
  const float counts_per_k = static_cast<float>(1.0 / cfg.camera.k_per_count);
  std::vector<char> seen(m.tex->defects.size(), 0);
  auto corner_point = [&](int i, int j, Eigen::Vector3f& p) {
    const RayHit& hc = corners[static_cast<std::size_t>(j) * (m.width + 1) + i];
    if (hc.face < 0) return false;
    const Eigen::Vector3f r(static_cast<float>((i - 0.5 - k.cx) / k.fx),
                            static_cast<float>((j - 0.5 - k.cy) / k.fy), 1.f);
    p = o + hc.t * (R * r.normalized());
    return true;
  };
  for (int v = 0; v < m.height; ++v) {
    for (int u = 0; u < m.width; ++u) {
      const std::size_t idx = static_cast<std::size_t>(v) * m.width + u;
      m.offset[idx] =
          static_cast<float>(cfg.camera.offset_counts + cfg.camera.fixed_pattern_counts * n01(rng));
      const RayHit& hit = hits[idx];
      if (hit.face < 0) continue;
      const Eigen::Vector3f r(static_cast<float>((u - k.cx) / k.fx),
                              static_cast<float>((v - k.cy) / k.fy), 1.f);
      const Eigen::Vector3f dir = R * r.normalized();
      const Eigen::Vector3f p = o + hit.t * dir;
      const Eigen::Vector3f nrm = mesh.face_normals()[hit.face];
      truth_.foreground.at<std::uint8_t>(v, u) = 255;
      truth_.skin_depth_m.at<float>(v, u) = static_cast<float>(m.tex->depth(p.x(), p.y()));
      // Glue truth at the pixel centre.
      const Eigen::Vector2d sn = cell.perimeter_coords(p.x(), p.y());
      int id = -1;
      const GlueState st = m.tex->state(sn.x(), sn.y(), id);
      const bool top = nrm.z() > 0.3f;
      if (top && st != GlueState::kAir) truth_.glue.at<std::uint8_t>(v, u) = 255;
      if (top && id >= 0) {
        truth_.defect.at<std::uint8_t>(v, u) = 255;
        truth_.defect_label.at<std::uint16_t>(v, u) = static_cast<std::uint16_t>(id + 1);
        seen[id] = 1;
      }
      // Footprint: the quadrilateral of the four corner hits.
      Eigen::Vector3f c00, c10, c01, c11;
      if (corner_point(u, v, c00) && corner_point(u + 1, v, c10) && corner_point(u, v + 1, c01) &&
          corner_point(u + 1, v + 1, c11)) {
        truth_.footprint_m2.at<float>(v, u) = 0.5f * (c11 - c00).cross(c01 - c10).norm();
      }
      // Thermal model.
      const double xn = (2.0 * u / (m.width - 1) - 1), yn = (2.0 * v / (m.height - 1) - 1);
      const double q = fl.q_j_m2 * (1.0 + fl.nonuniformity * heating(xn, yn)) *
                       (1.0 - fl.falloff * 0.5 * (xn * xn + yn * yn)) *
                       std::max(0.0f, -nrm.dot(dir));
      const double eps = m.tex->emissivity_at(p.x(), p.y());
      m.amplitude[idx] = static_cast<float>(eps * q / cfg.glue.effusivity) * counts_per_k;
      for (int key = 0; key < nk; ++key) m.g[key][idx] = m.tex->g_at(key, p.x(), p.y());
    }
  }
  for (std::size_t i = 0; i < seen.size(); ++i) {
    if (seen[i]) truth_.defect_ids.push_back(static_cast<int>(i));
  }
  m.noise_table.resize(1u << 20);
  for (auto& x : m.noise_table) x = n01(rng);
}

IrViewRenderer::~IrViewRenderer() = default;

std::vector<std::vector<std::uint16_t>> IrViewRenderer::render_all() const {
  std::vector<std::vector<std::uint16_t>> frames;
  frames.reserve(static_cast<std::size_t>(num_frames()));
  cv::Mat f;
  for (int k = 0; k < num_frames(); ++k) {
    render_frame(k, f);
    const auto* p = reinterpret_cast<const std::uint16_t*>(f.data);
    frames.emplace_back(p, p + f.total());
  }
  return frames;
}

int IrViewRenderer::num_frames() const { return impl_->pre + 1 + impl_->n_after; }
int IrViewRenderer::flash_frame() const { return impl_->pre; }

void IrViewRenderer::render_frame(int k, cv::Mat& out) const {
  const Impl& m = *impl_;
  out.create(m.height, m.width, CV_16UC1);
  if (k == m.pre) {
    out.setTo(65535);
    return;
  }
  const std::size_t mask = m.noise_table.size() - 1;
  const std::size_t noise_off = mix(m.seed, 1000 + k) & mask;
  float base = 0, g_w = 0;
  int key = 0;
  if (k > m.pre) {
    const double t = (k - m.pre) * m.dt;
    base = static_cast<float>(flash_base_factor(t, m.flash_s));
    const auto& tk = m.tex->t_key;
    const int nk = static_cast<int>(tk.size());
    while (key + 2 < nk && tk[key + 1] <= t) ++key;
    g_w = static_cast<float>(
        std::clamp(std::log(t / tk[key]) / std::log(tk[key + 1] / tk[key]), 0.0, 1.0));
  }
  const float* g0 = m.g[key].data();
  const float* g1 = m.g[std::min<std::size_t>(key + 1, m.g.size() - 1)].data();
  auto rows = [&](int r0, int r1) {
    for (int v = r0; v < r1; ++v) {
      std::uint16_t* dst = out.ptr<std::uint16_t>(v);
      const std::size_t row = static_cast<std::size_t>(v) * m.width;
      for (int u = 0; u < m.width; ++u) {
        const std::size_t i = row + u;
        const float gi = g0[i] + g_w * (g1[i] - g0[i]);
        const float c = m.offset[i] + m.amplitude[i] * base * (1.f + gi) +
                        m.noise_counts * m.noise_table[(i + noise_off) & mask];
        dst[u] = static_cast<std::uint16_t>(std::clamp(c + 0.5f, 0.f, 65535.f));
      }
    }
  };
  if (m.threads <= 1) {
    rows(0, m.height);
    return;
  }
  std::vector<std::thread> pool;
  for (int t = 1; t < m.threads; ++t) {
    pool.emplace_back(rows, m.height * t / m.threads, m.height * (t + 1) / m.threads);
  }
  rows(0, m.height / m.threads);
  for (auto& th : pool) th.join();
}

}  // namespace cfrp::sim
