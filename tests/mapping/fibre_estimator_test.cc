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

// Half vectors and light directions in the tangent frame of a flat point seen at the corner of
// an 800×400 image (view 24° off the normal): 8 LEDs on a 86.6 mm ring, 0.15 m above.
void corner_geometry(std::vector<Eigen::Vector3f>& h, std::vector<Eigen::Vector3f>& l) {
  const Eigen::Vector3d camera(0.06, 0.03, 0.15), X(0, 0, 0);
  h.clear();
  l.clear();
  for (int i = 0; i < 8; ++i) {
    const double a = 2 * kPi * i / 8;
    const Eigen::Vector3d led = camera + 0.0866 * Eigen::Vector3d(std::cos(a), std::sin(a), 0);
    const Eigen::Vector3d li = (led - X).normalized(), v = (camera - X).normalized();
    l.push_back(li.cast<float>());
    h.push_back((li + v).normalized().cast<float>());
  }
}

std::vector<float> cone_samples(const std::vector<Eigen::Vector3f>& h,
                                const std::vector<Eigen::Vector3f>& l, double psi, double sigma,
                                double kappa) {
  std::vector<float> y;
  const Eigen::Vector3d f(std::cos(psi), std::sin(psi), 0);
  for (std::size_t i = 0; i < h.size(); ++i) {
    const double hf = h[i].cast<double>().dot(f), lf = l[i].cast<double>().dot(f);
    y.push_back(static_cast<float>(
        50 + 2000 * (std::exp(-hf * hf / (2 * sigma * sigma)) + kappa * std::sqrt(1 - lf * lf))));
  }
  return y;
}

TEST(FibreEstimatorTest, ConeFitHoldsAtTiltedViewsWhereTheHarmonicFitFails) {
  std::vector<Eigen::Vector3f> h, l;
  corner_geometry(h, l);
  std::vector<float> phi;
  std::vector<Eigen::Vector2f> ht;
  for (const auto& v : h) {
    phi.push_back(std::atan2(v.y(), v.x()));
    ht.emplace_back(v.x(), v.y());
  }
  double worst_harmonic = 0, worst_half_vector = 0;
  for (double psi_deg = 0; psi_deg < 180; psi_deg += 7.5) {
    const double psi = psi_deg * kPi / 180;
    const std::vector<float> y = cone_samples(h, l, psi, 0.2, 0.2);
    double mean = 0;
    for (float v : y) mean += v / static_cast<double>(y.size());
    // (kGaussNewton, started from the harmonic estimate, is not exact at this oblique view: the
    // reason it is not the default.)
    for (const ConeSolver solver : {ConeSolver::kGridGaussNewton, ConeSolver::kGridSearch}) {
      ConeModel model{0.2, 0.2};
      model.solver = solver;
      const ConeFit f = fit_cone_model(y, h, l, model);
      ASSERT_TRUE(f.ok) << psi_deg << " " << to_string(solver);
      EXPECT_LT(axial_difference_rad(f.psi_rad, psi) * 180 / kPi, 0.02) << psi_deg << " " << to_string(solver);
      EXPECT_GT(f.modulation, 0.2);
      // Exact samples: the double-precision grid fits them to rounding; the float solver to its
      // precision (≈ √ε_float of the mean; the residual is a relative rejection test,
      // max_residual = 0.03).
      if (solver == ConeSolver::kGridSearch) {
        EXPECT_LT(f.rms_residual, 0.1);
      } else {
        EXPECT_LT(f.rms_residual / mean, 2e-3) << psi_deg << " " << to_string(solver);
      }
    }
    worst_harmonic = std::max(worst_harmonic, axial_difference_rad(fit_harmonics(y, phi).angle_rad(), psi));
    worst_half_vector = std::max(worst_half_vector,
                                 axial_difference_rad(fit_half_vector_model(y, ht).angle_rad(), psi));
  }
  // The linear models' small-lobe and uniform-azimuth assumptions break here (the root cause of
  // the large corner errors they showed in `eval fibre`).
  EXPECT_GT(worst_harmonic * 180 / kPi, 5.0);
  EXPECT_GT(worst_half_vector * 180 / kPi, 2.0);
}

TEST(FibreEstimatorTest, ConeFitIsExactWithTheCalibratedLobeAndDegradesGracefullyWithout) {
  // Head-on, uniform azimuths. A lobe width 50 % off leaves a 45°-periodic bias of a few tenths
  // of a degree (the reason for the coupon calibration of σ).
  std::vector<Eigen::Vector3f> h, l;
  for (int i = 0; i < 8; ++i) {
    const double a = 2 * kPi * i / 8;
    const Eigen::Vector3d li(0.5 * std::cos(a), 0.5 * std::sin(a), 0.866);
    l.push_back(li.cast<float>());
    h.push_back((li + Eigen::Vector3d::UnitZ()).normalized().cast<float>());
  }
  for (double psi_deg : {3.0, 40.0, 91.0, 150.0}) {
    const double psi = psi_deg * kPi / 180;
    const std::vector<float> y = cone_samples(h, l, psi, 0.2, 0.2);
    const ConeFit exact = fit_cone_model(y, h, l, ConeModel{0.2, 0.2});
    const ConeFit off = fit_cone_model(y, h, l, ConeModel{0.3, 0.1});
    ASSERT_TRUE(exact.ok && off.ok);
    EXPECT_LT(axial_difference_rad(exact.psi_rad, psi) * 180 / kPi, 0.02) << psi_deg;
    EXPECT_LT(axial_difference_rad(off.psi_rad, psi) * 180 / kPi, 0.5) << psi_deg;
  }
}

