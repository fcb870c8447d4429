#include "thermo/heat_index.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace cfrp::thermo {

std::vector<TimeGate> log_spaced_gates(double first_s, double ratio, int count, double dt_s) {
  std::vector<TimeGate> gates;
  if (count < 1 || !(first_s > 0) || !(ratio > 1) || !(dt_s > 0)) return gates;
  double t0 = first_s;
  int next = 1;
  for (int i = 0; i < count; ++i) {
    const double t1 = t0 * ratio;
    TimeGate g;
    g.first = std::max(next, static_cast<int>(std::lround(t0 / dt_s)));
    g.last = std::max(g.first, static_cast<int>(std::lround(t1 / dt_s)) - 1);
    gates.push_back(g);
    next = g.last + 1;
    t0 = t1;
  }
  return gates;
}

std::vector<double> mean_times_s(const std::vector<TimeGate>& gates, double dt_s) {
  std::vector<double> t;
  for (const TimeGate& g : gates) t.push_back(0.5 * (g.first + g.last) * dt_s);
  return t;
}

HeatIndexAccumulator::HeatIndexAccumulator(int width, int height, int early_frames)
    : width_(width), height_(height), early_frames_(early_frames) {
  if (width < 1 || height < 1) throw std::invalid_argument("HeatIndexAccumulator: bad image size");
  if (early_frames < 1) {
    throw std::invalid_argument("HeatIndexAccumulator: early_frames must be ≥ 1");
  }
  baseline_ = cv::Mat::zeros(height, width, CV_64FC1);
  early_ = baseline_.clone();
  total_ = baseline_.clone();
}

bool HeatIndexAccumulator::add_baseline(const cv::Mat& frame) {
  if (frame.type() != CV_16UC1 || frame.cols != width_ || frame.rows != height_) return false;
  cv::accumulate(frame, baseline_);
  ++baseline_frames_;
  return true;
}

bool HeatIndexAccumulator::add_frame(const cv::Mat& frame) {
  if (frame.type() != CV_16UC1 || frame.cols != width_ || frame.rows != height_) return false;
  cv::accumulate(frame, total_);
  if (frames_ < early_frames_) cv::accumulate(frame, early_);
  ++frames_;
  for (std::size_t i = 0; i < gates_.size(); ++i) {
    if (frames_ >= gates_[i].first && frames_ <= gates_[i].last) cv::accumulate(frame, gate_sums_[i]);
  }
  return true;
}

void HeatIndexAccumulator::set_gates(const std::vector<TimeGate>& gates) {
  gates_ = gates;
  gate_sums_.assign(gates.size(), cv::Mat());
  for (auto& m : gate_sums_) m = cv::Mat::zeros(height_, width_, CV_64FC1);
}

std::vector<cv::Mat> HeatIndexAccumulator::gate_results() const {
  std::vector<cv::Mat> out;
  if (!ready()) return out;
  for (std::size_t i = 0; i < gates_.size(); ++i) {
    out.push_back(frames_ >= gates_[i].last
                      ? ratio(gate_sums_[i], gates_[i].last - gates_[i].first + 1)
                      : cv::Mat());
  }
  return out;
}

cv::Mat HeatIndexAccumulator::result() const {
  if (!ready()) return {};
  return ratio(total_, frames_);
}

cv::Mat HeatIndexAccumulator::ratio(const cv::Mat& sum, int n) const {
  cv::Mat h(height_, width_, CV_32FC1);
  const double nb = 1.0 / baseline_frames_, ne = 1.0 / early_frames_, nt = 1.0 / n;
  for (int r = 0; r < height_; ++r) {
    const double* b = baseline_.ptr<double>(r);
    const double* e = early_.ptr<double>(r);
    const double* t = sum.ptr<double>(r);
    float* out = h.ptr<float>(r);
    for (int u = 0; u < width_; ++u) {
      const double base = b[u] * nb, de = e[u] * ne - base;
      out[u] = de >= 1.0 ? static_cast<float>((t[u] * nt - base) / de) : 0.0f;
    }
  }
  return h;
}

void HeatIndexAccumulator::reset() {
  baseline_.setTo(0);
  early_.setTo(0);
  total_.setTo(0);
  for (auto& m : gate_sums_) m.setTo(0);
  baseline_frames_ = frames_ = 0;
}

}  // namespace cfrp::thermo
