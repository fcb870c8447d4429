#include "sim/scan_path.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "geometry/validation.h"
#include "sim/ray_caster.h"

namespace cfrp::sim {

using geometry::Duration;
using geometry::Pose3;

Duration Trajectory::duration() const {
  if (T_part_camera.size() < 2) return Duration::zero();
  return dt * static_cast<std::int64_t>(T_part_camera.size() - 1);
}

Pose3 Trajectory::at(Duration t) const {
  if (T_part_camera.empty()) throw std::logic_error("Trajectory::at on an empty trajectory");
  if (t <= Duration::zero() || T_part_camera.size() == 1) return T_part_camera.front();
  const double x = static_cast<double>(t.count()) / static_cast<double>(dt.count());
  const auto k = static_cast<std::size_t>(std::floor(x));
  if (k + 1 >= T_part_camera.size()) return T_part_camera.back();
  return geometry::interpolate(T_part_camera[k], T_part_camera[k + 1], x - static_cast<double>(k));
}

PathKind parse_path_kind(const std::string& name) {
  if (name == "coverage") return PathKind::kCoverage;
  if (name == "rotate") return PathKind::kRotate;
  if (name == "6dof") return PathKind::kSixDof;
  throw std::invalid_argument("unknown path '" + name + "' (valid: coverage, rotate, 6dof)");
}

namespace {

struct Waypoint {
  Eigen::Vector3d position;  // camera centre, part frame
  Eigen::Vector3d normal;    // smoothed outward surface normal below the camera
};

// Surface point and smoothed normal seen along -up from above (x, y) of the scan plane.
struct SurfaceProbe {
  bool hit = false;
  double height = 0;  // along `up`
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
};

class Prober {
 public:
  Prober(const RayCaster& caster, const Eigen::Matrix3d& frame, double top, double radius)
      : caster_(caster), frame_(frame), top_(top), radius_(radius) {}

  // frame_ columns: strip axis s, step axis q, up axis a. (s, q) are scan-plane coordinates.
  SurfaceProbe probe(double s, double q) const {
    SurfaceProbe out;
    Eigen::Vector3d nsum = Eigen::Vector3d::Zero();
    double hsum = 0;
    int hits = 0;
    constexpr int kGrid = 5;
    for (int i = 0; i < kGrid; ++i) {
      for (int j = 0; j < kGrid; ++j) {
        const double ds = radius_ * (2.0 * i / (kGrid - 1) - 1.0);
        const double dq = radius_ * (2.0 * j / (kGrid - 1) - 1.0);
        const Eigen::Vector3d o = frame_ * Eigen::Vector3d(s + ds, q + dq, top_);
        const Eigen::Vector3d d = -frame_.col(2);
        const RayHit h = caster_.intersect(o.cast<float>(), d.cast<float>());
        if (h.face < 0) continue;
        const Eigen::Vector3d n = caster_.mesh().face_normals()[static_cast<std::size_t>(h.face)].cast<double>();
        if (n.dot(frame_.col(2)) <= 0.05) continue;  // seen from behind or grazing
        const double w = caster_.mesh().face_areas()[static_cast<std::size_t>(h.face)] > 0 ? 1.0 : 0.0;
        nsum += w * n;
        hsum += top_ - h.t;
        ++hits;
        if (i == kGrid / 2 && j == kGrid / 2) out.hit = true;
      }
    }
    if (hits < kGrid * kGrid / 3) out.hit = false;
    if (hits > 0) {
      out.height = hsum / hits;
      out.normal = nsum.normalized();
    }
    return out;
  }

