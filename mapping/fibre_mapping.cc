#include "mapping/fibre_mapping.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "mapping/fibre_estimator.h"
#include "geometry/validation.h"

namespace cfrp::mapping {
namespace {

constexpr int kMaxImages = 32;

// Per-set light geometry and sample corrections (fibre_mapping.h), from the nominal sensor model
// and the calibrations only.
struct SetGeometry {
  int n = 0;
  Eigen::Vector3d light[kMaxImages], centre[kMaxImages], axis[kMaxImages];
  Eigen::Matrix3d R_camera_part[kMaxImages];
  double inv_gain[kMaxImages], falloff0[kMaxImages];

  SetGeometry(const RegisteredSet& set, const FibreEstimationConfig& cfg) : n(set.n) {
    const int ref = n / 2;
    for (int i = 0; i < n; ++i) {
      const geometry::Pose3& T =
          cfg.kind == FibreEstimatorKind::kMotion ? set.T_part_camera[i] : set.T_part_camera[ref];
      const auto led = static_cast<std::size_t>(set.led[i]);
      const Eigen::Vector3d& P = cfg.led_positions_camera[led];
      light[i] = T * P;
      centre[i] = T.translation();
      axis[i] = T.linear().col(2);
      R_camera_part[i] = T.linear().transpose();
      inv_gain[i] = cfg.led_gains.empty() ? 1.0 : 1.0 / cfg.led_gains[led];
      const Eigen::Vector3d d0 = Eigen::Vector3d(0, 0, cfg.standoff_m) - P;
      falloff0[i] = std::pow(d0.z() / d0.norm(), cfg.emission_exponent) / d0.squaredNorm();
    }
  }

  // Unit light direction of image i at X, and the fall-off F_i relative to the nominal point.
  double falloff(int i, const Eigen::Vector3d& X, double emission_exponent, Eigen::Vector3d& l) const {
    const Eigen::Vector3d to_led = light[i] - X;
    const double r2 = to_led.squaredNorm();
    l = to_led / std::sqrt(r2);
    const double cos_e = std::max(1e-3, -axis[i].dot(l));
    return std::pow(cos_e, emission_exponent) / r2 / falloff0[i];
  }

  // ρ² of X in image i: squared undistorted normalised radius.
  double radius2(int i, const Eigen::Vector3d& X) const {
    const Eigen::Vector3d Xc = R_camera_part[i] * (X - centre[i]);
    return (Xc.x() * Xc.x() + Xc.y() * Xc.y()) / (Xc.z() * Xc.z());
  }

  // Half vectors and light directions of every image in the tangent frame (t1, t2, n).
  void tangent_directions(const Eigen::Vector3d& X, const Eigen::Vector3d& t1,
                          const Eigen::Vector3d& t2, const Eigen::Vector3d& nrm,
                          Eigen::Vector3f* h, Eigen::Vector3f* l) const {
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d li = (light[i] - X).normalized();
      const Eigen::Vector3d hv = (li + (centre[i] - X).normalized()).normalized();
      h[i] = Eigen::Vector3f(static_cast<float>(hv.dot(t1)), static_cast<float>(hv.dot(t2)),
                             static_cast<float>(hv.dot(nrm)));
      l[i] = Eigen::Vector3f(static_cast<float>(li.dot(t1)), static_cast<float>(li.dot(t2)),
                             static_cast<float>(li.dot(nrm)));
    }
  }
};

double vignetting(const FibreEstimationConfig& cfg, double r2) {
  return std::max(0.05, 1.0 + r2 * (cfg.vignetting_r2 + r2 * cfg.vignetting_r4));
}

void check_config(const FibreEstimationConfig& cfg, const RegisteredSet& set) {
  geometry::throw_if_invalid(cfg.validate(), "fibre estimation config");
  if (set.n < 5 || set.n > kMaxImages) throw std::invalid_argument("estimate_fibres: set size out of range");
  for (int i = 0; i < set.n; ++i) {
    if (set.led[i] < 0 || set.led[i] >= static_cast<int>(cfg.led_positions_camera.size())) {
      throw std::invalid_argument("estimate_fibres: LED index out of range of the sensor model");
    }
  }
}

// A fit of any model, reduced to what the mapper needs.
struct AngleFit {
  double psi = 0, tilt = 0, modulation = 0, residual = 0;
  bool ok = false;
};

AngleFit fit_model(const FibreEstimationConfig& cfg, int n, const float* y,
                   const Eigen::Vector3f* h, const Eigen::Vector3f* l) {
  const auto un = static_cast<std::size_t>(n);
  AngleFit a;
  switch (cfg.model) {
    case FibreModel::kCone: {
      const ConeFit f = fit_cone_model({y, un}, {h, un}, {l, un}, cfg.cone);
      double mean = 0;
      for (int i = 0; i < n; ++i) mean += y[i] / n;
      a = {f.psi_rad, f.tilt_rad, f.modulation, mean > 0 ? f.rms_residual / mean : 1.0, f.ok};
      break;
    }
    case FibreModel::kHalfVector: {
      Eigen::Vector2f ht[kMaxImages];
      for (int i = 0; i < n; ++i) ht[i] = h[i].head<2>();
      const HalfVectorFit f = fit_half_vector_model({y, un}, {ht, un});
      a = {f.angle_rad(), 0.0, f.modulation(), 0.0, f.ok};
      break;
    }
    case FibreModel::kHarmonic: {
      float phi[kMaxImages];
      for (int i = 0; i < n; ++i) phi[i] = std::atan2(h[i].y(), h[i].x());
      const HarmonicFit f = fit_harmonics({y, un}, {phi, un});
      a = {f.angle_rad(), 0.0, f.modulation(), 0.0, f.ok};
      break;
    }
  }
  return a;
}

}  // namespace

