#include "mapping/registration.h"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "geometry/validation.h"

namespace cfrp::mapping {

struct Registration::Slot {
  cv::Mat image;  // CV_32FC1 copy (the caller's buffer may be reused)
  geometry::Pose3 T_part_camera;
  geometry::Pose3 T_camera_part;
  int led = 0;
  std::uint64_t frame_id = 0;
  ProjectionBuffers buffers;
};

const char* to_string(SetStatus s) {
  switch (s) {
    case SetStatus::kOk: return "ok";
    case SetStatus::kNotEnoughFrames: return "not enough frames";
    case SetStatus::kBadImage: return "bad image";
    case SetStatus::kBadPose: return "bad pose";
    case SetStatus::kProjectorError: return "projector error";
  }
  return "?";
}

std::vector<std::string> RegistrationConfig::validate() const {
  std::vector<std::string> e;
  if (set_size < 5 || set_size > 32) e.push_back("set_size must be in [5, 32]");
  if (!(occlusion_tolerance_m > 0 && occlusion_tolerance_m < 0.1)) {
    e.push_back("occlusion_tolerance_mm must be in (0, 100)");
  }
  if (border_px < 1 || border_px > 64) e.push_back("border_px must be in [1, 64]");
  if (pose_smoothing_degree < -1 || pose_smoothing_degree > 3 || pose_smoothing_degree + 1 >= set_size) {
    e.push_back("pose_smoothing_degree must be in [-1, 3] and below set_size - 1");
  }
  return e;
}

Registration::Registration(const geometry::TriangleMesh& mesh,
                           const geometry::PinholeCamera& camera, const RegistrationConfig& config)
    : mesh_(mesh), camera_(camera), pinhole_(camera.undistorted()), config_(config) {
  geometry::throw_if_invalid(config.validate(), "registration config");
  projector_ = make_surface_projector(config.projector, mesh);
  for (int i = 0; i < config.set_size; ++i) slots_.push_back(std::make_unique<Slot>());
}

Registration::~Registration() = default;

SetStatus Registration::reject(SetStatus status, std::uint64_t& reason) {
  ++reason;
  if (status == SetStatus::kBadImage) ++counters_.rejected_bad_image;
  if (status == SetStatus::kBadPose) ++counters_.rejected_bad_pose;
  if (status == SetStatus::kProjectorError) ++counters_.rejected_projector;
  // The sets that would have contained this frame: it and the N − 1 after it close none.
  counters_.sets_lost += static_cast<std::uint64_t>(config_.set_size);
  filled_ = 0;
  return status;
}

SetStatus Registration::add_frame(const PosedImage& f) {
  ++counters_.frames;
  RejectionReasons& why = counters_.reasons;
  const int w = camera_.width(), h = camera_.height();
  if (f.image.empty() || (f.image.type() != CV_16UC1 && f.image.type() != CV_32FC1)) {
    return reject(SetStatus::kBadImage, why.wrong_type);
  }
  if (f.image.cols != w || f.image.rows != h) return reject(SetStatus::kBadImage, why.wrong_size);
  if (!f.has_pose) return reject(SetStatus::kBadPose, why.missing_pose);
  if (!f.T_part_camera.matrix().allFinite()) return reject(SetStatus::kBadPose, why.non_finite_pose);
  if (!geometry::is_valid_pose(f.T_part_camera)) return reject(SetStatus::kBadPose, why.non_rigid_pose);
  Slot& s = *slots_[next_];
  s.image.create(h, w, CV_32FC1);  // no allocation when the slot already holds this size
  bool finite = true;
  for (int v = 0; v < h; ++v) {
    float* dst = s.image.ptr<float>(v);
    if (f.image.type() == CV_16UC1) {
      const std::uint16_t* src = f.image.ptr<std::uint16_t>(v);
      for (int u = 0; u < w; ++u) dst[u] = static_cast<float>(src[u]);
    } else {
      const float* src = f.image.ptr<float>(v);
      // x − x is 0 for finite x and NaN for NaN and ±inf; the sum stays NaN once it is.
      float acc = 0;
      for (int u = 0; u < w; ++u) {
        dst[u] = src[u];
        acc += src[u] - src[u];
      }
      finite = finite && acc == 0;
    }
  }
  if (!finite) return reject(SetStatus::kBadImage, why.non_finite_intensity);
  s.T_part_camera = f.T_part_camera;
  s.T_camera_part = f.T_part_camera.inverse();
  s.led = f.led;
  s.frame_id = f.frame_id;
  if (projector_->project(pinhole_, f.T_part_camera, ProjectionMode::kSurfaceWithNormals,
                          s.buffers) != ProjectionStatus::kOk) {
    std::uint64_t unused = 0;
    return reject(SetStatus::kProjectorError, unused);
  }
  next_ = (next_ + 1) % slots_.size();
  filled_ = std::min(filled_ + 1, slots_.size());
  return SetStatus::kOk;
}

namespace {

// Bilinear sample of a CV_32FC1 image at (u, v) ≥ 0 (pixel centres at integers).
inline float bilinear(const cv::Mat& img, float u, float v) {
  const int u0 = static_cast<int>(u), v0 = static_cast<int>(v);  // truncation = floor for ≥ 0
  const float a = u - static_cast<float>(u0), b = v - static_cast<float>(v0);
  const float* r0 = img.ptr<float>(v0);
  const float* r1 = img.ptr<float>(v0 + 1);
  return (1 - b) * ((1 - a) * r0[u0] + a * r0[u0 + 1]) + b * ((1 - a) * r1[u0] + a * r1[u0 + 1]);
}

// Least-squares polynomial of `degree` in the frame index through the poses of a set
// (registration.h): translations directly, rotations as rotation vectors relative to the
// reference pose (small within a set).
void smooth_poses(std::vector<geometry::Pose3>& poses, int ref, int degree) {
  const int n = static_cast<int>(poses.size());
  if (degree < 0) return;
  // Fixed maximum sizes: no heap allocation per set.
  using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 32, 6>;
  Mat A(n, degree + 1), Y(n, 6);
  const Eigen::Matrix3d R_ref = poses[static_cast<std::size_t>(ref)].linear();
  for (int i = 0; i < n; ++i) {
    const double k = i - ref;
    for (int d = 0; d <= degree; ++d) A(i, d) = std::pow(k, d);
    const geometry::Pose3& T = poses[static_cast<std::size_t>(i)];
    const Eigen::AngleAxisd aa(R_ref.transpose() * T.linear());
    Y.row(i).head<3>() = T.translation().transpose();
    Y.row(i).tail<3>() = (aa.angle() * aa.axis()).transpose();
  }
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 4, 4> AtA = A.transpose() * A;
  const Mat AtY = A.transpose() * Y;
  const Mat C = AtA.ldlt().solve(AtY);
  const Mat F = A * C;
  for (int i = 0; i < n; ++i) {
    geometry::Pose3& T = poses[static_cast<std::size_t>(i)];
    const Eigen::Vector3d w = F.row(i).tail<3>().transpose();
    const double angle = w.norm();
    const Eigen::Matrix3d dR = angle > 0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix()
                                         : Eigen::Matrix3d::Identity();
    T.linear() = R_ref * dR;
    T.translation() = F.row(i).head<3>().transpose();
  }
}

}  // namespace

void Registration::begin_set(RegisteredSet& out, const Slot** set, SampleLocations* where) const {
  const int n = config_.set_size;
  // Slots in time order: oldest at next_.
  for (int i = 0; i < n; ++i) set[i] = slots_[(next_ + static_cast<std::size_t>(i)) % slots_.size()].get();
  const Slot& ref = *set[n / 2];
  const int w = pinhole_.width(), h = pinhole_.height();
  const std::size_t np = static_cast<std::size_t>(w) * h;
  out.width = w;
  out.height = h;
  out.n = n;
  out.reference_frame_id = ref.frame_id;
  out.values.resize(np * n);
  out.valid.assign(np, 0);
  out.triangle_id.resize(np);
  out.point.resize(np);
  out.normal.resize(np);
  out.T_part_camera.resize(n);
  out.led.resize(n);
  out.frame_id.resize(n);
  for (int i = 0; i < n; ++i) {
    out.T_part_camera[i] = set[i]->T_part_camera;
    out.led[i] = set[i]->led;
    out.frame_id[i] = set[i]->frame_id;
  }
  smooth_poses(out.T_part_camera, n / 2, config_.pose_smoothing_degree);
  // The reference was projected with its reported pose: move its surface points with it to the
  // smoothed pose (the correction is ~0.05 mm; the points stay on the surface to that order).
  const geometry::Pose3 dT = out.T_part_camera[static_cast<std::size_t>(n / 2)] * ref.T_camera_part;
  const Eigen::Matrix3f dR = dT.linear().cast<float>();
  const Eigen::Vector3f dt = dT.translation().cast<float>();
  const ProjectionBuffers& rb = ref.buffers;
  for (std::size_t p = 0; p < np; ++p) {
    out.triangle_id[p] = rb.triangle_id[p];
    if (rb.triangle_id[p] < 0) continue;
    out.point[p] = dR * rb.point(p) + dt;
    out.normal[p] = dR * rb.normal(p);
  }
  if (where) where->uv.assign(np * n, Eigen::Vector2f(NAN, NAN));
}

SetStatus Registration::register_latest(RegisteredSet& out, SampleLocations* where) {
  const int n = config_.set_size;
  if (filled_ < slots_.size()) return SetStatus::kNotEnoughFrames;
  const Slot* set[32];
  begin_set(out, set, where);
  const int w = pinhole_.width(), h = pinhole_.height();
  const std::size_t np = static_cast<std::size_t>(w) * h;
  const auto& k = camera_.intrinsics();
  const auto& d = k.distortion;
  const float umax = static_cast<float>(w - 1 - config_.border_px);
  const float vmax = static_cast<float>(h - 1 - config_.border_px);
  const float umin = static_cast<float>(config_.border_px), vmin = umin;
  const float tol = static_cast<float>(config_.occlusion_tolerance_m);
  Eigen::Matrix3f R[32];
  Eigen::Vector3f t[32];
  for (int i = 0; i < n; ++i) {
    const geometry::Pose3 T_camera_part = out.T_part_camera[static_cast<std::size_t>(i)].inverse();
    R[i] = T_camera_part.linear().cast<float>();
    t[i] = T_camera_part.translation().cast<float>();
  }
  // Float constants of the camera model (the per-pixel work below is all float).
  const float fx = static_cast<float>(k.fx), fy = static_cast<float>(k.fy);
  const float cx = static_cast<float>(k.cx), cy = static_cast<float>(k.cy);
  const float k1 = static_cast<float>(d.k1), k2 = static_cast<float>(d.k2), k3 = static_cast<float>(d.k3);
  const float p1 = static_cast<float>(d.p1), p2 = static_cast<float>(d.p2);
  const float wlim = static_cast<float>(w) - 0.5f, hlim = static_cast<float>(h) - 0.5f;
  const float* depth[32];
  for (int i = 0; i < n; ++i) depth[i] = set[i]->buffers.depth_m.data();
  std::size_t num_valid = 0;
  for (std::size_t p = 0; p < np; ++p) {
    if (out.triangle_id[p] < 0) continue;
    const Eigen::Vector3f X = out.point[p];
    bool ok = true;
    float* vals = &out.values[p * n];
    for (int i = 0; i < n && ok; ++i) {
      const Eigen::Vector3f Xc = R[i] * X + t[i];
      if (!(Xc.z() > 0)) { ok = false; break; }
      const float iz = 1.0f / Xc.z();
      const float x = Xc.x() * iz, y = Xc.y() * iz;
      // Occlusion: depth buffer of image i at the undistorted pinhole pixel (nearest).
      const float uf = fx * x + cx, vf = fy * y + cy;
      if (!(uf > -0.5f && vf > -0.5f && uf < wlim && vf < hlim)) { ok = false; break; }
      const std::size_t q = static_cast<std::size_t>(static_cast<int>(vf + 0.5f)) * w +
                            static_cast<std::size_t>(static_cast<int>(uf + 0.5f));
      if (Xc.z() > depth[i][q] + tol) { ok = false; break; }
      // Sample the distorted image.
      const float r2 = x * x + y * y;
      const float radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const float xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
      const float yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
      const float u = fx * xd + cx, v = fy * yd + cy;
      if (!(u >= umin && u <= umax && v >= vmin && v <= vmax)) { ok = false; break; }
      vals[i] = bilinear(set[i]->image, u, v);
      if (where) where->uv[p * n + i] = Eigen::Vector2f(u, v);
    }
    if (ok) {
      out.valid[p] = 1;
      ++num_valid;
    }
  }
  out.num_valid = num_valid;
  ++counters_.sets;
  return SetStatus::kOk;
}

SetStatus Registration::register_latest_planar(RegisteredSet& out, SampleLocations* where) {
  const int n = config_.set_size;
  if (filled_ < slots_.size()) return SetStatus::kNotEnoughFrames;
  const Slot* set[32];
  begin_set(out, set, where);
  const Slot& ref = *set[n / 2];
  const int w = pinhole_.width(), h = pinhole_.height();
  const std::size_t np = static_cast<std::size_t>(w) * h;
  // Median depth of the reference view: the plane the baseline assumes.
  std::vector<float> depths;
  depths.reserve(np / 16 + 1);
  for (std::size_t p = 0; p < np; p += 16) {
    if (out.triangle_id[p] >= 0) depths.push_back(ref.buffers.depth_m[p]);
  }
  if (depths.empty()) {
    out.num_valid = 0;
    ++counters_.sets;
    return SetStatus::kOk;
  }
  std::nth_element(depths.begin(), depths.begin() + static_cast<long>(depths.size() / 2), depths.end());
  const double z0 = depths[depths.size() / 2];
  const auto& k = camera_.intrinsics();
  Eigen::Vector2d shift[32];
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d d =
        ref.T_part_camera.linear().transpose() * (set[i]->T_part_camera.translation() - ref.T_part_camera.translation());
    shift[i] = Eigen::Vector2d(-k.fx * d.x() / z0, -k.fy * d.y() / z0);
  }
  const float lo = static_cast<float>(config_.border_px);
  const float umax = static_cast<float>(w - 1 - config_.border_px);
  const float vmax = static_cast<float>(h - 1 - config_.border_px);
  std::size_t num_valid = 0;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * w + u;
      if (out.triangle_id[p] < 0) continue;
      // Where the reference pixel lies in the distorted reference image.
      const Eigen::Vector2d uv_ref = camera_.to_pixel(camera_.distort(pinhole_.to_normalized({u, v})));
      bool ok = true;
      for (int i = 0; i < n && ok; ++i) {
        const float su = static_cast<float>(uv_ref.x() + shift[i].x());
        const float sv = static_cast<float>(uv_ref.y() + shift[i].y());
        if (!(su >= lo && su <= umax && sv >= lo && sv <= vmax)) {
          ok = false;
          break;
        }
        out.values[p * n + i] = bilinear(set[i]->image, su, sv);
        if (where) where->uv[p * n + i] = Eigen::Vector2f(su, sv);
      }
      if (ok) {
        out.valid[p] = 1;
        ++num_valid;
      }
    }
  }
  out.num_valid = num_valid;
  ++counters_.sets;
  return SetStatus::kOk;
}

}  // namespace cfrp::mapping
