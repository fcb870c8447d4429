#include "mapping/fibre_mapping.h"

#include <cmath>
#include <stdexcept>

#include "mapping/fibre_estimator.h"

namespace cfrp::mapping {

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
  if (!(min_modulation >= 0)) e.push_back("min_modulation must be >= 0");
  if (smoothing_radius_px < 0 || smoothing_radius_px > 8) e.push_back("smoothing_radius_px must be in [0, 8]");
  return e;
}

void estimate_fibres(const RegisteredSet& set, const FibreEstimationConfig& cfg,
                     const SurfaceFilterConfig& filter, FibreMeasurements& out) {
  const auto errors = cfg.validate();
  if (!errors.empty()) {
    std::string msg = "invalid fibre estimation config:";
    for (const auto& e : errors) msg += "\n  " + e;
    throw std::invalid_argument(msg);
  }
  const int n = set.n, w = set.width, h = set.height;
  const std::size_t np = static_cast<std::size_t>(w) * h;
  for (int i = 0; i < n; ++i) {
    if (set.led[i] < 0 || set.led[i] >= static_cast<int>(cfg.led_positions_camera.size())) {
      throw std::invalid_argument("estimate_fibres: LED index out of range of the sensor model");
    }
  }
  out.width = w;
  out.height = h;
  out.valid.assign(np, 0);
  out.angle_rad.assign(np, 0.0f);
  out.direction.assign(np, Eigen::Vector3f::Zero());
  out.modulation.assign(np, 0.0f);
  out.inclination_rad.assign(np, 0.0f);
  out.distance_m.assign(np, 0.0f);
  out.registered = set.num_valid;
  out.accepted = out.rejected_dark = out.rejected_saturated = out.rejected_low_modulation = 0;
  out.rejected_ill_conditioned = out.rejected_inclination = out.rejected_distance = 0;

  // Light positions and camera centres per image, in the part frame.
  Eigen::Vector3d light[32], centre[32], axis[32];
  double inv_gain[32], falloff0[32];
  const int ref = n / 2;
  for (int i = 0; i < n; ++i) {
    const geometry::Pose3& T =
        cfg.kind == FibreEstimatorKind::kMotion ? set.T_part_camera[i] : set.T_part_camera[ref];
    const Eigen::Vector3d& P = cfg.led_positions_camera[static_cast<std::size_t>(set.led[i])];
    light[i] = T * P;
    centre[i] = T.translation();
    axis[i] = T.linear().col(2);
    inv_gain[i] = cfg.led_gains.empty() ? 1.0 : 1.0 / cfg.led_gains[static_cast<std::size_t>(set.led[i])];
    const Eigen::Vector3d d0 = Eigen::Vector3d(0, 0, cfg.standoff_m) - P;
    falloff0[i] = std::pow(d0.z() / d0.norm(), cfg.emission_exponent) / d0.squaredNorm();
  }
  const Eigen::Vector3d ref_centre = set.T_part_camera[ref].translation();
  const Eigen::Vector3d ref_axis = set.T_part_camera[ref].linear().col(2);

  // Pass 1: per-pixel model coefficients.
  auto& coef = out.scratch_coefficients;
  auto& fit_ok = out.scratch_fit_ok;
  coef.resize(np);
  fit_ok.assign(np, 0);
  float I[32];
  Eigen::Vector2f ht[32];
  for (std::size_t p = 0; p < np; ++p) {
    if (!set.valid[p]) continue;
    const Eigen::Vector3d X = set.point[p].cast<double>();
    Eigen::Vector3d nrm = set.normal[p].cast<double>();
    if (nrm.squaredNorm() < 1e-12) continue;
    nrm.normalize();
    Eigen::Vector3d t1, t2;
    tangent_basis(nrm, t1, t2);
    bool saturated = false;
    double sum = 0;
    for (int i = 0; i < n; ++i) {
      const float v = set.value(p, i);
      saturated = saturated || v >= cfg.saturation_dn;
      const Eigen::Vector3d to_led = light[i] - X;
      const double r2 = to_led.squaredNorm();
      const Eigen::Vector3d l = to_led / std::sqrt(r2);
      const double cos_e = std::max(1e-3, -axis[i].dot(l));
      const double falloff = std::pow(cos_e, cfg.emission_exponent) / r2 / falloff0[i];
      I[i] = static_cast<float>(v * inv_gain[i] / falloff);
      sum += v;
      const Eigen::Vector3d hv = (l + (centre[i] - X).normalized()).normalized();
      ht[i] = Eigen::Vector2f(static_cast<float>(hv.dot(t1)), static_cast<float>(hv.dot(t2)));
    }
    if (saturated) {
      ++out.rejected_saturated;
      continue;
    }
    if (sum / n < cfg.min_mean_dn) {
      ++out.rejected_dark;
      continue;
    }
    HalfVectorFit f;
    if (cfg.model == FibreModel::kHalfVector) {
      f = fit_half_vector_model({I, static_cast<std::size_t>(n)}, {ht, static_cast<std::size_t>(n)});
    } else {
      // Harmonic fit on the azimuths, mapped onto the same coefficient layout (|h_t|² = 1).
      float phi[32];
      for (int i = 0; i < n; ++i) phi[i] = std::atan2(ht[i].y(), ht[i].x());
      const HarmonicFit hf = fit_harmonics({I, static_cast<std::size_t>(n)}, {phi, static_cast<std::size_t>(n)});
      f.ok = hf.ok;
      f.c[0] = hf.a0;
      f.c[1] = hf.a1c;
      f.c[2] = hf.a1s;
      f.c[4] = hf.a2c;
      f.c[5] = hf.a2s;
      f.mean_ht2 = 1.0;
      f.mean_i = hf.a0;
    }
    if (!f.ok) {
      ++out.rejected_ill_conditioned;
      continue;
    }
    for (int k = 0; k < 6; ++k) coef[p][k] = static_cast<float>(f.c[k]);
    coef[p][6] = static_cast<float>(f.mean_ht2);
    coef[p][7] = static_cast<float>(f.mean_i);
    fit_ok[p] = 1;
  }

  // Pass 2: neighbourhood average of the coefficients (same tangent basis convention; the basis
  // turns slowly over a few pixels), angle, modulation, mapping and filters.
  const int r = cfg.smoothing_radius_px;
  const double max_incl = filter.max_inclination_deg * 3.14159265358979323846 / 180.0;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (!fit_ok[p]) continue;
      Eigen::Matrix<double, 8, 1> a = Eigen::Matrix<double, 8, 1>::Zero();
      int count = 0;
      for (int dv = -r; dv <= r; ++dv) {
        const int vv = v + dv;
        if (vv < 0 || vv >= h) continue;
        for (int du = -r; du <= r; ++du) {
          const int uu = u + du;
          if (uu < 0 || uu >= w) continue;
          const std::size_t q = static_cast<std::size_t>(vv) * w + uu;
          if (fit_ok[q]) {
            a += coef[q].cast<double>();
            ++count;
          }
        }
      }
      a /= count;
      HalfVectorFit f;
      for (int k = 0; k < 6; ++k) f.c[k] = a[k];
      f.mean_ht2 = a[6];
      f.mean_i = a[7];
      f.ok = true;
      const double m = f.modulation();
      if (m < cfg.min_modulation) {
        ++out.rejected_low_modulation;
        continue;
      }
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
      const double psi = f.angle_rad();
      out.valid[p] = 1;
      out.angle_rad[p] = static_cast<float>(psi);
      out.direction[p] = (std::cos(psi) * t1 + std::sin(psi) * t2).cast<float>();
      out.modulation[p] = static_cast<float>(m);
      out.inclination_rad[p] = static_cast<float>(incl);
      out.distance_m[p] = static_cast<float>(dist);
      ++out.accepted;
    }
  }
}

}  // namespace cfrp::mapping
