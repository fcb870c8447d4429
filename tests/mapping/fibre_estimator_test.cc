#include "mapping/fibre_estimator.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

namespace cfrp::mapping {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Specular cone of an in-plane fibre at azimuth psi seen under half vectors of tangent
// magnitude s and azimuth phi (MODELS.md A), plus a diffuse floor.
float cone(double phi, double psi, double s, double sigma) {
  const double hf = s * std::cos(phi - psi);
  return static_cast<float>(200.0 + 2500.0 * std::exp(-hf * hf / (2 * sigma * sigma)));
}

TEST(FibreEstimatorTest, FitEqualsClosedFormForUniformAzimuths) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 4000);
  std::vector<float> phi(8), I(8);
  for (int i = 0; i < 8; ++i) phi[static_cast<std::size_t>(i)] = static_cast<float>(2 * kPi * i / 8);
  for (int trial = 0; trial < 50; ++trial) {
    for (auto& v : I) v = static_cast<float>(u(rng));
    const HarmonicFit a = fit_harmonics(I, phi), b = static_closed_form(I, phi);
    ASSERT_TRUE(a.ok);
    EXPECT_NEAR(a.a0, b.a0, 1e-3);
    EXPECT_NEAR(a.a2c, b.a2c, 1e-3);
    EXPECT_NEAR(a.a2s, b.a2s, 1e-3);
    EXPECT_NEAR(axial_difference_rad(a.angle_rad(), b.angle_rad()), 0.0, 1e-6);
  }
}

TEST(FibreEstimatorTest, RecoversFibreAngleFromNonUniformAzimuths) {
  // A sensor that turned by 40° during the set: azimuths are spread non-uniformly.
  std::vector<float> phi(8), I(8);
  for (int i = 0; i < 8; ++i) {
    phi[static_cast<std::size_t>(i)] = static_cast<float>(2 * kPi * i / 8 + 0.7 * i / 8.0 + 0.3);
  }
  for (double psi_deg = 0; psi_deg < 180; psi_deg += 7.5) {
    const double psi = psi_deg * kPi / 180;
    for (std::size_t i = 0; i < 8; ++i) I[i] = cone(phi[i], psi, 0.26, 0.3);
    const HarmonicFit f = fit_harmonics(I, phi);
    ASSERT_TRUE(f.ok);
    EXPECT_LT(axial_difference_rad(f.angle_rad(), psi) * 180 / kPi, 1.0) << psi_deg;
    EXPECT_GT(f.modulation(), 0.1);
    // The closed form that assumes uniform azimuths is biased by the same motion.
  }
}

TEST(FibreEstimatorTest, ClosedFormIsBiasedWhenAzimuthsAreNotUniform) {
  std::vector<float> phi(8), nominal(8), I(8);
  for (int i = 0; i < 8; ++i) {
    nominal[static_cast<std::size_t>(i)] = static_cast<float>(2 * kPi * i / 8);
    phi[static_cast<std::size_t>(i)] = static_cast<float>(2 * kPi * i / 8 + 0.6 * i / 8.0);
  }
  const double psi = 0.4;
  for (std::size_t i = 0; i < 8; ++i) I[i] = cone(phi[i], psi, 0.26, 0.3);
  const double fit_err = axial_difference_rad(fit_harmonics(I, phi).angle_rad(), psi);
  const double naive_err = axial_difference_rad(static_closed_form(I, nominal).angle_rad(), psi);
  EXPECT_LT(fit_err, 0.02);
  EXPECT_GT(naive_err, 0.1);
}

TEST(FibreEstimatorTest, IsotropicSurfaceHasNoModulation) {
  std::vector<float> phi(8), I(8, 900.0f);
  for (int i = 0; i < 8; ++i) phi[static_cast<std::size_t>(i)] = static_cast<float>(2 * kPi * i / 8);
  EXPECT_LT(fit_harmonics(I, phi).modulation(), 1e-6);
}

TEST(FibreEstimatorTest, DegenerateAzimuthsAreRejected) {
  std::vector<float> clustered(8, 0.5f), I(8, 100.0f);
  EXPECT_FALSE(fit_harmonics(I, clustered).ok);
  std::vector<float> four = {0.0f, 1.57f, 3.14f, 4.71f}, I4(4, 1.0f);
  EXPECT_FALSE(fit_harmonics(I4, four).ok);  // 4 LEDs: only cos 2ψ observable
  std::vector<float> mismatched(7, 0.0f);
  EXPECT_FALSE(fit_harmonics(I, mismatched).ok);
}

TEST(FibreEstimatorTest, TangentBasisIsOrthonormalAndFollowsPartX) {
  Eigen::Vector3d t1, t2;
  tangent_basis(Eigen::Vector3d::UnitZ(), t1, t2);
  EXPECT_NEAR((t1 - Eigen::Vector3d::UnitX()).norm(), 0, 1e-12);
  EXPECT_NEAR((t2 - Eigen::Vector3d::UnitY()).norm(), 0, 1e-12);
  for (const Eigen::Vector3d& n : {Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0.3, -0.4, 0.866).normalized(),
                                  Eigen::Vector3d(0, -1, 0)}) {
    tangent_basis(n, t1, t2);
    EXPECT_NEAR(t1.norm(), 1, 1e-12);
    EXPECT_NEAR(t2.norm(), 1, 1e-12);
    EXPECT_NEAR(t1.dot(n), 0, 1e-12);
    EXPECT_NEAR(t2.dot(n), 0, 1e-12);
    EXPECT_NEAR(t1.cross(t2).dot(n), 1, 1e-12);
  }
}

TEST(FibreEstimatorTest, AxialAnglesWrap) {
  EXPECT_NEAR(axial_difference_rad(0.01, kPi - 0.01), 0.02, 1e-12);
  EXPECT_NEAR(axial_difference_rad(kPi / 2, 0), kPi / 2, 1e-12);
  EXPECT_NEAR(xy_azimuth_deg({-1, 0, 0}), 0.0, 1e-12);
  EXPECT_NEAR(xy_azimuth_deg({1, -1, 0}), 135.0, 1e-12);
}

}  // namespace
}  // namespace cfrp::mapping