std::vector<std::string> FibreEstimationConfig::validate() const {
  std::vector<std::string> e;
  if (led_positions_camera.size() < 5) e.push_back("the sensor model needs at least 5 LED positions");
  if (!led_gains.empty() && led_gains.size() != led_positions_camera.size()) {
    e.push_back("led_gains must have one entry per LED");
  }
  for (double g : led_gains) {
    if (!(g > 0)) {
      e.push_back("led_gains must be > 0");
      break;
    }
  }
  if (!(cone.lobe_sigma_rad > 0.01 && cone.lobe_sigma_rad < 1.5)) e.push_back("cone.lobe_sigma_rad must be in (0.01, 1.5)");
  if (!(cone.diffuse_ratio >= 0)) e.push_back("cone.diffuse_ratio must be >= 0");
  if (!(cone.max_tilt_rad >= 0 && cone.max_tilt_rad <= 0.5)) e.push_back("cone.max_tilt_rad must be in [0, 0.5]");
  if (!std::isfinite(black_level_dn) || black_level_dn < 0) e.push_back("black_level_dn must be >= 0");
  if (!std::isfinite(vignetting_r2) || !std::isfinite(vignetting_r4)) e.push_back("vignetting coefficients must be finite");
  if (!(min_modulation >= 0)) e.push_back("min_modulation must be >= 0");
  if (!(max_residual > 0)) e.push_back("max_residual must be > 0");
  if (smoothing_radius_px < 0 || smoothing_radius_px > 8) e.push_back("smoothing_radius_px must be in [0, 8]");
  return e;
}

