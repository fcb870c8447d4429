#include "thermo/ppt.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <opencv2/core.hpp>
#include <semaphore>
#include <stdexcept>
#include <thread>

namespace cfrp::thermo {
namespace {

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& e : v) s += (s.empty() ? "" : "; ") + e;
  return s;
}

void throw_if_invalid(const PptConfig& c) {
  const auto errors = c.validate();
  if (!errors.empty()) throw std::invalid_argument("PptConfig: " + join(errors));
}

// Per-bin state of the direct method: Re/Im sums, and the twiddles cos/−sin(2πkn/N) of every k.
struct DirectBin {
  std::vector<float> re, im;
  std::vector<float> cos_k, msin_k;
};

// Goertzel state per pixel in double: s1 = s[k−1], s2 = s[k−2].
struct GoertzelBin {
  std::vector<double> s1, s2;
  double coeff = 0;  // 2 cos ω
  double omega = 0;
};

// Adds frame k (0-based inside the window) of rows [r0, r1) to the direct sums.
void accumulate_direct(const cv::Mat& frame, int k, int r0, int r1, std::vector<DirectBin>& bins) {
  const int w = frame.cols;
  for (auto& b : bins) {
    const float c = b.cos_k[k];
    const float s = b.msin_k[k];
    for (int r = r0; r < r1; ++r) {
      const std::uint16_t* __restrict src = frame.ptr<std::uint16_t>(r);
      float* __restrict re = b.re.data() + static_cast<std::size_t>(r) * w;
      float* __restrict im = b.im.data() + static_cast<std::size_t>(r) * w;
      for (int u = 0; u < w; ++u) {
        const float x = static_cast<float>(src[u]);
        re[u] += x * c;
        im[u] += x * s;
      }
    }
  }
}

void accumulate_goertzel(const cv::Mat& frame, int r0, int r1, std::vector<GoertzelBin>& bins) {
  const int w = frame.cols;
  for (auto& b : bins) {
    for (int r = r0; r < r1; ++r) {
      const std::uint16_t* src = frame.ptr<std::uint16_t>(r);
      double* s1 = b.s1.data() + static_cast<std::size_t>(r) * w;
      double* s2 = b.s2.data() + static_cast<std::size_t>(r) * w;
      for (int u = 0; u < w; ++u) {
        const double s = static_cast<double>(src[u]) + b.coeff * s1[u] - s2[u];
        s2[u] = s1[u];
        s1[u] = s;
      }
    }
  }
}

void fill_phase(const cv::Mat& re, const cv::Mat& im, double scale, cv::Mat& phase,
                cv::Mat& amplitude) {
  phase.create(re.size(), CV_32FC1);
  amplitude.create(re.size(), CV_32FC1);
  for (int r = 0; r < re.rows; ++r) {
    const float* pr = re.ptr<float>(r);
    const float* pi = im.ptr<float>(r);
    float* ph = phase.ptr<float>(r);
    float* am = amplitude.ptr<float>(r);
    for (int u = 0; u < re.cols; ++u) {
      ph[u] = std::atan2(pi[u], pr[u]);
      am[u] = static_cast<float>(scale * std::hypot(pr[u], pi[u]));
    }
  }
}

// Row ranges of `threads` nearly equal bands.
std::pair<int, int> band(int rows, int threads, int t) {
  return {rows * t / threads, rows * (t + 1) / threads};
}

}  // namespace

const char* to_string(PptMethod method) {
  switch (method) {
    case PptMethod::kDirect:
      return "direct";
    case PptMethod::kGoertzel:
      return "goertzel";
    case PptMethod::kFft:
      return "fft";
  }
  return "?";
}

PptMethod parse_ppt_method(const std::string& name) {
  if (name == "direct") return PptMethod::kDirect;
  if (name == "goertzel") return PptMethod::kGoertzel;
  if (name == "fft") return PptMethod::kFft;
  throw std::invalid_argument("unknown PPT method '" + name + "' (direct, goertzel, fft)");
}

std::vector<std::string> PptConfig::validate() const {
  std::vector<std::string> e;
  if (!(frame_period_s > 0) || !std::isfinite(frame_period_s)) {
    e.push_back("frame_period_s must be > 0");
  }
  if (first_frame < 0) e.push_back("first_frame must be >= 0");
  if (num_frames < 4) e.push_back("num_frames must be >= 4");
  if (threads < 1 || threads > 64) e.push_back("threads must be in 1..64");
  if (frequencies_hz.empty()) e.push_back("frequencies_hz must name at least one frequency");
  if (e.empty()) {
    const double df = 1.0 / (num_frames * frame_period_s);
    for (double f : frequencies_hz) {
      const double n = std::round(f / df);
      if (!std::isfinite(f) || n < 1 || 2 * n >= num_frames) {
        e.push_back("frequency " + std::to_string(f) + " Hz is outside the bins 1.." +
                    std::to_string((num_frames - 1) / 2) + " of N = " + std::to_string(num_frames) +
                    " frames at " + std::to_string(df) + " Hz per bin");
      }
    }
  }
  return e;
}

