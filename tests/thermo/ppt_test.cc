// PPT phase (thermo/ppt.h) against the analytic frequency response of MODELS.md D, and the
// three methods against each other.
#include "thermo/ppt.h"

#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <functional>
#include <numbers>
#include <random>
#include <vector>

#include "sim/thermal_model.h"

namespace cfrp::thermo {
namespace {

constexpr double kZetaHalf = -1.4603545088095868;  // ζ(1/2)

double wrap(double a) { return std::remainder(a, 2.0 * std::numbers::pi); }

// One-row sequence: pixel u gets counts offset + gain[u] · T_u(t_k), rounded to 16 bit.
std::vector<cv::Mat> make_sequence(int n_frames, int width,
                                   const std::function<double(int u, int k)>& counts) {
  std::vector<cv::Mat> frames;
  for (int k = 0; k < n_frames; ++k) {
    cv::Mat f(2, width, CV_16UC1);
    for (int r = 0; r < 2; ++r) {
      for (int u = 0; u < width; ++u) {
        f.at<std::uint16_t>(r, u) = cv::saturate_cast<std::uint16_t>(std::lround(counts(u, k)));
      }
    }
    frames.push_back(f);
  }
  return frames;
}

// Flash on a skin over an isothermal interface (Γ = −1): the response decays exponentially, so
// the DFT of the sampled, truncated sequence is T̂(ω_n) up to the sampling of the 1/√t start,
// whose leading term is ζ(1/2)·√Δt·Q/(e√π) (Euler–Maclaurin for t^{-1/2}); frame k is at
// t = (k+1)Δt, a shift of e^{jωΔt}.
TEST(PptAnalytic, PulseOnIsothermalInterfaceMatchesFrequencyResponse) {
  const double dt = 0.005;
  const int n = 6000;  // 30 s, ≫ the decay time 4L²/(π²α) ≈ 1 s
  const std::vector<double> depths = {0.5e-3, 1.0e-3, 1.5e-3};
  const double q = 1000.0;  // Q/e = 1 K·s^½
  auto frames = make_sequence(n, static_cast<int>(depths.size()), [&](int u, int k) {
    sim::ThermalLayer layer{1000.0, 0.4e-6, depths[u], -1.0};
    return 1000.0 + 1000.0 * sim::pulse_response(layer, q, (k + 1) * dt);  // 1 mK per count
  });
  PptConfig config;
  config.frame_period_s = dt;
  config.num_frames = n;
  config.frequencies_hz = {0.1, 0.2, 0.5, 1.0, 2.0};
  const PptResult r = compute_ppt(frames, config);
  ASSERT_EQ(r.bins, (std::vector<int>{3, 6, 15, 30, 60}));
  for (std::size_t b = 0; b < r.bins.size(); ++b) {
    const double w = 2.0 * std::numbers::pi * r.frequencies_hz[b];
    for (std::size_t u = 0; u < depths.size(); ++u) {
      sim::ThermalLayer layer{1000.0, 0.4e-6, depths[u], -1.0};
      const std::complex<double> expected =
          std::polar(1.0, w * dt) *
          (sim::frequency_response(layer, q, w) +
           kZetaHalf * std::sqrt(dt) / std::sqrt(std::numbers::pi)) *
          1000.0;
      const double got = r.phase[b].at<float>(0, static_cast<int>(u));
      EXPECT_NEAR(wrap(got - std::arg(expected)), 0.0, 2e-3)
          << "f = " << r.frequencies_hz[b] << " Hz, L = " << depths[u];
      EXPECT_NEAR(r.amplitude[b].at<float>(0, static_cast<int>(u)) / std::abs(expected), 1.0, 5e-3);
    }
  }
}

// Periodic heating: the steady response to Q cos ωt is Re(T̂(ω) e^{jωt}); over an integer number
// of periods bin n sees exactly arg T̂ for any Γ and depth.
TEST(PptAnalytic, PeriodicSteadyStateGivesArgOfFrequencyResponse) {
  struct Case {
    double gamma, depth;
  };
  const std::vector<Case> cases = {
      {0.99, 0.5e-3}, {0.99, 1.5e-3}, {0.25, 1e-3}, {-0.5, 1e-3}, {0.6, 0.8e-3}};
  const double dt = 1.0 / 60.0;
  const int n = 1500;
  for (int bin : {1, 3, 10}) {
    const double w = 2.0 * std::numbers::pi * bin / (n * dt);
    std::vector<std::complex<double>> resp;
    for (const auto& c : cases) {
      resp.push_back(sim::frequency_response({1000.0, 0.4e-6, c.depth, c.gamma}, 8000.0, w));
    }
    auto frames = make_sequence(n, static_cast<int>(cases.size()), [&](int u, int k) {
      const auto a = resp[u] / std::abs(resp[u]);
      return 20000.0 + 5000.0 * std::real(a * std::polar(1.0, w * k * dt));
    });
    PptConfig config;
    config.frame_period_s = dt;
    config.num_frames = n;
    config.frequencies_hz = {bin / (n * dt)};
    for (PptMethod m : {PptMethod::kDirect, PptMethod::kGoertzel, PptMethod::kFft}) {
      config.method = m;
      const PptResult r = compute_ppt(frames, config);
      for (std::size_t u = 0; u < cases.size(); ++u) {
        EXPECT_NEAR(wrap(r.phase[0].at<float>(1, static_cast<int>(u)) - std::arg(resp[u])), 0.0,
                    1e-3)
            << to_string(m) << " bin " << bin << " Γ " << cases[u].gamma;
      }
    }
  }
}

// Deeper / more reflective interfaces lag more at 0.04 Hz: the sign convention the segmentation
// relies on (an air gap is more negative than glue).
TEST(PptAnalytic, AirGapLagsGlueAtLowFrequency) {
  const double w = 2.0 * std::numbers::pi * 0.04;
  const auto air = sim::frequency_response({1000.0, 0.4e-6, 1e-3, 0.99}, 8000.0, w);
  const auto glue = sim::frequency_response({1000.0, 0.4e-6, 1e-3, 0.25}, 8000.0, w);
  const auto semi = sim::frequency_response({1000.0, 0.4e-6, 1e-3, 0.0}, 8000.0, w);
  EXPECT_NEAR(std::arg(semi), -std::numbers::pi / 4, 1e-12);
  EXPECT_LT(std::arg(air), std::arg(glue) - 0.3);
  EXPECT_LT(std::arg(glue), std::arg(semi));
}

std::vector<cv::Mat> random_sequence(int n, int w, int h, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> tau(0.5, 8.0), amp(2000.0, 30000.0);
  std::normal_distribution<double> noise(0.0, 30.0);
  std::vector<double> taus(w * h), amps(w * h);
  for (int i = 0; i < w * h; ++i) {
    taus[i] = tau(rng);
    amps[i] = amp(rng);
  }
  std::vector<cv::Mat> frames;
  for (int k = 0; k < n; ++k) {
    cv::Mat f(h, w, CV_16UC1);
    for (int i = 0; i < w * h; ++i) {
      const double t = (k + 1) / 60.0;
      f.at<std::uint16_t>(i / w, i % w) = cv::saturate_cast<std::uint16_t>(
          3000.0 + amps[i] / std::sqrt(1.0 + t) * std::exp(-t / taus[i]) + noise(rng));
    }
    frames.push_back(f);
  }
  return frames;
}

TEST(Ppt, MethodsAgreeAndThreadsDoNotChangeTheResult) {
  auto frames = random_sequence(620, 13, 9, 7);
  PptConfig config;
  config.first_frame = 20;
  config.num_frames = 600;
  config.frequencies_hz = {0.1, 0.4, 2.0};
  config.threads = 1;
  const PptResult ref = compute_ppt(frames, config);
  for (int threads : {1, 2, 3}) {
    for (PptMethod m : {PptMethod::kDirect, PptMethod::kGoertzel, PptMethod::kFft}) {
      config.method = m;
      config.threads = threads;
      const PptResult r = compute_ppt(frames, config);
      ASSERT_EQ(r.bins, ref.bins);
      for (std::size_t b = 0; b < r.bins.size(); ++b) {
        double worst = 0;
        for (int i = 0; i < 13 * 9; ++i) {
          worst = std::max(worst, std::abs(wrap(r.phase[b].at<float>(i / 13, i % 13) -
                                                ref.phase[b].at<float>(i / 13, i % 13))));
        }
        EXPECT_LT(worst, 2e-5) << to_string(m) << " threads " << threads << " bin " << r.bins[b];
      }
    }
  }
}

TEST(Ppt, PhaseIgnoresGainAndOffsetAndUsesOnlyTheWindow) {
  auto frames = random_sequence(320, 8, 4, 3);
  std::vector<cv::Mat> scaled;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    cv::Mat s;
    frames[k].convertTo(s, CV_16UC1, 1.7, 900.0);
    // Frames outside the window are garbage: they must not matter.
    if (k < 10) s.setTo(65535);
    scaled.push_back(s);
  }
  PptConfig config;
  config.first_frame = 10;
  config.num_frames = 300;
  config.frequencies_hz = {0.2, 1.0};
  const PptResult a = compute_ppt(frames, config);
  const PptResult b = compute_ppt(scaled, config);
  for (std::size_t i = 0; i < a.bins.size(); ++i) {
    for (int p = 0; p < 32; ++p) {
      EXPECT_NEAR(wrap(a.phase[i].at<float>(p / 8, p % 8) - b.phase[i].at<float>(p / 8, p % 8)),
                  0.0, 2e-3);
    }
  }
}

TEST(Ppt, StreamingRejectsBadFramesAndCountsTheWindow) {
  PptConfig config;
  config.first_frame = 2;
  config.num_frames = 8;
  config.frame_period_s = 0.1;
  config.frequencies_hz = {1.25};
  PptAccumulator acc(config, 4, 3);
  EXPECT_FALSE(acc.add_frame(cv::Mat(3, 5, CV_16UC1, cv::Scalar(1))));
  EXPECT_FALSE(acc.add_frame(cv::Mat(3, 4, CV_8UC1, cv::Scalar(1))));
  EXPECT_EQ(acc.frames_seen(), 0);
  for (int k = 0; k < 12; ++k) {
    ASSERT_TRUE(acc.add_frame(cv::Mat(3, 4, CV_16UC1, cv::Scalar(100 + k))));
  }
  EXPECT_EQ(acc.frames_seen(), 12);
  EXPECT_EQ(acc.frames_used(), 8);
  EXPECT_TRUE(acc.complete());
  // A ramp's bin 1 of 8: F = Σ k e^{-jπk/4} = −4 + 4j·cot(π/8)... phase 1.963 rad (5π/8).
  const PptResult r = acc.result();
  EXPECT_NEAR(r.phase[0].at<float>(2, 3), 5 * std::numbers::pi / 8, 1e-4);
  acc.reset();
  EXPECT_EQ(acc.frames_seen(), 0);
  EXPECT_FALSE(acc.complete());
}

TEST(Ppt, ConfigValidationListsEveryProblem) {
  PptConfig c;
  c.frame_period_s = 0;
  c.first_frame = -1;
  c.num_frames = 2;
  c.threads = 0;
  EXPECT_EQ(c.validate().size(), 4u);
  PptConfig d;
  d.frequencies_hz = {0.001, 0.04, 40.0};  // below bin 1, bin 1, above Nyquist
  EXPECT_EQ(d.validate().size(), 2u);
  EXPECT_THROW(PptAccumulator(d, 4, 4), std::invalid_argument);
  PptConfig f;
  f.method = PptMethod::kFft;
  EXPECT_THROW(PptAccumulator(f, 4, 4), std::invalid_argument);
  std::vector<cv::Mat> few(10, cv::Mat(2, 2, CV_16UC1, cv::Scalar(0)));
  EXPECT_THROW(compute_ppt(few, PptConfig{}), std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::thermo
