// thermo::fit_blurred_band (thermo/bead_profile.h): the edges of a blurred band across a bead.
#include "thermo/bead_profile.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

namespace cfrp::thermo {
namespace {

double cdf(double u) { return 0.5 * std::erfc(-u / std::sqrt(2.0)); }

// Samples at n = n_first … n_first + count − 1 of r0 + r1 n − D [Φ((n−a)/σ) − Φ((n−b)/σ)] + noise.
std::vector<float> band(double n_first, int count, double a, double b, double depth, double sigma,
                        double r0, double r1, double noise, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> nd(0.0, noise);
  std::vector<float> h;
  for (int i = 0; i < count; ++i) {
    const double n = n_first + i;
    h.push_back(static_cast<float>(r0 + r1 * n - depth * (cdf((n - a) / sigma) - cdf((n - b) / sigma)) +
                                   nd(rng)));
  }
  return h;
}

// The half level between the profile's lowest sample and the mean of its two ends: the width
// between its crossings (linear interpolation between the samples).
double half_level_width(const std::vector<float>& h) {
  const float floor_v = *std::min_element(h.begin(), h.end());
  const double level = 0.5 * (floor_v + 0.5 * (h.front() + h.back()));
  std::vector<double> crossings;
  for (std::size_t i = 0; i + 1 < h.size(); ++i) {
    if ((h[i] - level) * (h[i + 1] - level) < 0) {
      crossings.push_back(static_cast<double>(i) + (h[i] - level) / (h[i] - h[i + 1]));
    }
  }
  return crossings.size() == 2 ? crossings[1] - crossings[0] : 0.0;
}

TEST(BeadProfile, FindsTheEdgesOfABandWhoseFloorTheBlurDoesNotReach) {
  // 13 px wide, σ = 4 px: the floor reaches 2Φ(1.6) − 1 = 0.89 of the depth.
  const double a = -6.5, b = 6.5, sigma = 4.0;
  double width_sum = 0;
  constexpr int kDraws = 20;
  for (unsigned seed = 1; seed <= kDraws; ++seed) {
    const std::vector<float> h = band(-22, 45, a, b, 0.06, sigma, 1.0, 0.0, 0.002, seed);
    const BandFit f = fit_blurred_band(h, -22, -8.5, 8.5, 2.0);
    ASSERT_TRUE(f.ok) << "seed " << seed;
    // One chord at a signal-to-noise ratio of 30: the width trades against the blur.
    EXPECT_NEAR(f.a, a, 1.2) << "seed " << seed;
    EXPECT_NEAR(f.b, b, 1.2) << "seed " << seed;
    EXPECT_NEAR(f.b + f.a, 0.0, 0.7) << "seed " << seed;
    width_sum += f.b - f.a;
  }
  // Over the chords of a stretch, the fit's width is unbiased; the half level of the observed
  // floor comes out wider.
  EXPECT_NEAR(width_sum / kDraws, b - a, 0.3);
  EXPECT_GT(half_level_width(band(-22, 45, a, b, 0.06, sigma, 1.0, 0.0, 0.0, 1)), b - a + 0.8);
}

TEST(BeadProfile, TakesTheTwoRimsApartByTheBackgroundSlope) {
  // The rims differ by 0.04 over the chord (the flange's outer part and the body).
  const std::vector<float> h = band(-20, 41, -4.0, 9.0, 0.08, 2.5, 1.0, 0.001, 0.001, 7);
  const BandFit f = fit_blurred_band(h, -20, -6.0, 11.0, 2.0);
  ASSERT_TRUE(f.ok);
  EXPECT_NEAR(f.a, -4.0, 0.3);
  EXPECT_NEAR(f.b, 9.0, 0.3);
  EXPECT_NEAR(f.r1, 0.001, 3e-4);
}

TEST(BeadProfile, RefusesAProfileWithoutABandAndTooFewSamples) {
  const std::vector<float> flat = band(-20, 41, -4.0, 4.0, 0.0, 2.0, 1.0, 0.0, 0.002, 3);
  EXPECT_FALSE(fit_blurred_band(flat, -20, -4.0, 4.0, 2.0).ok);
  const std::vector<float> few = band(-3, 6, -1.0, 1.0, 0.1, 1.0, 1.0, 0.0, 0.0, 3);
  EXPECT_FALSE(fit_blurred_band(few, -3, -1.0, 1.0, 1.0).ok);
  // A band running out of the samples has no second edge to fit.
  const std::vector<float> cut = band(-20, 25, -4.0, 30.0, 0.1, 2.0, 1.0, 0.0, 0.001, 3);
  EXPECT_FALSE(fit_blurred_band(cut, -20, -4.0, 4.0, 2.0).ok);
}

}  // namespace
}  // namespace cfrp::thermo
