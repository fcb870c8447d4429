#include "sim/seen_surface.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "geometry/validation.h"

namespace cfrp::sim {
namespace {

// Upper bound on the samples of one part (memory ≈ 36 bytes each).
constexpr double kMaxSamples = 4e7;

}  // namespace

std::vector<std::string> SeenSurfaceConfig::validate() const {
  std::vector<std::string> p;
  if (!(sample_spacing_m > 0) || !std::isfinite(sample_spacing_m)) {
    p.push_back("sample_spacing_m must be > 0");
  }
  if (!(max_inclination_deg >= 0 && max_inclination_deg <= 90)) {
    p.push_back("max_inclination_deg must be in [0, 90]");
  }
  if (!(min_distance_m >= 0 && max_distance_m > min_distance_m) || !std::isfinite(max_distance_m)) {
    p.push_back("need 0 <= min_distance_m < max_distance_m (finite)");
  }
  if (!(occlusion_tolerance_m >= 0) || !std::isfinite(occlusion_tolerance_m)) {
    p.push_back("occlusion_tolerance_m must be >= 0");
  }
  return p;
}

SeenSurface::SeenSurface(const geometry::TriangleMesh& mesh, const SeenSurfaceConfig& config)
    : config_(config) {
  geometry::throw_if_invalid(config.validate(), "SeenSurfaceConfig");
  const double h = config.sample_spacing_m;
  const auto& V = mesh.vertices();
  const auto& F = mesh.faces();
  const auto& CN = mesh.corner_normals();
  double area_sum = 0;
  for (const auto& f : F) {
    const Eigen::Vector3d a = V[f[0]].cast<double>(), b = V[f[1]].cast<double>(),
                          c = V[f[2]].cast<double>();
    area_sum += 0.5 * (b - a).cross(c - a).norm();
  }
  const double estimate = area_sum / (h * h) + static_cast<double>(F.size());
  if (estimate > kMaxSamples) {
    throw std::invalid_argument(
        "SeenSurfaceConfig: sample_spacing_m " + std::to_string(h) + " m gives ~" +
        std::to_string(static_cast<long long>(estimate)) + " samples on this part (limit " +
        std::to_string(static_cast<long long>(kMaxSamples)) + "); use a coarser spacing");
  }
  face_begin_.reserve(F.size() + 1);
  sphere_.reserve(F.size());
  for (std::size_t fi = 0; fi < F.size(); ++fi) {
    face_begin_.push_back(static_cast<std::uint32_t>(face_.size()));
    const auto& f = F[fi];
    const Eigen::Vector3d P[3] = {V[f[0]].cast<double>(), V[f[1]].cast<double>(),
                                  V[f[2]].cast<double>()};
    const Eigen::Vector3d N[3] = {CN[3 * fi].cast<double>(), CN[3 * fi + 1].cast<double>(),
                                  CN[3 * fi + 2].cast<double>()};
    const Eigen::Vector3d centroid = (P[0] + P[1] + P[2]) / 3.0;
    double r = 0;
    for (const auto& p : P) r = std::max(r, (p - centroid).norm());
    sphere_.emplace_back(static_cast<float>(centroid.x()), static_cast<float>(centroid.y()),
                         static_cast<float>(centroid.z()), static_cast<float>(r * (1 + 1e-6)));
    const Eigen::Vector3d cr = (P[1] - P[0]).cross(P[2] - P[0]);
    const double area = 0.5 * cr.norm();
    if (!(area > 0)) continue;  // zero-area face: no samples, no area
    total_area_m2_ += area;
    // Face-local 2D frame: origin P0, e1 along P0→P1, e2 in the plane.
    const Eigen::Vector3d n = cr.normalized();
    const Eigen::Vector3d e1 = (P[1] - P[0]).normalized();
    const Eigen::Vector3d e2 = n.cross(e1);
    Eigen::Vector2d q[3];
    for (int k = 0; k < 3; ++k) q[k] = {(P[k] - P[0]).dot(e1), (P[k] - P[0]).dot(e2)};
    const double x0 = std::min({q[0].x(), q[1].x(), q[2].x()});
    const double x1 = std::max({q[0].x(), q[1].x(), q[2].x()});
    const double y0 = std::min({q[0].y(), q[1].y(), q[2].y()});
    const double y1 = std::max({q[0].y(), q[1].y(), q[2].y()});
    // Barycentrics of a 2D point (b1 on P1, b2 on P2).
    const double det = (q[1].x() - q[0].x()) * (q[2].y() - q[0].y()) -
                       (q[2].x() - q[0].x()) * (q[1].y() - q[0].y());
    auto add = [&](double b1, double b2) {
      const double b0 = 1 - b1 - b2;
      point_.push_back((b0 * P[0] + b1 * P[1] + b2 * P[2]).cast<float>());
      Eigen::Vector3d nn = b0 * N[0] + b1 * N[1] + b2 * N[2];
      nn = nn.squaredNorm() > 0 ? nn.normalized() : n;
      normal_.push_back(nn.cast<float>());
      face_.push_back(static_cast<std::int32_t>(fi));
    };
    const std::size_t first = face_.size();
    const long nx = static_cast<long>(std::floor((x1 - x0) / h)) + 1;
    const long ny = static_cast<long>(std::floor((y1 - y0) / h)) + 1;
    for (long j = 0; j < ny; ++j) {
      const double y = y0 + (static_cast<double>(j) + 0.5) * h;
      for (long i = 0; i < nx; ++i) {
        const double x = x0 + (static_cast<double>(i) + 0.5) * h;
        const double b1 =
            ((x - q[0].x()) * (q[2].y() - q[0].y()) - (q[2].x() - q[0].x()) * (y - q[0].y())) / det;
        const double b2 =
            ((q[1].x() - q[0].x()) * (y - q[0].y()) - (x - q[0].x()) * (q[1].y() - q[0].y())) / det;
        if (b1 >= 0 && b2 >= 0 && b1 + b2 <= 1) add(b1, b2);
      }
    }
    if (face_.size() == first) add(1.0 / 3, 1.0 / 3);
    const float w = static_cast<float>(area / static_cast<double>(face_.size() - first));
    weight_m2_.resize(face_.size(), w);
  }
  face_begin_.push_back(static_cast<std::uint32_t>(face_.size()));
  seen_.assign(face_.size(), 0);
}

void SeenSurface::add_set(std::span<const FrameTruth* const> frames,
                          std::span<const geometry::Pose3> T_part_camera,
                          const geometry::PinholeCamera& camera, int reference) {
  if (frames.size() != T_part_camera.size() || frames.empty()) {
    throw std::invalid_argument("SeenSurface::add_set: need one pose per frame (got " +
                                std::to_string(frames.size()) + " frames, " +
                                std::to_string(T_part_camera.size()) + " poses)");
  }
  if (reference < 0 || static_cast<std::size_t>(reference) >= frames.size()) {
    throw std::invalid_argument("SeenSurface::add_set: reference frame outside the set");
  }
  const int W = camera.width(), H = camera.height();
  for (const FrameTruth* t : frames) {
    if (t == nullptr || t->width != W || t->height != H ||
        t->face.size() != static_cast<std::size_t>(W) * H || t->point.size() != t->face.size()) {
      throw std::invalid_argument("SeenSurface::add_set: a frame's truth does not match the " +
                                  std::to_string(W) + "x" + std::to_string(H) + " camera");
    }
  }
  // The reference view's cone: the widest angle between the optical axis and a ray through
  // the image border (corners and edge midpoints of the distorted image).
  double cos_fov = 1;
  for (const auto& uv :
       {Eigen::Vector2d(0, 0), Eigen::Vector2d(W - 1, 0), Eigen::Vector2d(0, H - 1),
        Eigen::Vector2d(W - 1, H - 1), Eigen::Vector2d(0.5 * (W - 1), 0),
        Eigen::Vector2d(0.5 * (W - 1), H - 1), Eigen::Vector2d(0, 0.5 * (H - 1)),
        Eigen::Vector2d(W - 1, 0.5 * (H - 1))}) {
    const auto ray = camera.unproject(uv);
    if (ray) cos_fov = std::min(cos_fov, ray->normalized().z());
  }
  const double fov = std::acos(std::clamp(cos_fov, -1.0, 1.0)) + 1e-3;
  const geometry::Pose3& T_ref = T_part_camera[static_cast<std::size_t>(reference)];
  const Eigen::Vector3d c_ref = T_ref.translation();
  const Eigen::Vector3d axis_ref = T_ref.linear().col(2);
  const double cos_max_incl = std::cos(geometry::deg_to_rad(config_.max_inclination_deg));
  const std::size_t n = frames.size();
  std::vector<geometry::Pose3> T_camera_part(n);
  for (std::size_t i = 0; i < n; ++i) T_camera_part[i] = T_part_camera[i].inverse();

  auto visible_in = [&](std::size_t i, const Eigen::Vector3d& X) {
    const Eigen::Vector3d pc = T_camera_part[i] * X;
    const auto uv = camera.project(pc);
    if (!uv || !(uv->x() >= 0 && uv->x() <= W - 1 && uv->y() >= 0 && uv->y() <= H - 1)) {
      return false;
    }
    const std::size_t pix =
        static_cast<std::size_t>(std::lround(uv->y())) * static_cast<std::size_t>(W) +
        static_cast<std::size_t>(std::lround(uv->x()));
    const FrameTruth& t = *frames[i];
    if (t.face[pix] < 0) return false;
    const double z_pix = (T_camera_part[i] * t.point[pix].cast<double>()).z();
    return z_pix >= pc.z() - config_.occlusion_tolerance_m;
  };

  const std::size_t nf = sphere_.size();
  for (std::size_t f = 0; f < nf; ++f) {
    const std::uint32_t b = face_begin_[f], e = face_begin_[f + 1];
    if (b == e) continue;
    const Eigen::Vector3d sc = sphere_[f].head<3>().cast<double>();
    const double r = sphere_[f].w();
    const Eigen::Vector3d d = sc - c_ref;
    const double dist = d.norm();
    if (dist - r > config_.max_distance_m || dist + r < config_.min_distance_m) continue;
    if (dist > r) {
      const double ang = std::acos(std::clamp(axis_ref.dot(d) / dist, -1.0, 1.0));
      if (ang - std::asin(std::min(1.0, r / dist)) > fov) continue;
    }
    for (std::uint32_t s = b; s < e; ++s) {
      if (seen_[s]) continue;
      const Eigen::Vector3d X = point_[s].cast<double>();
      const double cos_incl = -axis_ref.dot(normal_[s].cast<double>());
      if (!(cos_incl >= cos_max_incl)) continue;
      const double ds = (X - c_ref).norm();
      if (ds < config_.min_distance_m || ds > config_.max_distance_m) continue;
      bool all = visible_in(static_cast<std::size_t>(reference), X);
      for (std::size_t i = 0; i < n && all; ++i) {
        if (i != static_cast<std::size_t>(reference)) all = visible_in(i, X);
      }
      if (all) seen_[s] = 1;
    }
  }
}

double SeenSurface::seen_area_m2() const {
  double a = 0;
  for (std::size_t s = 0; s < seen_.size(); ++s) {
    if (seen_[s]) a += weight_m2_[s];
  }
  return a;
}

double SeenSurface::seen_area_m2_where(
    const std::function<bool(const Eigen::Vector3f&, const Eigen::Vector3f&, std::int32_t)>& keep)
    const {
  double a = 0;
  for (std::size_t s = 0; s < seen_.size(); ++s) {
    if (seen_[s] && keep(point_[s], normal_[s], face_[s])) a += weight_m2_[s];
  }
  return a;
}

std::vector<float> SeenSurface::face_fraction() const {
  std::vector<float> out(sphere_.size(), 0.0f);
  for (std::size_t f = 0; f < sphere_.size(); ++f) {
    const std::uint32_t b = face_begin_[f], e = face_begin_[f + 1];
    if (b == e) continue;
    std::uint32_t k = 0;
    for (std::uint32_t s = b; s < e; ++s) k += seen_[s];
    out[f] = static_cast<float>(k) / static_cast<float>(e - b);
  }
  return out;
}

}  // namespace cfrp::sim