void estimate_fibres(const RegisteredSet& set, const FibreEstimationConfig& cfg,
                     const SurfaceFilterConfig& filter, FibreMeasurements& out) {
  check_config(cfg, set);
  const int n = set.n, w = set.width, h = set.height;
  const std::size_t np = static_cast<std::size_t>(w) * h;
  out.width = w;
  out.height = h;
  out.valid.assign(np, 0);
  out.angle_rad.assign(np, 0.0f);
  out.direction.assign(np, Eigen::Vector3f::Zero());
  out.modulation.assign(np, 0.0f);
  out.residual.assign(np, 0.0f);
  out.tilt_rad.assign(np, 0.0f);
  out.inclination_rad.assign(np, 0.0f);
  out.distance_m.assign(np, 0.0f);
  out.registered = set.num_valid;
  out.accepted = out.rejected_dark = out.rejected_saturated = out.rejected_low_modulation = 0;
  out.rejected_residual = out.rejected_ill_conditioned = out.rejected_inclination = out.rejected_distance = 0;

  const SetGeometry geo(set, cfg);
  const int ref = n / 2;
  const Eigen::Vector3d ref_centre = set.T_part_camera[ref].translation();
  const Eigen::Vector3d ref_axis = set.T_part_camera[ref].linear().col(2);

  // Pass 1: corrected samples y_i = (I_i − black) / (G_i F_i V_i).
  auto& y = out.scratch_corrected;
  auto& ok = out.scratch_ok;
  y.resize(np * static_cast<std::size_t>(n));
  ok.assign(np, 0);
  for (std::size_t p = 0; p < np; ++p) {
    if (!set.valid[p] || set.normal[p].squaredNorm() < 1e-12) continue;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    bool saturated = false;
    double sum = 0;
    float* yp = &y[p * static_cast<std::size_t>(n)];
    for (int i = 0; i < n; ++i) {
      const float v = set.value(p, i);
      saturated = saturated || v >= cfg.saturation_dn;
      sum += v;
      Eigen::Vector3d l;
      const double F = geo.falloff(i, X, cfg.emission_exponent, l) * vignetting(cfg, geo.radius2(i, X));
      yp[i] = static_cast<float>((v - cfg.black_level_dn) * geo.inv_gain[i] / F);
    }
    if (saturated) {
      ++out.rejected_saturated;
      continue;
    }
    if (sum / n < cfg.min_mean_dn) {
      ++out.rejected_dark;
      continue;
    }
    ok[p] = 1;
  }

  // Pass 2: per-pixel fit with the light geometry of the pixel; filters and confidence.
  float* const psi = out.angle_rad.data();
  const double max_incl = filter.max_inclination_deg * 3.14159265358979323846 / 180.0;
  Eigen::Vector3f hv[kMaxImages], lv[kMaxImages];
  for (std::size_t p = 0; p < np; ++p) {
    if (!ok[p]) continue;
    ok[p] = 0;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    const double incl = std::acos(std::clamp(-ref_axis.dot(nrm), -1.0, 1.0));
    if (incl > max_incl) {
      ++out.rejected_inclination;
      continue;
    }
    const double dist = (X - ref_centre).norm();
    if (dist < filter.min_distance_m || dist > filter.max_distance_m) {
      ++out.rejected_distance;
      continue;
    }
    Eigen::Vector3d t1, t2;
    tangent_basis(nrm, t1, t2);
    geo.tangent_directions(X, t1, t2, nrm, hv, lv);
    const AngleFit f = fit_model(cfg, n, &y[p * static_cast<std::size_t>(n)], hv, lv);
    if (!f.ok) {
      ++out.rejected_ill_conditioned;
      continue;
    }
    if (f.modulation < cfg.min_modulation) {
      ++out.rejected_low_modulation;
      continue;
    }
    if (f.residual > cfg.max_residual) {
      ++out.rejected_residual;
      continue;
    }
    ok[p] = 1;
    psi[p] = static_cast<float>(f.psi);
    out.modulation[p] = static_cast<float>(f.modulation);
    out.residual[p] = static_cast<float>(f.residual);
    out.tilt_rad[p] = static_cast<float>(f.tilt);
    out.inclination_rad[p] = static_cast<float>(incl);
    out.distance_m[p] = static_cast<float>(dist);
  }

  // Pass 3: average over the accepted pixels of the (2r+1)² neighbourhood as axial vectors
  // e^{2jψ} weighted by the fibre signal (modulation × mean sample), then the 3D direction.
  const int r = cfg.smoothing_radius_px;
  auto& smoothed = out.scratch_angle;
  smoothed.assign(psi, psi + np);
  auto& smoothed_tilt = out.scratch_tilt;
  smoothed_tilt.assign(out.tilt_rad.begin(), out.tilt_rad.end());
  // Calls fn(q) for every accepted pixel q in the (2r+1)² window around (u, v).
  const auto for_each_accepted_neighbour = [&](int u, int v, const auto& fn) {
    for (int vv = std::max(0, v - r); vv <= std::min(h - 1, v + r); ++vv) {
      for (int uu = std::max(0, u - r); uu <= std::min(w - 1, u + r); ++uu) {
        const std::size_t q = static_cast<std::size_t>(vv) * w + uu;
        if (ok[q]) fn(q);
      }
    }
  };
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (!ok[p]) continue;
      if (r > 0) {
        double c2 = 0, s2 = 0;
        for_each_accepted_neighbour(u, v, [&](std::size_t q) {
          const double wq = out.modulation[q];
          c2 += wq * std::cos(2.0 * psi[q]);
          s2 += wq * std::sin(2.0 * psi[q]);
        });
        double a = 0.5 * std::atan2(s2, c2);
        if (a < 0) a += 3.14159265358979323846;
        smoothed[p] = static_cast<float>(a);
        // Tilt: same weights; θ of a neighbour whose ψ̂ sits across the 0/π wrap flips sign.
        double st = 0, sw = 0;
        for_each_accepted_neighbour(u, v, [&](std::size_t q) {
          const double d = psi[q] - a;
          const double sign = std::abs(d) > 0.5 * 3.14159265358979323846 ? -1.0 : 1.0;
          st += out.modulation[q] * sign * out.tilt_rad[q];
          sw += out.modulation[q];
        });
        smoothed_tilt[p] = static_cast<float>(sw > 0 ? st / sw : 0.0);
      }
    }
  }
  for (std::size_t p = 0; p < np; ++p) {
    if (!ok[p]) continue;
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    Eigen::Vector3d t1, t2;
    tangent_basis(nrm, t1, t2);
    const double a = smoothed[p];
    const double th = smoothed_tilt[p];
    psi[p] = smoothed[p];
    out.tilt_rad[p] = smoothed_tilt[p];
    out.valid[p] = 1;
    out.direction[p] =
        (std::cos(th) * (std::cos(a) * t1 + std::sin(a) * t2) + std::sin(th) * nrm).cast<float>();
    ++out.accepted;
  }
}