std::vector<int> PptConfig::bins() const {
  std::vector<int> b;
  const double df = 1.0 / (num_frames * frame_period_s);
  for (double f : frequencies_hz) b.push_back(static_cast<int>(std::lround(f / df)));
  return b;
}

// Worker pool: threads − 1 workers, each owning one band of rows; the caller does band 0.
struct PptAccumulator::Impl {
  PptConfig config;
  int width = 0, height = 0;
  std::vector<int> bins;
  std::vector<DirectBin> direct;
  std::vector<GoertzelBin> goertzel;

  struct Worker {
    std::binary_semaphore go{0}, done{0};
    std::thread thread;
  };
  std::vector<std::unique_ptr<Worker>> workers;
  const cv::Mat* frame = nullptr;
  int k = 0;
  bool stop = false;

  void process(int t) {
    const auto [r0, r1] = band(height, config.threads, t);
    if (config.method == PptMethod::kDirect) {
      accumulate_direct(*frame, k, r0, r1, direct);
    } else {
      accumulate_goertzel(*frame, r0, r1, goertzel);
    }
  }

  void start_workers() {
    for (int t = 1; t < config.threads; ++t) {
      auto w = std::make_unique<Worker>();
      Worker* wp = w.get();
      w->thread = std::thread([this, wp, t] {
        for (;;) {
          wp->go.acquire();
          if (stop) return;
          process(t);
          wp->done.release();
        }
      });
      workers.push_back(std::move(w));
    }
  }

  ~Impl() {
    stop = true;
    for (auto& w : workers) w->go.release();
    for (auto& w : workers) w->thread.join();
  }
};

PptAccumulator::PptAccumulator(const PptConfig& config, int width, int height)
    : impl_(std::make_unique<Impl>()) {
  throw_if_invalid(config);
  if (config.method == PptMethod::kFft) {
    throw std::invalid_argument(
        "PptAccumulator: the fft method needs the whole sequence "
        "(use compute_ppt)");
  }
  if (width <= 0 || height <= 0) {
    throw std::invalid_argument("PptAccumulator: image size must be positive");
  }
  Impl& m = *impl_;
  m.config = config;
  m.config.threads = std::min(config.threads, height);
  m.width = width;
  m.height = height;
  m.bins = config.bins();
  const std::size_t n_px = static_cast<std::size_t>(width) * height;
  const int n = config.num_frames;
  for (int b : m.bins) {
    if (config.method == PptMethod::kDirect) {
      DirectBin d;
      d.re.assign(n_px, 0.f);
      d.im.assign(n_px, 0.f);
      d.cos_k.resize(n);
      d.msin_k.resize(n);
      for (int k = 0; k < n; ++k) {
        // Reduce kn mod N exactly in integers before the float twiddle.
        const long long kn = (static_cast<long long>(k) * b) % n;
        const double a = 2.0 * std::numbers::pi * static_cast<double>(kn) / n;
        d.cos_k[k] = static_cast<float>(std::cos(a));
        d.msin_k[k] = static_cast<float>(-std::sin(a));
      }
      m.direct.push_back(std::move(d));
    } else {
      GoertzelBin g;
      g.s1.assign(n_px, 0.0);
      g.s2.assign(n_px, 0.0);
      g.omega = 2.0 * std::numbers::pi * b / n;
      g.coeff = 2.0 * std::cos(g.omega);
      m.goertzel.push_back(std::move(g));
    }
  }
  m.start_workers();
}

PptAccumulator::~PptAccumulator() = default;

bool PptAccumulator::add_frame(const cv::Mat& frame) {
  Impl& m = *impl_;
  if (frame.type() != CV_16UC1 || frame.cols != m.width || frame.rows != m.height) return false;
  const int k = frames_seen_ - m.config.first_frame;
  ++frames_seen_;
  if (k < 0 || k >= m.config.num_frames) return true;
  m.frame = &frame;
  m.k = k;
  for (auto& w : m.workers) w->go.release();
  m.process(0);
  for (auto& w : m.workers) w->done.acquire();
  m.frame = nullptr;
  ++frames_used_;
  return true;
}

bool PptAccumulator::complete() const { return frames_used_ == impl_->config.num_frames; }

