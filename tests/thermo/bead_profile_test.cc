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

double pdf(double u) { return std::exp(-0.5 * u * u) / std::sqrt(2.0 * M_PI); }

// Samples at n = n_first … n_first + count − 1 of r0 + r1 n − [D B(n) + D1 T(n)] + noise: a band
// whose depth is D + D1 · n, blurred (B = Φ((n−a)/σ) − Φ((n−b)/σ), T = n B + σ (φ((n−a)/σ) −
// φ((n−b)/σ))).
std::vector<float> band(double n_first, int count, double a, double b, double depth, double sigma,
                        double r0, double r1, double noise, unsigned seed, double depth_slope = 0) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> nd(0.0, noise);
  std::vector<float> h;
  for (int i = 0; i < count; ++i) {
    const double n = n_first + i;
    const double ua = (n - a) / sigma, ub = (n - b) / sigma;
    const double blurred = cdf(ua) - cdf(ub);
    const double tilt = n * blurred + sigma * (pdf(ua) - pdf(ub));
    h.push_back(static_cast<float>(r0 + r1 * n - depth * blurred - depth_slope * tilt + nd(rng)));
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
    // One chord at a signal-to-noise ratio of 30: the width trades against the blur, the centre
    // against the depth's slope.
    EXPECT_NEAR(f.a, a, 1.5) << "seed " << seed;
    EXPECT_NEAR(f.b, b, 1.5) << "seed " << seed;
    EXPECT_NEAR(f.b + f.a, 0.0, 1.5) << "seed " << seed;
    width_sum += f.b - f.a;
  }
  // Over the chords of a stretch, the fit's width is unbiased; the half level of the observed
  // floor comes out wider.
  EXPECT_NEAR(width_sum / kDraws, b - a, 0.3);
  EXPECT_GT(half_level_width(band(-22, 45, a, b, 0.06, sigma, 1.0, 0.0, 0.0, 1)), b - a + 0.8);
}

TEST(BeadProfile, FollowsADepthThatChangesAcrossTheBand) {
  // The skin over the bead thickens across it: the depth is 20 % more at one edge than at the
  // centre and 20 % less at the other. A band of one depth fitted to it takes its edges 0.5 px
  // towards the deeper side (measured: a −5.87, b +6.92 at σ = 4).
  const double a = -6.5, b = 6.5, sigma = 4.0, depth = 0.06, slope = 0.2 * depth / 6.5;
  const BandFit exact = fit_blurred_band(band(-22, 45, a, b, depth, sigma, 1.0, 5e-4, 0.0, 1, slope),
                                         -22, -8.5, 8.5, 2.0);
  ASSERT_TRUE(exact.ok);
  EXPECT_NEAR(exact.a, a, 0.05);
  EXPECT_NEAR(exact.b, b, 0.05);
  EXPECT_NEAR(exact.depth_slope, slope, 0.05 * slope);
  // With noise (signal-to-noise 30), over 20 chords: the centre and the width unbiased.
  double centre_sum = 0, width_sum = 0;
  constexpr int kDraws = 20;
  for (unsigned seed = 1; seed <= kDraws; ++seed) {
    const BandFit f = fit_blurred_band(band(-22, 45, a, b, depth, sigma, 1.0, 5e-4, 0.002, seed, slope),
                                       -22, -8.5, 8.5, 2.0);
    ASSERT_TRUE(f.ok) << "seed " << seed;
    centre_sum += 0.5 * (f.a + f.b);
    width_sum += f.b - f.a;
  }
  EXPECT_NEAR(centre_sum / kDraws, 0.0, 0.2);
  EXPECT_NEAR(width_sum / kDraws, b - a, 0.3);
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
