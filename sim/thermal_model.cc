#include "sim/thermal_model.h"

#include <cmath>
#include <numbers>

namespace cfrp::sim {

double reflection_coefficient(double e1, double e2) { return (e1 - e2) / (e1 + e2); }

double interface_factor(const ThermalLayer& layer, double t_s) {
  const double a = layer.depth_m * layer.depth_m / (layer.diffusivity_m2_s * t_s);
  double sum = 1.0;
  double gn = 1.0;
  for (int n = 1; n < 10000; ++n) {
    gn *= layer.gamma;
    const double term = 2.0 * gn * std::exp(-static_cast<double>(n) * n * a);
    sum += term;
    if (std::abs(term) < 1e-9 && (std::abs(gn) < 1e-9 || n * n * a > 25.0)) break;
  }
  return sum;
}

double pulse_response(const ThermalLayer& layer, double q_j_m2, double t_s) {
  return q_j_m2 / (layer.effusivity * std::sqrt(std::numbers::pi * t_s)) *
         interface_factor(layer, t_s);
}

double flash_base_factor(double t_s, double duration_s) {
  if (duration_s <= 0) return 1.0 / std::sqrt(std::numbers::pi * t_s);
  const double k = 2.0 / (duration_s * std::sqrt(std::numbers::pi));
  if (t_s <= duration_s) return k * std::sqrt(t_s);
  return k * (std::sqrt(t_s) - std::sqrt(t_s - duration_s));
}

std::complex<double> frequency_response(const ThermalLayer& layer, double q_j_m2,
                                        double omega_rad_s) {
  using C = std::complex<double>;
  const double mu = std::sqrt(2.0 * layer.diffusivity_m2_s / omega_rad_s);
  const C k = C(1.0, 1.0) / mu;
  const C r = layer.gamma * std::exp(-2.0 * k * layer.depth_m);
  return q_j_m2 / (layer.effusivity * std::sqrt(C(0.0, omega_rad_s))) * (1.0 + r) / (1.0 - r);
}

double diffusion_length_m(double diffusivity_m2_s, double f_hz) {
  return std::sqrt(diffusivity_m2_s / (std::numbers::pi * f_hz));
}

}  // namespace cfrp::sim