PptResult PptAccumulator::result() const {
  const Impl& m = *impl_;
  PptResult r;
  r.bins = m.bins;
  const double dt = m.config.frame_period_s;
  for (std::size_t i = 0; i < m.bins.size(); ++i) {
    r.frequencies_hz.push_back(m.bins[i] / (m.config.num_frames * dt));
    cv::Mat re(m.height, m.width, CV_32FC1), im(m.height, m.width, CV_32FC1);
    if (m.config.method == PptMethod::kDirect) {
      std::copy(m.direct[i].re.begin(), m.direct[i].re.end(), re.ptr<float>());
      std::copy(m.direct[i].im.begin(), m.direct[i].im.end(), im.ptr<float>());
    } else {
      // After N samples: F = e^{jω}·s1 − s2 … referred to k = 0: y = s1 − e^{−jω} s2, then
      // F = e^{−jω(N−1)} · y (the Goertzel output is the DFT term aligned to the last sample).
      const GoertzelBin& g = m.goertzel[i];
      const int n = frames_used_;
      const double c = std::cos(g.omega), s = std::sin(g.omega);
      const double ph = -g.omega * (n - 1);
      const double cp = std::cos(ph), sp = std::sin(ph);
      float* pr = re.ptr<float>();
      float* pi = im.ptr<float>();
      for (std::size_t p = 0; p < g.s1.size(); ++p) {
        const double yr = g.s1[p] - c * g.s2[p];
        const double yi = s * g.s2[p];
        pr[p] = static_cast<float>(yr * cp - yi * sp);
        pi[p] = static_cast<float>(yr * sp + yi * cp);
      }
    }
    cv::Mat phase, amplitude;
    fill_phase(re, im, dt, phase, amplitude);
    r.phase.push_back(phase);
    r.amplitude.push_back(amplitude);
  }
  return r;
}

void PptAccumulator::reset() {
  for (auto& d : impl_->direct) {
    std::fill(d.re.begin(), d.re.end(), 0.f);
    std::fill(d.im.begin(), d.im.end(), 0.f);
  }
  for (auto& g : impl_->goertzel) {
    std::fill(g.s1.begin(), g.s1.end(), 0.0);
    std::fill(g.s2.begin(), g.s2.end(), 0.0);
  }
  frames_seen_ = frames_used_ = 0;
}

PptResult compute_ppt(std::span<const cv::Mat> frames, const PptConfig& config) {
  throw_if_invalid(config);
  if (frames.empty()) throw std::invalid_argument("compute_ppt: no frames");
  const cv::Size size = frames[0].size();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    if (frames[i].type() != CV_16UC1 || frames[i].size() != size) {
      throw std::invalid_argument("compute_ppt: frame " + std::to_string(i) +
                                  " is not CV_16UC1 of the first frame's size");
    }
  }
  const int need = config.first_frame + config.num_frames;
  if (static_cast<int>(frames.size()) < need) {
    throw std::invalid_argument("compute_ppt: " + std::to_string(frames.size()) +
                                " frames, need first_frame + num_frames = " + std::to_string(need));
  }
  if (config.method != PptMethod::kFft) {
    PptAccumulator acc(config, size.width, size.height);
    for (int k = 0; k < need; ++k) acc.add_frame(frames[k]);
    return acc.result();
  }
  // Full FFT per pixel: per row, an (width × N) float matrix of the pixels' series, cv::dft of
  // its rows; threads take bands of image rows.
  const std::vector<int> bins = config.bins();
  const int n = config.num_frames, w = size.width, h = size.height;
  std::vector<cv::Mat> re(bins.size()), im(bins.size());
  for (std::size_t b = 0; b < bins.size(); ++b) {
    re[b].create(h, w, CV_32FC1);
    im[b].create(h, w, CV_32FC1);
  }
  const int threads = std::min(config.threads, h);
  auto work = [&](int t) {
    const auto [r0, r1] = band(h, threads, t);
    cv::Mat series(w, n, CV_32FC1), spectrum;
    for (int r = r0; r < r1; ++r) {
      for (int k = 0; k < n; ++k) {
        const std::uint16_t* src = frames[config.first_frame + k].ptr<std::uint16_t>(r);
        for (int u = 0; u < w; ++u) series.at<float>(u, k) = static_cast<float>(src[u]);
      }
      cv::dft(series, spectrum, cv::DFT_ROWS | cv::DFT_COMPLEX_OUTPUT);
      for (std::size_t b = 0; b < bins.size(); ++b) {
        float* pr = re[b].ptr<float>(r);
        float* pi = im[b].ptr<float>(r);
        for (int u = 0; u < w; ++u) {
          const auto v = spectrum.at<cv::Vec2f>(u, bins[b]);
          pr[u] = v[0];
          pi[u] = v[1];
        }
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work, t);
  work(0);
  for (auto& th : pool) th.join();
  PptResult r;
  r.bins = bins;
  for (std::size_t b = 0; b < bins.size(); ++b) {
    r.frequencies_hz.push_back(bins[b] / (n * config.frame_period_s));
    cv::Mat phase, amplitude;
    fill_phase(re[b], im[b], config.frame_period_s, phase, amplitude);
    r.phase.push_back(phase);
    r.amplitude.push_back(amplitude);
  }
  return r;
}

int find_flash_frame(std::span<const cv::Mat> frames, double min_rise, int search_frames) {
  int best = -1;
  double best_rise = min_rise;
  double prev = 0;
  const int n = std::min<int>(search_frames, static_cast<int>(frames.size()));
  for (int i = 0; i < n; ++i) {
    const double m = cv::mean(frames[i])[0];
    if (i > 0 && m - prev > best_rise) {
      best_rise = m - prev;
      best = i;
    }
    prev = m;
  }
  return best;
}

}  // namespace cfrp::thermo
