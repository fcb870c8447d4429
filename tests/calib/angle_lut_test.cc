// mapping/angle_lut.h: the bias table measured on a coupon and its removal.
#include "mapping/angle_lut.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

#include "mapping/fibre_estimator.h"

namespace cfrp::mapping {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180;

// A 45°-periodic estimator bias of a narrow lobe: ψ̂ = ψ + A sin(8ψ) (+ a small 2nd term).
double biased(double psi, double amp) { return psi + amp * std::sin(8 * psi) + 0.2 * amp * std::cos(16 * psi); }

TEST(AngleLutTest, RemovesAPeriodicBiasMeasuredAtKnownAngles) {
  const double amp = 2.0 * kDeg;
  // Coupon angles as the calibration picks them: phases spread over one period, all quadrants.
  std::vector<double> truth, est;
  for (int k = 0; k < 18; ++k) {
    const double psi = (kPi / 4) * (k + 0.5) / 18 + (kPi / 4) * (k % 4);
    truth.push_back(psi);
    est.push_back(std::fmod(biased(psi, amp), kPi));
  }
  const AngleLut lut = build_angle_lut(truth, est, kPi / 4, 24);
  EXPECT_TRUE(lut.validate().empty());
  double worst_before = 0, worst_after = 0;
  for (double d = 0; d < 180; d += 0.7) {
    const double psi = d * kDeg;
    const double e = std::fmod(biased(psi, amp) + kPi, kPi);
    worst_before = std::max(worst_before, axial_difference_rad(e, psi));
    worst_after = std::max(worst_after, axial_difference_rad(lut.correct(e), psi));
  }
  EXPECT_GT(worst_before, 1.9 * kDeg);
  EXPECT_LT(worst_after, 0.25 * kDeg) << "before " << worst_before / kDeg << " deg";
}

TEST(AngleLutTest, CorrectionWrapsAtZeroAndPi) {
  AngleLut lut;
  lut.period_rad = kPi / 4;
  lut.bias_rad.assign(8, 0.01);  // constant +0.01 rad
  const double c = lut.correct(0.005);
  EXPECT_NEAR(c, kPi - 0.005, 1e-9);
  EXPECT_GE(c, 0.0);
  EXPECT_LT(c, kPi);
  EXPECT_NEAR(lut.correct(kPi - 1e-12), kPi - 0.01, 1e-6);
  EXPECT_NEAR(AngleLut{}.correct(1.0), 1.0, 1e-12);  // empty: identity
}

TEST(AngleLutTest, InterpolatesPeriodically) {
  AngleLut lut;
  lut.period_rad = kPi / 4;
  lut.bias_rad = {0.0, 0.01, 0.02, 0.01};
  const double step = lut.period_rad / 4;
  EXPECT_NEAR(lut.bias(1.5 * step), 0.015, 1e-12);
  EXPECT_NEAR(lut.bias(3.5 * step), 0.005, 1e-12);          // between the last node and the first
  EXPECT_NEAR(lut.bias(1.5 * step + kPi / 4), 0.015, 1e-12);  // next period
  EXPECT_NEAR(lut.bias(1.5 * step - kPi / 2), 0.015, 1e-12);  // negative angles
}

TEST(AngleLutTest, ValidateAndBuildRejectNonsense) {
  AngleLut bad;
  bad.period_rad = 0.7;  // does not divide π
  bad.bias_rad = {0, 0, 0, 0};
  EXPECT_FALSE(bad.validate().empty());
  bad.period_rad = kPi / 4;
  bad.bias_rad = {0, 0, NAN, 0};
  EXPECT_FALSE(bad.validate().empty());
  bad.bias_rad = {0, 0};
  EXPECT_FALSE(bad.validate().empty());
  const std::vector<double> two = {0.1, 0.2}, three = {0.1, 0.2, 0.3};
  EXPECT_THROW(build_angle_lut(two, two, kPi / 4, 16), std::invalid_argument);   // 2 phases
  EXPECT_THROW(build_angle_lut(two, three, kPi / 4, 16), std::invalid_argument);  // sizes
  EXPECT_THROW(build_angle_lut(three, three, kPi / 4, 2), std::invalid_argument);  // bins
}

TEST(AngleLutTest, ApplyUpdatesAngleAndDirectionOfAcceptedPixelsOnly) {
  RegisteredSet set;
  set.width = 2;
  set.height = 1;
  set.normal = {Eigen::Vector3f::UnitZ(), Eigen::Vector3f::UnitZ()};
  FibreMeasurements m;
  m.valid = {1, 0};
  m.angle_rad = {0.5f, 0.5f};
  m.tilt_rad = {0.0f, 0.0f};
  m.direction = {Eigen::Vector3f::Zero(), Eigen::Vector3f::Zero()};
  AngleLut lut;
  lut.bias_rad.assign(8, 0.1);
  apply_angle_lut(lut, set, m);
  EXPECT_NEAR(m.angle_rad[0], 0.4f, 1e-6);
  EXPECT_NEAR(m.direction[0].x(), std::cos(0.4), 1e-6);  // t₁ = +X, t₂ = +Y on a +Z normal
  EXPECT_NEAR(m.direction[0].y(), std::sin(0.4), 1e-6);
  EXPECT_EQ(m.angle_rad[1], 0.5f);
  EXPECT_EQ(m.direction[1], Eigen::Vector3f::Zero());
}

}  // namespace
}  // namespace cfrp::mapping
