#include "mapping/angle_lut.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <utility>

#include "geometry/validation.h"
#include "mapping/fibre_estimator.h"

namespace cfrp::mapping {
namespace {

constexpr double kPi = std::numbers::pi;

// x mod p in [0, p).
double wrap(double x, double p) {
  double r = std::fmod(x, p);
  if (r < 0) r += p;
  return r >= p ? 0.0 : r;
}

// Axial difference a − b wrapped to [−π/2, π/2).
double axial_signed(double a, double b) { return wrap(a - b + 0.5 * kPi, kPi) - 0.5 * kPi; }

}  // namespace

double AngleLut::bias(double psi_hat_rad) const {
  if (bias_rad.empty()) return 0.0;
  const auto k = static_cast<int>(bias_rad.size());
  const double x = wrap(psi_hat_rad, period_rad) / period_rad * k;
  const int i0 = std::min(k - 1, static_cast<int>(x));
  const int i1 = (i0 + 1) % k;
  const double t = x - i0;
  return (1 - t) * bias_rad[static_cast<std::size_t>(i0)] + t * bias_rad[static_cast<std::size_t>(i1)];
}

double AngleLut::correct(double psi_hat_rad) const { return wrap(psi_hat_rad - bias(psi_hat_rad), kPi); }

std::vector<std::string> AngleLut::validate() const {
  std::vector<std::string> e;
  const double ratio = kPi / period_rad;
  if (!std::isfinite(period_rad) || !(period_rad > 0) || ratio < 0.999 ||
      std::abs(ratio - std::round(ratio)) > 1e-6) {
    e.push_back("angle LUT period must divide pi (pi / period an integer >= 1)");
  }
  if (!bias_rad.empty() && bias_rad.size() < 4) e.push_back("angle LUT needs at least 4 samples");
  for (double b : bias_rad) {
    if (!std::isfinite(b) || !(std::abs(b) < 0.5 * period_rad)) {
      e.push_back("angle LUT biases must be finite and smaller than half the period");
      break;
    }
  }
  return e;
}

AngleLut build_angle_lut(std::span<const double> true_psi_rad, std::span<const double> est_psi_rad,
                         double period_rad, int bins) {
  if (true_psi_rad.size() != est_psi_rad.size()) {
    throw std::invalid_argument("build_angle_lut: one estimate per known angle");
  }
  if (bins < 4) throw std::invalid_argument("build_angle_lut: bins must be >= 4");
  if (!(period_rad > 0) || !std::isfinite(period_rad)) {
    throw std::invalid_argument("build_angle_lut: period must be > 0");
  }
  std::vector<std::pair<double, double>> m;  // (ψ̂ mod period, bias)
  for (std::size_t j = 0; j < true_psi_rad.size(); ++j) {
    if (!std::isfinite(true_psi_rad[j]) || !std::isfinite(est_psi_rad[j])) {
      throw std::invalid_argument("build_angle_lut: non-finite angle");
    }
    m.emplace_back(wrap(est_psi_rad[j], period_rad), axial_signed(est_psi_rad[j], true_psi_rad[j]));
  }
  std::sort(m.begin(), m.end());
  std::size_t distinct = m.empty() ? 0 : 1;
  for (std::size_t j = 1; j < m.size(); ++j) distinct += m[j].first - m[j - 1].first > 1e-4;
  if (distinct < 3) throw std::invalid_argument("build_angle_lut: needs >= 3 distinct phases");
  AngleLut lut;
  lut.period_rad = period_rad;
  lut.bias_rad.resize(static_cast<std::size_t>(bins));
  const std::size_t n = m.size();
  for (int k = 0; k < bins; ++k) {
    const double x = period_rad * k / bins;
    // The measurement pair around x (periodically): last with phase ≤ x, first with phase > x.
    std::size_t hi = 0;
    while (hi < n && m[hi].first <= x) ++hi;
    const std::size_t lo = hi == 0 ? n - 1 : hi - 1;
    const std::size_t up = hi == n ? 0 : hi;
    double x0 = m[lo].first, x1 = m[up].first;
    if (x0 > x) x0 -= period_rad;
    if (x1 <= x) x1 += period_rad;
    const double t = x1 > x0 ? (x - x0) / (x1 - x0) : 0.0;
    lut.bias_rad[static_cast<std::size_t>(k)] = (1 - t) * m[lo].second + t * m[up].second;
  }
  return lut;
}

double sensor_angle_offset(const RegisteredSet& set, std::size_t p) {
  const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
  Eigen::Vector3d t1, t2;
  tangent_basis(nrm, t1, t2);
  const Eigen::Vector3d x = set.T_part_camera[static_cast<std::size_t>(set.n / 2)].linear().col(0);
  return std::atan2(x.dot(t2), x.dot(t1));
}

void apply_angle_lut(const AngleLut& lut, const RegisteredSet& set, FibreMeasurements& m) {
  if (lut.empty()) return;
  const std::size_t np = m.valid.size();
  for (std::size_t p = 0; p < np; ++p) {
    if (!m.valid[p]) continue;
    const double delta = set.T_part_camera.empty() ? 0.0 : sensor_angle_offset(set, p);
    const double a = wrap(m.angle_rad[p] - lut.bias(m.angle_rad[p] - delta), kPi);
    const double th = m.tilt_rad.empty() ? 0.0 : m.tilt_rad[p];
    const Eigen::Vector3d nrm = set.normal[p].cast<double>().normalized();
    Eigen::Vector3d t1, t2;
    tangent_basis(nrm, t1, t2);
    m.angle_rad[p] = static_cast<float>(a);
    m.direction[p] =
        (std::cos(th) * (std::cos(a) * t1 + std::sin(a) * t2) + std::sin(th) * nrm).cast<float>();
  }
}

}  // namespace cfrp::mapping
