#include "geometry/camera.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace cfrp::geometry {
namespace {

// k1 r² + k2 r⁴ + k3 r⁶, and d/dr of r (1 + k1 r² + k2 r⁴ + k3 r⁶), both in terms of r².
double radial_poly(const Distortion& d, double r2) { return r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)); }
double radial_derivative(const Distortion& d, double r2) {
  return 1 + r2 * (3 * d.k1 + r2 * (5 * d.k2 + r2 * 7 * d.k3));
}

}  // namespace

PinholeCamera::PinholeCamera(const CameraIntrinsics& k) : k_(k) {
  std::vector<std::string> errors;
  if (k.width <= 0 || k.height <= 0) {
    errors.push_back("image size must be positive (got " + std::to_string(k.width) + "x" +
                     std::to_string(k.height) + ")");
  }
  const Distortion& dist = k.distortion;
  const double vals[] = {k.fx, k.fy, k.cx, k.cy, dist.k1, dist.k2, dist.p1, dist.p2, dist.k3};
  bool finite = true;
  for (double v : vals) finite = finite && std::isfinite(v);
  if (!finite) errors.push_back("intrinsics must be finite");
  if (!(k.fx > 0) || !(k.fy > 0)) errors.push_back("focal lengths fx, fy must be > 0 px");
  if (finite && k.width > 0 && k.height > 0 &&
      (k.cx < -k.width || k.cx > 2.0 * k.width || k.cy < -k.height || k.cy > 2.0 * k.height)) {
    errors.push_back("principal point (cx, cy) lies far outside the image");
  }
  if (finite && errors.empty()) {
    // The radial distortion must be monotonic (not fold back) out to beyond the image corners:
    // walk r outwards in the undistorted image until r_d(r) = r (1 + k1 r² + k2 r⁴ + k3 r⁶)
    // passes 1.01 × the corners' distorted radius, and require dr_d/dr > 0.05 on the way. (A bound
    // on r alone misses barrel lenses whose r_d peaks below the corner radius: the corners would
    // then have no ray at all.) While dr_d/dr > 0.05, r_d ≥ 0.05 r, so the walk ends.
    const double r_corner = std::hypot(std::max(k.cx + 0.5, k.width - 0.5 - k.cx) / k.fx,
                                       std::max(k.cy + 0.5, k.height - 0.5 - k.cy) / k.fy);
    const double step = r_corner / 400.0;
    for (double r = 0; r * (1 + radial_poly(k.distortion, r * r)) < 1.01 * r_corner; r += step) {
      if (radial_derivative(k.distortion, r * r) <= 0.05) {
        errors.push_back(
            "radial distortion folds the image inside its corners (k1 k2 k3 too strong)");
        break;
      }
    }
  }
  if (!errors.empty()) {
    std::string msg = "invalid camera intrinsics: ";
    for (std::size_t i = 0; i < errors.size(); ++i) msg += (i ? "; " : "") + errors[i];
    throw std::invalid_argument(msg);
  }
}

PinholeCamera PinholeCamera::undistorted() const {
  CameraIntrinsics k = k_;
  k.distortion = Distortion{};
  return PinholeCamera(k);
}

Eigen::Vector2d PinholeCamera::distort(const Eigen::Vector2d& xy) const {
  const Distortion& d = k_.distortion;
  const double x = xy.x(), y = xy.y();
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
  return {x * radial + 2 * d.p1 * x * y + d.p2 * (r2 + 2 * x * x),
          y * radial + d.p1 * (r2 + 2 * y * y) + 2 * d.p2 * x * y};
}

std::optional<Eigen::Vector2d> PinholeCamera::undistort(const Eigen::Vector2d& target) const {
  if (!target.allFinite()) return std::nullopt;
  if (k_.distortion.is_zero()) return target;
  const Distortion& d = k_.distortion;
  Eigen::Vector2d xy = target;  // initial guess
  for (int it = 0; it < 30; ++it) {
    const double x = xy.x(), y = xy.y();
    const double r2 = x * x + y * y;
    const double radial = 1 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
    const double dradial = d.k1 + r2 * (2 * d.k2 + 3 * d.k3 * r2);  // d radial / d r²
    const Eigen::Vector2d f = distort(xy) - target;
    if (f.norm() < 1e-15) break;
    Eigen::Matrix2d J;
    J(0, 0) = radial + x * dradial * 2 * x + 2 * d.p1 * y + d.p2 * 6 * x;
    J(0, 1) = x * dradial * 2 * y + 2 * d.p1 * x + d.p2 * 2 * y;
    J(1, 0) = y * dradial * 2 * x + d.p1 * 2 * x + 2 * d.p2 * y;
    J(1, 1) = radial + y * dradial * 2 * y + d.p1 * 6 * y + 2 * d.p2 * x;
    const Eigen::Vector2d step = J.partialPivLu().solve(f);
    if (!step.allFinite()) return std::nullopt;
    xy -= step;
    if (step.norm() < 1e-14) break;
  }
  if (!xy.allFinite() || (distort(xy) - target).norm() > 1e-10) return std::nullopt;
  // Newton may also converge to a preimage beyond the fold of the radial polynomial (for barrel
  // distortion, r_d(r) turns back and even changes sign far out), which no real ray has: the
  // solution is valid only if r_d is increasing all the way from the centre to it.
  const double r = xy.norm();
  for (int i = 1; i <= 16; ++i) {
    const double ri = r * i / 16.0;
    if (radial_derivative(d, ri * ri) <= 0) return std::nullopt;
  }
  return xy;
}

std::optional<Eigen::Vector2d> PinholeCamera::project(const Eigen::Vector3d& p) const {
  if (!p.allFinite() || !(p.z() > 0)) return std::nullopt;
  return to_pixel(distort(Eigen::Vector2d(p.x() / p.z(), p.y() / p.z())));
}

std::optional<Eigen::Vector3d> PinholeCamera::unproject(const Eigen::Vector2d& uv) const {
  const auto xy = undistort(to_normalized(uv));
  if (!xy) return std::nullopt;
  return Eigen::Vector3d(xy->x(), xy->y(), 1.0).normalized();
}

std::vector<Eigen::Vector3f> PinholeCamera::ray_table() const {
  std::vector<Eigen::Vector3f> rays(static_cast<std::size_t>(k_.width) * k_.height);
  for (int v = 0; v < k_.height; ++v) {
    for (int u = 0; u < k_.width; ++u) {
      const auto r = unproject(Eigen::Vector2d(u, v));
      rays[static_cast<std::size_t>(v) * k_.width + u] =
          r ? r->cast<float>() : Eigen::Vector3f(NAN, NAN, NAN);
    }
  }
  return rays;
}

double PinholeCamera::horizontal_fov_rad() const {
  return std::atan((k_.cx + 0.5) / k_.fx) + std::atan((k_.width - 0.5 - k_.cx) / k_.fx);
}

double PinholeCamera::vertical_fov_rad() const {
  return std::atan((k_.cy + 0.5) / k_.fy) + std::atan((k_.height - 0.5 - k_.cy) / k_.fy);
}

std::string describe(const CameraIntrinsics& k) {
  std::ostringstream s;
  s << k.width << "x" << k.height << " px, fx " << k.fx << " fy " << k.fy << " cx " << k.cx
    << " cy " << k.cy << ", k1 " << k.distortion.k1 << " k2 " << k.distortion.k2 << " p1 "
    << k.distortion.p1 << " p2 " << k.distortion.p2 << " k3 " << k.distortion.k3;
  return s.str();
}

}  // namespace cfrp::geometry