 private:
  const RayCaster& caster_;
  Eigen::Matrix3d frame_;
  double top_, radius_;
};

Pose3 camera_pose(const Waypoint& w, const Eigen::Vector3d& strip_dir) {
  const Eigen::Vector3d z = -w.normal.normalized();
  Eigen::Vector3d x = strip_dir - strip_dir.dot(z) * z;
  if (x.norm() < 1e-6) x = z.unitOrthogonal();
  x.normalize();
  Pose3 T = Pose3::Identity();
  T.linear().col(0) = x;
  T.linear().col(1) = z.cross(x);
  T.linear().col(2) = z;
  T.translation() = w.position;
  return T;
}

// Each pose replaced by the mean of the poses within ±h samples, h = half_window shrunk near
// the ends so the window stays symmetric (the path keeps its start and end points); translations
// averaged, rotations as the normalised mean of quaternions made sign-continuous along the path
// (poses in a window are close together). Prefix sums: O(n) for any window.
std::vector<Pose3> moving_average(const std::vector<Pose3>& poses, int half_window) {
  const std::size_t n = poses.size();
  std::vector<Eigen::Vector3d> st(n + 1, Eigen::Vector3d::Zero());
  std::vector<Eigen::Vector4d> sq(n + 1, Eigen::Vector4d::Zero());
  Eigen::Quaterniond prev = Eigen::Quaterniond::Identity();
  for (std::size_t k = 0; k < n; ++k) {
    Eigen::Quaterniond q(poses[k].linear());
    if (k > 0 && q.dot(prev) < 0) q.coeffs() = -q.coeffs();
    prev = q;
    st[k + 1] = st[k] + poses[k].translation();
    sq[k + 1] = sq[k] + q.coeffs();
  }
  std::vector<Pose3> out(n, Pose3::Identity());
  for (std::size_t k = 0; k < n; ++k) {
    const std::size_t h = std::min({static_cast<std::size_t>(half_window), k, n - 1 - k});
    const std::size_t j0 = k - h, j1 = k + h + 1;  // [j0, j1)
    Eigen::Quaterniond qm;
    qm.coeffs() = (sq[j1] - sq[j0]).normalized();
    out[k].linear() = qm.toRotationMatrix();
    out[k].translation() = (st[j1] - st[j0]) / static_cast<double>(j1 - j0);
  }
  return out;
}

// Resamples a polyline of poses at constant speed.
std::vector<Pose3> resample(const std::vector<Pose3>& poses, double speed, double dt) {
  std::vector<double> s(poses.size(), 0.0);
  for (std::size_t i = 1; i < poses.size(); ++i) {
    const double ang = geometry::rotation_angle_between(poses[i - 1], poses[i]);
    // Pure rotations still take time: 1 rad ≙ 0.1 m of path.
    s[i] = s[i - 1] + std::max(geometry::translation_distance(poses[i - 1], poses[i]), 0.1 * ang);
  }
  std::vector<Pose3> out;
  const double step = speed * dt;
  std::size_t k = 0;
  for (double x = 0; x <= s.back() + 1e-12; x += step) {
    while (k + 2 < s.size() && s[k + 1] < x) ++k;
    const double seg = s[k + 1] - s[k];
    const double t = seg > 0 ? std::clamp((x - s[k]) / seg, 0.0, 1.0) : 0.0;
    out.push_back(geometry::interpolate(poses[k], poses[k + 1], t));
  }
  return out;
}

}  // namespace

Trajectory plan_path(const geometry::TriangleMesh& mesh, const geometry::CameraIntrinsics& camera,
                     const ScanPathConfig& c) {
  std::vector<std::string> errors;
  if (!(c.standoff_m > 0)) errors.push_back("standoff must be > 0");
  if (!(c.speed_mps > 0 && c.speed_mps <= 5)) errors.push_back("speed must be in (0, 5] m/s");
  if (!(c.overlap >= 0 && c.overlap < 0.95)) errors.push_back("overlap must be in [0, 0.95)");
  if (!(c.sample_dt_s > 0 && c.sample_dt_s <= 0.1)) errors.push_back("sample dt must be in (0, 0.1] s");
  if (c.side != 1 && c.side != -1) errors.push_back("side must be +1 or -1");
  if (!(c.blend_m >= 0 && c.blend_m <= 0.05)) errors.push_back("blend must be in [0, 0.05] m");
  if (mesh.num_faces() == 0) errors.push_back("mesh has no faces");
  geometry::throw_if_invalid(errors, "scan path configuration");
  const geometry::PinholeCamera cam(camera);
  const RayCaster caster(mesh);
  const auto& box = mesh.bounds();
  const Eigen::Vector3d size = box.size();
  int a = 0;
  for (int i = 1; i < 3; ++i) if (size[i] < size[a]) a = i;
  int s_axis = (a + 1) % 3, q_axis = (a + 2) % 3;
  if (size[q_axis] > size[s_axis]) std::swap(s_axis, q_axis);  // strips along the longer side
  Eigen::Matrix3d frame;
  frame.col(0) = Eigen::Vector3d::Unit(s_axis);
  frame.col(2) = Eigen::Vector3d::Unit(a) * c.side;
  frame.col(1) = frame.col(2).cross(frame.col(0));
  const Eigen::Vector3d lo = frame.transpose() * box.min, hi = frame.transpose() * box.max;
  const Eigen::Vector3d pmin = lo.cwiseMin(hi), pmax = lo.cwiseMax(hi);
  const double top = pmax.z() + 0.05;

  // Footprint at the stand-off: image width along the strips, height across.
  const double foot_w = c.standoff_m * (2.0 * std::tan(cam.horizontal_fov_rad() / 2));
  const double foot_h = c.standoff_m * (2.0 * std::tan(cam.vertical_fov_rad() / 2));
  const double spacing = foot_h * (1.0 - c.overlap);
  const Prober prober(caster, frame, top, foot_h / 6.0);

  const Eigen::Vector3d strip_dir = frame.col(0);
  std::vector<Pose3> poses;
  Trajectory traj;
  traj.dt = geometry::from_seconds(c.sample_dt_s);

  if (c.kind == PathKind::kRotate) {
    const double s = 0.5 * (pmin.x() + pmax.x()), q = 0.5 * (pmin.y() + pmax.y());
    SurfaceProbe p = prober.probe(s, q);
    if (!p.hit) p = SurfaceProbe{true, pmax.z(), frame.col(2)};
    const Waypoint w{frame * Eigen::Vector3d(s, q, p.height) + c.standoff_m * p.normal, p.normal};
    const Pose3 T0 = camera_pose(w, strip_dir);
    const auto n = static_cast<std::size_t>(std::llround(c.rotate_seconds / c.sample_dt_s)) + 1;
    for (std::size_t k = 0; k < n; ++k) {
      const double ang = geometry::deg_to_rad(c.rotation_rate_deg_s) * c.sample_dt_s * static_cast<double>(k);
      Pose3 T = T0;
      T.linear() = T0.linear() * Eigen::AngleAxisd(ang, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      traj.T_part_camera.push_back(T);
    }
    return traj;
  }

  // Boustrophedon strips.
  const double margin = c.margin_m;
  const double s0 = pmin.x() - margin + foot_w * 0.25, s1 = pmax.x() + margin - foot_w * 0.25;
  const double q0 = pmin.y() + foot_h * 0.5 - margin, q1 = pmax.y() - foot_h * 0.5 + margin;
  const int n_strips = std::max(1, static_cast<int>(std::ceil((q1 - q0) / spacing - 1e-9)) + 1);
  const double ds = 0.002;  // waypoint spacing along a strip (m)
  const double smooth = foot_w * 0.15;  // moving-average half-width of the pose smoothing
  for (int i = 0; i < n_strips; ++i) {
    const double q = n_strips == 1 ? 0.5 * (q0 + q1) : q0 + (q1 - q0) * i / (n_strips - 1);
    std::vector<Waypoint> strip;
    const int n = std::max(2, static_cast<int>(std::ceil((s1 - s0) / ds)) + 1);
    std::vector<SurfaceProbe> probes(static_cast<std::size_t>(n));
    for (int k = 0; k < n; ++k) {
      probes[static_cast<std::size_t>(k)] = prober.probe(s0 + (s1 - s0) * k / (n - 1), q);
    }
    // Fill gaps (holes, outside the outline) with the nearest valid probe.
    int last = -1;
    for (int k = 0; k < n; ++k) if (probes[static_cast<std::size_t>(k)].hit) { last = k; break; }
    if (last < 0) continue;  // strip misses the part
    for (int k = 0; k < n; ++k) {
      auto& p = probes[static_cast<std::size_t>(k)];
      if (p.hit) last = k; else p = probes[static_cast<std::size_t>(last)], p.hit = false;
    }
    const int win = std::max(1, static_cast<int>(smooth / ds));
    for (int k = 0; k < n; ++k) {
      Eigen::Vector3d nsum = Eigen::Vector3d::Zero();
      double hsum = 0;
      int cnt = 0;
      for (int j = std::max(0, k - win); j <= std::min(n - 1, k + win); ++j) {
        nsum += probes[static_cast<std::size_t>(j)].normal;
        hsum += probes[static_cast<std::size_t>(j)].height;
        ++cnt;
      }
      const Eigen::Vector3d nrm = nsum.normalized();
      const double s = s0 + (s1 - s0) * k / (n - 1);
      const Eigen::Vector3d surf = frame * Eigen::Vector3d(s, q, hsum / cnt);
      strip.push_back({surf + c.standoff_m * nrm, nrm});
    }
    if (i % 2 == 1) std::reverse(strip.begin(), strip.end());
    for (const auto& w : strip) poses.push_back(camera_pose(w, strip_dir));
  }
  if (poses.size() < 2) throw std::invalid_argument("scan path: the part is not visible from the scan side");
  traj.T_part_camera = resample(poses, c.speed_mps, c.sample_dt_s);
  if (c.blend_m > 0) {
    const int half = static_cast<int>(std::lround(c.blend_m / (c.speed_mps * c.sample_dt_s)));
    if (half > 0) traj.T_part_camera = moving_average(traj.T_part_camera, half);
  }

  if (c.kind == PathKind::kSixDof) {
    // Smooth extra motion in all six degrees of freedom on top of the coverage path.
    for (std::size_t k = 0; k < traj.T_part_camera.size(); ++k) {
      const double t = c.sample_dt_s * static_cast<double>(k);
      Pose3& T = traj.T_part_camera[k];
      const Eigen::Matrix3d dR =
          (Eigen::AngleAxisd(geometry::deg_to_rad(8.0) * std::sin(2 * geometry::kPi * t / 3.1), Eigen::Vector3d::UnitX()) *
           Eigen::AngleAxisd(geometry::deg_to_rad(8.0) * std::sin(2 * geometry::kPi * t / 4.3), Eigen::Vector3d::UnitY()) *
           Eigen::AngleAxisd(geometry::deg_to_rad(15.0) * std::sin(2 * geometry::kPi * t / 5.7), Eigen::Vector3d::UnitZ()))
              .toRotationMatrix();
      // Rotate about the point on the optical axis at the stand-off so the view stays on the part.
      const Eigen::Vector3d pivot = T * Eigen::Vector3d(0, 0, c.standoff_m);
      T.linear() = T.linear() * dR;
      const double dz = 0.01 * std::sin(2 * geometry::kPi * t / 2.3);
      T.translation() = pivot - T.linear().col(2) * (c.standoff_m + dz);
    }
  }
  if (c.max_seconds > 0) {
    const auto n = static_cast<std::size_t>(c.max_seconds / c.sample_dt_s) + 1;
    if (traj.T_part_camera.size() > n) traj.T_part_camera.resize(n);
  }
  return traj;
}

}  // namespace cfrp::sim
