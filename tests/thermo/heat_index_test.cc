// HeatIndexAccumulator (thermo/heat_index.h) on sequences of the 1D model of MODELS.md C.
#include "thermo/heat_index.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <vector>

namespace cfrp::thermo {
namespace {

// ΔT(t) = s / √t · (1 + 2 Σ Γⁿ exp(−n² L² / (α t))) in mK (1 count each).
double model_mk(double t, double s, double gamma, double depth_m) {
  constexpr double kAlpha = 0.4e-6;
  double g = 0;
  for (int k = 1; k <= 20; ++k) g += 2 * std::pow(gamma, k) * std::exp(-k * k * depth_m * depth_m / (kAlpha * t));
  return s / std::sqrt(t) * (1 + g);
}

// Four pixels in a row: air under 1 mm (Γ 0.98), glue under 1 mm (Γ 0.25), the same air pixel
// with half the flash energy × emissivity, and no interface; offsets 8000 + a fixed pattern.
struct Sequence {
  std::vector<cv::Mat> before, after;
};
Sequence make_sequence(int frames, double fps) {
  const double gamma[4] = {0.98, 0.25, 0.98, 0.0};
  const double scale[4] = {4000, 4000, 2000, 4000};
  const double offset[4] = {8000, 8013, 7990, 8005};
  Sequence s;
  for (int k = 0; k < 5; ++k) {
    cv::Mat f(1, 4, CV_16UC1);
    for (int u = 0; u < 4; ++u) f.at<std::uint16_t>(0, u) = static_cast<std::uint16_t>(offset[u]);
    s.before.push_back(f);
  }
  for (int k = 1; k <= frames; ++k) {
    cv::Mat f(1, 4, CV_16UC1);
    for (int u = 0; u < 4; ++u) {
      const double mk = model_mk(k / fps, scale[u], gamma[u], 1e-3);
      f.at<std::uint16_t>(0, u) = static_cast<std::uint16_t>(std::lround(offset[u] + mk));
    }
    s.after.push_back(f);
  }
  return s;
}

TEST(HeatIndex, AirReflectsMoreThanGlueAndTheFlashEnergyCancels) {
  const Sequence s = make_sequence(1500, 60);
  HeatIndexAccumulator acc(4, 1);
  for (const cv::Mat& f : s.before) ASSERT_TRUE(acc.add_baseline(f));
  for (const cv::Mat& f : s.after) ASSERT_TRUE(acc.add_frame(f));
  ASSERT_TRUE(acc.ready());
  const cv::Mat h = acc.result();
  ASSERT_EQ(h.type(), CV_32FC1);
  const float air = h.at<float>(0, 0), glue = h.at<float>(0, 1), air_dim = h.at<float>(0, 2),
              none = h.at<float>(0, 3);
  EXPECT_GT(air, glue + 0.05f);
  EXPECT_GT(glue, none);
  // Half the energy: the same index to the rounding of the counts.
  EXPECT_NEAR(air_dim, air, 2e-3f * air);
  // Without an interface: the mean of 1/√t over the sequence over its mean over frames 1–6.
  double sum = 0, sum_early = 0;
  for (int k = 1; k <= 1500; ++k) sum += 1 / std::sqrt(k / 60.0);
  for (int k = 1; k <= 6; ++k) sum_early += 1 / std::sqrt(k / 60.0);
  EXPECT_NEAR(none, (sum / 1500) / (sum_early / 6), 1e-3);
}

TEST(HeatIndex, NeedsABaselineAndRefusesFramesOfAnotherSize) {
  HeatIndexAccumulator acc(4, 1, 2);
  const cv::Mat f(1, 4, CV_16UC1, cv::Scalar(9000));
  EXPECT_FALSE(acc.add_frame(cv::Mat(1, 5, CV_16UC1, cv::Scalar(1))));
  EXPECT_FALSE(acc.add_baseline(cv::Mat(1, 4, CV_8UC1, cv::Scalar(1))));
  for (int k = 0; k < 3; ++k) EXPECT_TRUE(acc.add_frame(f));
  EXPECT_FALSE(acc.ready());  // no baseline
  EXPECT_TRUE(acc.result().empty());
  EXPECT_TRUE(acc.add_baseline(cv::Mat(1, 4, CV_16UC1, cv::Scalar(8000))));
  ASSERT_TRUE(acc.ready());
  EXPECT_FLOAT_EQ(acc.result().at<float>(0, 0), 1.0f);  // constant ΔT
  // A pixel the flash did not heat (early ΔT under a count): 0.
  acc.reset();
  EXPECT_EQ(acc.frames(), 0);
  acc.add_baseline(f);
  for (int k = 0; k < 3; ++k) acc.add_frame(f);
  EXPECT_FLOAT_EQ(acc.result().at<float>(0, 0), 0.0f);
  EXPECT_THROW(HeatIndexAccumulator(0, 1), std::invalid_argument);
  EXPECT_THROW(HeatIndexAccumulator(4, 1, 0), std::invalid_argument);
}

TEST(HeatIndex, TimeGatesTakeTheRatioOverTheirOwnFramesOnly) {
  // ΔT = 1000 counts in frames 1–4, 100 in 5–9, 10 after: the early mean (2 frames) is 1000.
  HeatIndexAccumulator acc(2, 1, 2);
  acc.set_gates({{1, 4}, {5, 9}, {10, 12}, {11, 30}});
  ASSERT_EQ(acc.gates().size(), 4u);
  acc.add_baseline(cv::Mat(1, 2, CV_16UC1, cv::Scalar(5000)));
  for (int k = 1; k <= 20; ++k) {
    const int dt = k <= 4 ? 1000 : k <= 9 ? 100 : 10;
    acc.add_frame(cv::Mat(1, 2, CV_16UC1, cv::Scalar(5000 + dt)));
  }
  const std::vector<cv::Mat> g = acc.gate_results();
  ASSERT_EQ(g.size(), 4u);
  EXPECT_FLOAT_EQ(g[0].at<float>(0, 1), 1.0f);
  EXPECT_FLOAT_EQ(g[1].at<float>(0, 0), 0.1f);
  EXPECT_FLOAT_EQ(g[2].at<float>(0, 1), 0.01f);
  EXPECT_TRUE(g[3].empty());  // frames 21–30 never came
  // reset() clears the gates' sums too.
  acc.reset();
  acc.add_baseline(cv::Mat(1, 2, CV_16UC1, cv::Scalar(5000)));
  for (int k = 1; k <= 12; ++k) acc.add_frame(cv::Mat(1, 2, CV_16UC1, cv::Scalar(5500)));
  EXPECT_FLOAT_EQ(acc.gate_results()[1].at<float>(0, 0), 1.0f);
}

}  // namespace
}  // namespace cfrp::thermo