void calibrate_flat_field(const RegisteredSet& set, double black_level_dn,
                          FibreEstimationConfig& cfg) {
  FibreEstimationConfig base = cfg;
  base.kind = FibreEstimatorKind::kMotion;
  base.led_gains.clear();
  base.black_level_dn = black_level_dn;
  base.vignetting_r2 = base.vignetting_r4 = 0;
  check_config(base, set);
  const int n = set.n;
  const std::size_t np = static_cast<std::size_t>(set.width) * set.height;
  const SetGeometry geo(set, base);
  // q = (I − black) / (F · n·l) = ρ G_i V(ρ²), sampled on every 3rd pixel.
  struct Sample {
    float r2, q[kMaxImages];
  };
  std::vector<Sample> samples;
  for (std::size_t p = 0; p < np; p += 3) {
    if (!set.valid[p]) continue;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    Sample s{};
    bool good = true;
    double r2 = 0;
    for (int i = 0; i < n && good; ++i) {
      Eigen::Vector3d l;
      const double F = geo.falloff(i, X, base.emission_exponent, l) * nrm.dot(l);
      good = F > 1e-3;
      s.q[i] = static_cast<float>((set.value(p, i) - black_level_dn) / F);
      r2 += geo.radius2(i, X) / n;
    }
    s.r2 = static_cast<float>(r2);
    if (good) samples.push_back(s);
  }
  if (samples.size() < 1000) throw std::invalid_argument("calibrate_flat_field: too few valid pixels");
  // Per LED, linear least squares q = a_i + b_i ρ² + c_i ρ⁴; then s_i = a_i, v₁ = b_i / a_i and
  // v₂ = c_i / a_i averaged over the LEDs (the lens is the same for all).
  double scale[kMaxImages];
  double v1 = 0, v2 = 0;
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (const Sample& s : samples) {
      const Eigen::Vector3d row(1.0, s.r2, static_cast<double>(s.r2) * s.r2);
      A += row * row.transpose();
      b += row * static_cast<double>(s.q[i]);
    }
    const Eigen::Vector3d x = A.ldlt().solve(b);
    scale[i] = x[0];
    v1 += x[1] / x[0] / n;
    v2 += x[2] / x[0] / n;
  }
  double mean = 0;
  for (int i = 0; i < n; ++i) mean += scale[i] / n;
  cfg.led_gains.assign(cfg.led_positions_camera.size(), 1.0);
  for (int i = 0; i < n; ++i) cfg.led_gains[static_cast<std::size_t>(set.led[i])] = scale[i] / mean;
  cfg.black_level_dn = black_level_dn;
  cfg.vignetting_r2 = v1;
  cfg.vignetting_r4 = v2;
}

