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

// Two tows side by side (0° left, 90° right) with a small per-pixel error: the gated average
// never mixes them, so no pixel next to the boundary ends up worse than its own population.
TEST(GatedAngleSmootherTest, DoesNotMixTowsAndAveragesWithinOne) {
  const int w = 12, h = 6;
  const std::size_t np = w * h;
  RegisteredSet set;
  set.width = w;
  set.height = h;
  set.normal.assign(np, Eigen::Vector3f::UnitZ());
  FibreMeasurements m;
  m.width = w;
  m.height = h;
  m.valid.assign(np, 1);
  m.angle_rad.resize(np);
  m.tilt_rad.resize(np);
  m.modulation.assign(np, 0.5f);
  m.direction.assign(np, Eigen::Vector3f::Zero());
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      const double err = 0.3 * kDeg * (((u + 2 * v) % 3) - 1);  // −0.3°, 0, +0.3°
      const double base = u < w / 2 ? 0.0 : kPi / 2;
      m.angle_rad[p] = static_cast<float>(std::fmod(base + err + kPi, kPi));
      // The same physical fibres: the 0° tow rises towards +X (an angle just below π is the
      // same axis reversed, so its tilt has the other sign), the 90° tow falls towards +Y.
      m.tilt_rad[p] = u < w / 2 ? (m.angle_rad[p] > kPi / 2 ? -0.05f : 0.05f) : -0.05f;
    }
  }
  m.valid[5] = 0;  // a rejected pixel stays rejected and is not used
  GatedAngleSmoother smoother({1, 20 * kDeg});
  smoother.apply(set, m);
  double worst = 0;
  for (int v = 1; v < h - 1; ++v) {
    for (int u = 1; u < w - 1; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (!m.valid[p]) continue;
      const double base = u < w / 2 ? 0.0 : kPi / 2;
      worst = std::max(worst, axial_difference_rad(m.angle_rad[p], base));
      // Tilt averaged with its sign handled across the 0/π wrap: the 3D direction keeps rising.
      EXPECT_NEAR(std::abs(m.tilt_rad[p]), 0.05f, 1e-5) << u;
      const Eigen::Vector3f& d = m.direction[p];
      EXPECT_NEAR(d.norm(), 1.0f, 1e-5);
      if (u < w / 2) {
        EXPECT_GT(d.z() * d.x(), 0.0f) << u << "," << v;
      } else {
        EXPECT_LT(d.z() * d.y(), 0.0f) << u << "," << v;
      }
    }
  }
  EXPECT_LT(worst, 0.3 * kDeg);  // averaging within a tow: below the largest input error
  EXPECT_EQ(m.valid[5], 0);
  EXPECT_THROW(GatedAngleSmoother({-1, 0.1}), std::invalid_argument);
  EXPECT_THROW(GatedAngleSmoother({1, 0}), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::mapping
