#include "thermo/heat_index.h"

#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace cfrp::thermo {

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
  return true;
}

cv::Mat HeatIndexAccumulator::result() const {
  if (!ready()) return {};
  cv::Mat h(height_, width_, CV_32FC1);
  const double nb = 1.0 / baseline_frames_, ne = 1.0 / early_frames_, nt = 1.0 / frames_;
  for (int r = 0; r < height_; ++r) {
    const double* b = baseline_.ptr<double>(r);
    const double* e = early_.ptr<double>(r);
    const double* t = total_.ptr<double>(r);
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
  baseline_frames_ = frames_ = 0;
}

}  // namespace cfrp::thermo