ConeModel calibrate_cone_model(std::span<const RegisteredSet* const> coupons,
                               std::span<const double> coupon_psi_rad,
                               const FibreEstimationConfig& cfg) {
  if (coupons.size() != coupon_psi_rad.size() || coupons.empty()) {
    throw std::invalid_argument("calibrate_cone_model: one angle per coupon set");
  }
  // Corrected samples and tangent-frame directions of the central pixels (ρ² < 0.02).
  struct Sample {
    int n = 0;
    double psi = 0;
    float y[kMaxImages];
    Eigen::Vector3f h[kMaxImages], l[kMaxImages];
  };
  std::vector<Sample> samples;
  for (std::size_t c = 0; c < coupons.size(); ++c) {
    const RegisteredSet& set = *coupons[c];
    check_config(cfg, set);
    const SetGeometry geo(set, cfg);
    const int n = set.n;
    const std::size_t np = static_cast<std::size_t>(set.width) * set.height;
    for (std::size_t p = 0; p < np; p += 7) {
      if (!set.valid[p]) continue;
      const Eigen::Vector3d X = set.point[p].cast<double>();
      if (geo.radius2(n / 2, X) > 0.02) continue;
      const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
      Sample s;
      s.n = n;
      s.psi = coupon_psi_rad[c];
      bool good = true;
      for (int i = 0; i < n; ++i) {
        const float v = set.value(p, i);
        good = good && v < cfg.saturation_dn;
        Eigen::Vector3d l;
        const double F = geo.falloff(i, X, cfg.emission_exponent, l) * vignetting(cfg, geo.radius2(i, X));
        s.y[i] = static_cast<float>((v - cfg.black_level_dn) * geo.inv_gain[i] / F);
      }
      if (!good) continue;
      Eigen::Vector3d t1, t2;
      tangent_basis(nrm, t1, t2);
      geo.tangent_directions(X, t1, t2, nrm, s.h, s.l);
      samples.push_back(s);
    }
  }
  if (samples.size() < 100) throw std::invalid_argument("calibrate_cone_model: too few central pixels");
  // Residual of y = A g(σ, κ) + C at the known angle, normalised per pixel by its mean.
  auto cost = [&](double sigma, double kappa) {
    const double k2 = 1.0 / (2 * sigma * sigma);
    double total = 0;
    for (const Sample& s : samples) {
      const double c = std::cos(s.psi), sn = std::sin(s.psi);
      double sg = 0, sgg = 0, sgy = 0, sy = 0, syy = 0;
      for (int i = 0; i < s.n; ++i) {
        const double hf = c * s.h[i].x() + sn * s.h[i].y(), lf = c * s.l[i].x() + sn * s.l[i].y();
        const double g = std::exp(-hf * hf * k2) + kappa * std::sqrt(std::max(0.0, 1 - lf * lf));
        sg += g, sgg += g * g, sgy += g * s.y[i], sy += s.y[i], syy += s.y[i] * s.y[i];
      }
      const double nd = s.n, det = nd * sgg - sg * sg;
      const double A = det > 0 ? (nd * sgy - sg * sy) / det : 0.0, C = (sy - A * sg) / nd;
      total += (syy - A * sgy - C * sy) / (sy * sy / nd + 1e-9);
    }
    return total;
  };
  ConeModel best = cfg.cone;  // keeps max_tilt_rad
  double best_cost = 1e300;
  for (double sigma = 0.05; sigma <= 0.6; sigma += 0.005) {
    for (double kappa = 0; kappa <= 0.6; kappa += 0.025) {
      const double e = cost(sigma, kappa);
      if (e < best_cost) {
        best_cost = e;
        best.lobe_sigma_rad = sigma;
        best.diffuse_ratio = kappa;
      }
    }
  }
  return best;
}

}  // namespace cfrp::mapping
