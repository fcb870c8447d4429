// 1D thermal response of a CFRP skin over an interface to a flash (MODELS.md C), and its
// analytic frequency response (MODELS.md D). SI units: Q in J/m², e in W·s^½/(m²·K), α in m²/s,
// L in m, t in s, ω in rad/s; temperatures in K above ambient.
//
//   Dirac flash, interface at depth L with reflection coefficient Γ = (e₁ − e₂)/(e₁ + e₂):
//     T(t) = Q / (e √(π t)) · [1 + 2 Σ_{n≥1} Γⁿ exp(−n² L² / (α t))]
//   frequency response (Fourier transform of T):
//     T̂(ω) = Q / (e √(jω)) · (1 + Γ e^{−2kL}) / (1 − Γ e^{−2kL}),  k = (1 + j) / μ,
//     μ = √(2α/ω) = √(α/(π f))
//   Γ = −1 (isothermal interface) gives T̂ = Q/(e√(jω)) · tanh(kL) and a T(t) that decays
//   exponentially, so a truncated sampled sequence of it has a DFT close to T̂ (the analytic
//   check of the PPT code uses it).
//
// Thread-safe free functions (pure).
#pragma once

#include <complex>

namespace cfrp::sim {

struct ThermalLayer {
  double effusivity = 1000.0;        // e of the skin, W·s^½/(m²·K)
  double diffusivity_m2_s = 0.4e-6;  // α through the thickness
  double depth_m = 1e-3;             // L, depth of the interface
  double gamma = 0.0;                // Γ of the interface, |Γ| ≤ 1
};

// Reflection coefficient of the interface between materials of effusivity e1 (top) and e2.
double reflection_coefficient(double e1, double e2);

// The bracket 1 + 2 Σ Γⁿ exp(−n² L²/(α t)) (t > 0), summed until the terms are < 1e-9.
double interface_factor(const ThermalLayer& layer, double t_s);

// T(t) of a Dirac flash of absorbed energy Q (t > 0).
double pulse_response(const ThermalLayer& layer, double q_j_m2, double t_s);

// The base term of a square flash of duration τ (τ = 0: Dirac), 1/√(π t) averaged over the
// pulse: 2(√t − √(t−τ)) / (τ √π) for t ≥ τ (and 2√t/(τ√π) during the pulse).
double flash_base_factor(double t_s, double duration_s);

// T̂(ω) for ω > 0.
std::complex<double> frequency_response(const ThermalLayer& layer, double q_j_m2,
                                        double omega_rad_s);

// Thermal diffusion length μ = √(α/(π f)) and the blind-frequency depth z ≈ 1.82 μ.
double diffusion_length_m(double diffusivity_m2_s, double f_hz);

}  // namespace cfrp::sim