TEST(FibreEstimatorTest, ConeFitSeesNoFibreOnAnIsotropicSurface) {
  std::vector<Eigen::Vector3f> h, l;
  corner_geometry(h, l);
  const std::vector<float> flat(8, 700.0f);
  const ConeFit f = fit_cone_model(flat, h, l, ConeModel{});
  EXPECT_TRUE(!f.ok || f.modulation < 1e-3);
  const std::vector<float> few(3, 1.0f);
  EXPECT_FALSE(fit_cone_model(few, std::span(h).first(3), std::span(l).first(3), ConeModel{}).ok);
}

// Samples of a fibre tilted out of the tangent plane by theta (weave crimp).
std::vector<float> tilted_samples(const std::vector<Eigen::Vector3f>& h,
                                  const std::vector<Eigen::Vector3f>& l, double psi, double theta,
                                  double sigma, double kappa) {
  std::vector<float> y;
  const Eigen::Vector3d f(std::cos(theta) * std::cos(psi), std::cos(theta) * std::sin(psi), std::sin(theta));
  for (std::size_t i = 0; i < h.size(); ++i) {
    const double hf = h[i].cast<double>().dot(f), lf = l[i].cast<double>().dot(f);
    y.push_back(static_cast<float>(
        50 + 2000 * (std::exp(-hf * hf / (2 * sigma * sigma)) + kappa * std::sqrt(1 - lf * lf))));
  }
  return y;
}

TEST(FibreEstimatorTest, ConeFitRecoversCrimpTiltAndTheInPlaneFitDoesNot) {
  std::vector<Eigen::Vector3f> head_h, head_l, corner_h, corner_l;
  for (int i = 0; i < 8; ++i) {
    const double a = 2 * kPi * i / 8;
    const Eigen::Vector3d li(0.5 * std::cos(a), 0.5 * std::sin(a), 0.866);
    head_l.push_back(li.cast<float>());
    head_h.push_back((li + Eigen::Vector3d::UnitZ()).normalized().cast<float>());
  }
  corner_geometry(corner_h, corner_l);
  double worst_in_plane = 0;
  for (const auto* g : {&head_h, &corner_h}) {
    const auto& h = *g;
    const auto& l = g == &head_h ? head_l : corner_l;
    for (double theta_deg : {-6.0, -4.0, -1.5, 2.0, 4.0, 6.0}) {
      for (double psi_deg = 2.5; psi_deg < 180; psi_deg += 17.5) {
        const double psi = psi_deg * kPi / 180, theta = theta_deg * kPi / 180;
        const std::vector<float> y = tilted_samples(h, l, psi, theta, 0.2, 0.2);
        const ConeFit f = fit_cone_model(y, h, l, ConeModel{0.2, 0.2, 8 * kPi / 180});
        ASSERT_TRUE(f.ok);
        EXPECT_LT(axial_difference_rad(f.psi_rad, psi) * 180 / kPi, 0.1) << psi_deg << " " << theta_deg;
        EXPECT_NEAR(f.tilt_rad * 180 / kPi, theta_deg, 0.1) << psi_deg << " " << theta_deg;
        EXPECT_LT(f.rms_residual, 2.0) << psi_deg << " " << theta_deg;
        const ConeFit in_plane = fit_cone_model(y, h, l, ConeModel{0.2, 0.2, 0.0});
        ASSERT_TRUE(in_plane.ok);
        EXPECT_EQ(in_plane.tilt_rad, 0.0);
        worst_in_plane = std::max(worst_in_plane, axial_difference_rad(in_plane.psi_rad, psi));
      }
    }
  }
  // The in-plane model cannot fit a crimped tow: biased angles (and large residuals, which is
  // why the residual test used to reject most weave pixels).
  EXPECT_GT(worst_in_plane * 180 / kPi, 0.5);
}

TEST(FibreEstimatorTest, AxialAnglesWrap) {
  EXPECT_NEAR(axial_difference_rad(0.01, kPi - 0.01), 0.02, 1e-12);
  EXPECT_NEAR(axial_difference_rad(kPi / 2, 0), kPi / 2, 1e-12);
  EXPECT_NEAR(xy_azimuth_deg({-1, 0, 0}), 0.0, 1e-12);
  EXPECT_NEAR(xy_azimuth_deg({1, -1, 0}), 135.0, 1e-12);
}

}  // namespace
}  // namespace cfrp::mapping
