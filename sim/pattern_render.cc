#include "sim/pattern_render.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>

namespace cfrp::sim {

std::vector<Eigen::Vector3d> PatternTarget::points() const {
  std::vector<Eigen::Vector3d> p;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const double x =
          kind == PatternTargetKind::kChessboard ? c * spacing_m : (2 * c + r % 2) * spacing_m;
      p.emplace_back(x, r * spacing_m, 0.0);
    }
  return p;
}

PatternRenderer::PatternRenderer(const geometry::PinholeCamera& camera) : camera_(camera) {
  const int W = camera.width(), H = camera.height();
  corner_rays_.resize(static_cast<std::size_t>(W + 1) * static_cast<std::size_t>(H + 1));
  for (int v = 0; v <= H; ++v) {
    for (int u = 0; u <= W; ++u) {
      const auto ray = camera.unproject({u - 0.5, v - 0.5});
      corner_rays_[static_cast<std::size_t>(v) * static_cast<std::size_t>(W + 1) +
                   static_cast<std::size_t>(u)] = ray ? *ray : Eigen::Vector3d(0, 0, -1);
    }
  }
}

namespace {

// Reflectance at target coordinates (x, y): 0 black, 1 white, -1 off the board.
double albedo(const PatternTarget& t, double x, double y) {
  const double s = t.spacing_m;
  if (t.kind == PatternTargetKind::kChessboard) {
    const double m = t.margin_squares * s;
    if (x < -s - m || y < -s - m || x > t.cols * s + m || y > t.rows * s + m) return -1;
    if (x < -s || y < -s || x > t.cols * s || y > t.rows * s) return 1;
    const long i = static_cast<long>(std::floor(x / s)), j = static_cast<long>(std::floor(y / s));
    return ((i + j) % 2 == 0) ? 0.0 : 1.0;
  }
  const double m = (t.margin_squares + 1) * s;
  const double xmax = (2 * (t.cols - 1) + 1) * s;
  if (x < -m || y < -m || x > xmax + m || y > (t.rows - 1) * s + m) return -1;
  const double rr = t.circle_radius * s;
  const long r0 = static_cast<long>(std::floor(y / s));
  for (long r = r0; r <= r0 + 1; ++r) {
    if (r < 0 || r >= t.rows) continue;
    const double cy = r * s;
    const double off = (r % 2) * s;
    const long c0 = static_cast<long>(std::floor((x - off) / (2 * s)));
    for (long c = c0; c <= c0 + 1; ++c) {
      if (c < 0 || c >= t.cols) continue;
      const double cx = (2 * c) * s + off;
      if ((x - cx) * (x - cx) + (y - cy) * (y - cy) <= rr * rr) return 0.0;
    }
  }
  return 1.0;
}

}  // namespace

cv::Mat PatternRenderer::render(const geometry::Pose3& T_camera_pattern, const PatternTarget& t,
                                const PatternRenderConfig& cfg, std::uint64_t seed) const {
  const int W = camera_.width(), H = camera_.height();
  const geometry::Pose3 T_pattern_camera = T_camera_pattern.inverse();
  const Eigen::Matrix3d R = T_pattern_camera.linear();
  const Eigen::Vector3d o = T_pattern_camera.translation();
  // Pattern-plane coordinates of every corner ray.
  std::vector<Eigen::Vector2d> hit(corner_rays_.size());
  std::vector<unsigned char> ok(corner_rays_.size());
  for (std::size_t k = 0; k < corner_rays_.size(); ++k) {
    const Eigen::Vector3d d = R * corner_rays_[k];
    ok[k] = 0;
    if (std::abs(d.z()) > 1e-12) {
      const double lambda = -o.z() / d.z();
      if (lambda > 0 && corner_rays_[k].z() > 0) {
        hit[k] = (o + lambda * d).head<2>();
        ok[k] = 1;
      }
    }
  }
  cv::Mat img(H, W, CV_64F);
  const int S = std::max(1, cfg.supersample);
  const auto idx = [W](int u, int v) {
    return static_cast<std::size_t>(v) * static_cast<std::size_t>(W + 1) +
           static_cast<std::size_t>(u);
  };
  for (int v = 0; v < H; ++v) {
    double* row = img.ptr<double>(v);
    for (int u = 0; u < W; ++u) {
      const std::size_t a = idx(u, v), b = idx(u + 1, v), c = idx(u, v + 1), d = idx(u + 1, v + 1);
      if (!(ok[a] && ok[b] && ok[c] && ok[d])) {
        row[u] = cfg.background_dn;
        continue;
      }
      double sum = 0;
      for (int sy = 0; sy < S; ++sy) {
        const double fy = (sy + 0.5) / S;
        for (int sx = 0; sx < S; ++sx) {
          const double fx = (sx + 0.5) / S;
          const Eigen::Vector2d p =
              (1 - fy) * ((1 - fx) * hit[a] + fx * hit[b]) + fy * ((1 - fx) * hit[c] + fx * hit[d]);
          const double al = albedo(t, p.x(), p.y());
          sum += al < 0 ? cfg.background_dn : cfg.black_dn + al * (cfg.white_dn - cfg.black_dn);
        }
      }
      row[u] = sum / (S * S);
    }
  }
  if (cfg.blur_sigma_px > 0) cv::GaussianBlur(img, img, cv::Size(0, 0), cfg.blur_sigma_px);
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  cv::Mat out(H, W, CV_8UC1);
  for (int v = 0; v < H; ++v) {
    const double* in = img.ptr<double>(v);
    unsigned char* o8 = out.ptr<unsigned char>(v);
    for (int u = 0; u < W; ++u) {
      const double val = in[u] + (cfg.noise_dn > 0 ? cfg.noise_dn * g(rng) : 0.0);
      o8[u] = static_cast<unsigned char>(std::lround(std::clamp(val, 0.0, 255.0)));
    }
  }
  return out;
}

std::vector<std::optional<Eigen::Vector2d>> PatternRenderer::project_points(
    const geometry::Pose3& T_camera_pattern, const PatternTarget& target) const {
  std::vector<std::optional<Eigen::Vector2d>> out;
  for (const auto& p : target.points()) out.push_back(camera_.project(T_camera_pattern * p));
  return out;
}

}  // namespace cfrp::sim
