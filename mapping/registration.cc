#include "mapping/registration.h"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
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
  // The image smoothed by a Gaussian of smoothed_sigma for the refinement's B-spline samples
  // (sample_subset()), where the box and the B-spline leave some of σ to add; made the first
  // time a set asks for it; smoothed_sigma < 0: not made for this frame yet.
  cv::Mat smoothed;
  float smoothed_sigma = -1;
};

const char* to_string(SetStatus s) {
  switch (s) {
    case SetStatus::kOk: return "ok";
    case SetStatus::kNotEnoughFrames: return "not enough frames";
    case SetStatus::kBadImage: return "bad image";
    case SetStatus::kBadPose: return "bad pose";
    case SetStatus::kProjectorError: return "projector error";
    case SetStatus::kNotLatestSet: return "not the latest registered set";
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
  if (!(pose_noise_m > 0 && pose_noise_m < 0.01)) e.push_back("pose_noise_mm must be in (0, 10)");
  if (!(pose_noise_rad > 0 && pose_noise_rad < 0.1)) e.push_back("pose_noise_deg must be in (0, 5.7)");
  if (pose_smoothing_degree < -1 || pose_smoothing_degree > 3 || pose_smoothing_degree + 1 >= set_size) {
    e.push_back("pose_smoothing_degree must be in [-1, 3] and below set_size - 1");
  }
  if (pose_smoothing_window < 0 || pose_smoothing_window > 64) {
    e.push_back("pose_smoothing_window must be in [0, 64] frames");
  }
  if (grid_step_px < 1 || grid_step_px > 4) e.push_back("grid_step_px must be in [1, 4]");
  return e;
}

Registration::Registration(const geometry::TriangleMesh& mesh,
                           const geometry::PinholeCamera& camera, const RegistrationConfig& config)
    : mesh_(mesh), camera_(camera), pinhole_(camera.undistorted()), grid_(pinhole_), config_(config) {
  geometry::throw_if_invalid(config.validate(), "registration config");
  if (config.grid_step_px > 1) {
    // Pixel (x, y) of this camera is the ray of reference pixel (kx + o, ky + o).
    geometry::CameraIntrinsics g = pinhole_.intrinsics();
    const int k = config.grid_step_px;
    const double o = static_cast<double>((k - 1) / 2);  // RegisteredSet::reference_pixel()
    g.width /= k, g.height /= k;
    g.fx /= k, g.fy /= k;
    g.cx = (g.cx - o) / k, g.cy = (g.cy - o) / k;
    grid_ = geometry::PinholeCamera(g);
  }
  projector_ = make_surface_projector(config.projector, mesh);
  for (int i = 0; i < config.set_size; ++i) slots_.push_back(std::make_unique<Slot>());
  const auto window =
      static_cast<std::size_t>(std::max(config.pose_smoothing_window, config.set_size));
  pose_ring_.resize(window);
  pose_ring_id_.resize(window);
  pose_window_.resize(window);
  pose_window_k_.resize(window);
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
  pose_filled_ = 0;
  return status;
}

namespace {

// out = K ⊗ K ∗ in for a symmetric kernel of 2r + 1 taps (k[d] the weight at ±d, d = 0…r),
// separable, borders repeated; `out` may be `in`, `tmp` is scratch of the same size (no
// allocation once sized: OpenCV's separable filters set up their buffers on every call, and
// this runs once per frame in the steady state).
void symmetric_filter(const cv::Mat& in, cv::Mat& out, const float* k, int r, cv::Mat& tmp) {
  const int w = in.cols, h = in.rows;
  tmp.create(h, w, CV_32FC1);
  for (int v = 0; v < h; ++v) {
    const float* x = in.ptr<float>(v);
    float* t = tmp.ptr<float>(v);
    for (int u = 0; u < w; ++u) {
      float acc = k[0] * x[u];
      if (u >= r && u + r < w) {
        for (int d = 1; d <= r; ++d) acc += k[d] * (x[u - d] + x[u + d]);
      } else {
        for (int d = 1; d <= r; ++d) acc += k[d] * (x[std::max(u - d, 0)] + x[std::min(u + d, w - 1)]);
      }
      t[u] = acc;
    }
  }
  out.create(h, w, CV_32FC1);
  for (int v = 0; v < h; ++v) {
    float* o = out.ptr<float>(v);
    const float* c = tmp.ptr<float>(v);
    for (int u = 0; u < w; ++u) o[u] = k[0] * c[u];
    for (int d = 1; d <= r; ++d) {
      const float* a = tmp.ptr<float>(std::max(v - d, 0));
      const float* b = tmp.ptr<float>(std::min(v + d, h - 1));
      for (int u = 0; u < w; ++u) o[u] += k[d] * (a[u] + b[u]);
    }
  }
}

// The centred box of RegistrationConfig::grid_step_px = n ≥ 2 (odd n: n taps; even n: n + 1,
// the end ones at half weight) as half a symmetric kernel: r = n / 2.
int box_kernel(int n, float* k) {
  const int r = n / 2;
  for (int d = 0; d <= r; ++d) k[d] = 1.0f / static_cast<float>(n);
  if (n % 2 == 0) k[r] *= 0.5f;
  return r;
}

// A Gaussian of σ as half a symmetric kernel (±3σ, normalised); r ≤ 24.
int gaussian_kernel(float sigma, float* k) {
  const int r = std::clamp(static_cast<int>(std::ceil(3 * sigma)), 1, 24);
  float sum = 0;
  for (int d = 0; d <= r; ++d) {
    k[d] = std::exp(-0.5f * static_cast<float>(d * d) / (sigma * sigma));
    sum += d == 0 ? k[d] : 2 * k[d];
  }
  for (int d = 0; d <= r; ++d) k[d] /= sum;
  return r;
}

}  // namespace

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
  if (config_.grid_step_px > 1) {
    float k[4];
    const int r = box_kernel(config_.grid_step_px, k);
    symmetric_filter(s.image, s.image, k, r, filter_tmp_);
  }
  s.smoothed_sigma = -1;
  s.T_part_camera = f.T_part_camera;
  s.T_camera_part = f.T_part_camera.inverse();
  s.led = f.led;
  s.frame_id = f.frame_id;
  if (projector_->project(grid_, f.T_part_camera, ProjectionMode::kSurfaceWithNormals,
                          s.buffers) != ProjectionStatus::kOk) {
    std::uint64_t unused = 0;
    return reject(SetStatus::kProjectorError, unused);
  }
  next_ = (next_ + 1) % slots_.size();
  filled_ = std::min(filled_ + 1, slots_.size());
  pose_ring_[pose_next_] = f.T_part_camera;
  pose_ring_id_[pose_next_] = f.frame_id;
  pose_next_ = (pose_next_ + 1) % pose_ring_.size();
  pose_filled_ = std::min(pose_filled_ + 1, pose_ring_.size());
  return SetStatus::kOk;
}

namespace {

// Least-squares polynomial of `degree` in the frame index through the poses of a set
// (registration.h): translations directly, rotations as rotation vectors relative to the
// reference pose (small within a set). `k`, if given, holds each pose's frame offset from the
// reference (default: i − ref).
// Returns false (poses unchanged) when the fit's residuals are larger than the configured pose
// noise explains (mean square per coordinate > 2 σ² for the translations or the rotations, with
// the residual's degrees of freedom): then the motion within the set is not a polynomial of that
// degree (fast motion over curved parts: a 28 mm set at 0.5 m/s) and smoothing would bias it.
bool smooth_poses(std::vector<geometry::Pose3>& poses, int ref, int degree, double noise_m,
                  double noise_rad, const double* k_of = nullptr) {
  const int n = static_cast<int>(poses.size());
  if (degree < 0) return false;
  // Fixed maximum sizes (64 frames: the longest window): no heap allocation per set.
  using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 64, 6>;
  Mat A(n, degree + 1), Y(n, 6);
  const Eigen::Matrix3d R_ref = poses[static_cast<std::size_t>(ref)].linear();
  for (int i = 0; i < n; ++i) {
    const double k = k_of ? k_of[i] : i - ref;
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
  const double dof = 3.0 * (n - degree - 1);
  const double ms_t = (Y.leftCols<3>() - F.leftCols<3>()).squaredNorm() / dof;
  const double ms_r = (Y.rightCols<3>() - F.rightCols<3>()).squaredNorm() / dof;
  if (ms_t > 2 * noise_m * noise_m || ms_r > 2 * noise_rad * noise_rad) return false;
  for (int i = 0; i < n; ++i) {
    geometry::Pose3& T = poses[static_cast<std::size_t>(i)];
    const Eigen::Vector3d w = F.row(i).tail<3>().transpose();
    const double angle = w.norm();
    const Eigen::Matrix3d dR = angle > 0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix()
                                         : Eigen::Matrix3d::Identity();
    T.linear() = R_ref * dR;
    T.translation() = F.row(i).head<3>().transpose();
  }
  return true;
}

}  // namespace

// The set's poses (time order) replaced by the polynomial over the pose window, else over the
// set alone (RegistrationConfig::pose_smoothing_window); false: kept as reported.
bool Registration::smooth_set_poses(std::vector<geometry::Pose3>& poses) {
  const int n = config_.set_size;
  // The window, oldest first, ending with the set (its last n poses): from the newest frame
  // back while the ids decrease and stay within the window's span.
  const std::size_t size = pose_ring_.size();
  const auto ring_at = [&](std::size_t back) { return (pose_next_ + size - 1 - back) % size; };
  const std::uint64_t newest_id = pose_ring_id_[ring_at(0)];
  std::size_t wn = 0;
  while (wn < pose_filled_) {
    const std::uint64_t id = pose_ring_id_[ring_at(wn)];
    if (newest_id - id >= size) break;  // beyond the window's span (or wrapped)
    if (wn > 0 && id >= pose_ring_id_[ring_at(wn - 1)]) break;  // not increasing: a restart
    ++wn;
  }
  if (config_.pose_smoothing_degree >= 0 && wn > static_cast<std::size_t>(n)) {
    pose_window_.resize(wn);  // ≤ the capacity reserved at construction: no allocation
    pose_window_k_.resize(wn);
    const std::uint64_t ref_id = pose_ring_id_[ring_at(static_cast<std::size_t>(n - 1 - n / 2))];
    for (std::size_t k = 0; k < wn; ++k) {
      const std::size_t j = ring_at(wn - 1 - k);
      pose_window_[k] = pose_ring_[j];
      pose_window_k_[k] = static_cast<double>(static_cast<std::int64_t>(pose_ring_id_[j] - ref_id));
    }
    const int ref_in_window = static_cast<int>(wn) - n + n / 2;
    if (smooth_poses(pose_window_, ref_in_window, config_.pose_smoothing_degree,
                     config_.pose_noise_m, config_.pose_noise_rad, pose_window_k_.data())) {
      std::copy(pose_window_.end() - n, pose_window_.end(), poses.begin());
      return true;
    }
  }
  return smooth_poses(poses, n / 2, config_.pose_smoothing_degree, config_.pose_noise_m,
                      config_.pose_noise_rad);
}

void Registration::window(const Slot** set) const {
  const int n = config_.set_size;
  for (int i = 0; i < n; ++i) set[i] = slots_[(next_ + static_cast<std::size_t>(i)) % slots_.size()].get();
}

void Registration::begin_set(RegisteredSet& out, const Slot** set, SampleLocations* where) {
  const int n = config_.set_size;
  window(set);  // time order: oldest at next_
  const Slot& ref = *set[n / 2];
  const int step = config_.grid_step_px;
  const int w = pinhole_.width() / step, h = pinhole_.height() / step;
  const std::size_t np = static_cast<std::size_t>(w) * h;
  out.width = w;
  out.height = h;
  out.step = step;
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
  out.poses_smoothed = smooth_set_poses(out.T_part_camera);
  // The reference was projected with its reported pose: move its surface points with it to the
  // smoothed pose (the correction is ~0.05 mm; the points stay on the surface to that order).
  const geometry::Pose3 dT = out.T_part_camera[static_cast<std::size_t>(n / 2)] * ref.T_camera_part;
  const Eigen::Matrix3f dR = dT.linear().cast<float>();
  const Eigen::Vector3f dt = dT.translation().cast<float>();
  const ProjectionBuffers& rb = ref.buffers;
  for (std::size_t p = 0; p < np; ++p) {  // the frames are projected on the set's grid
    out.triangle_id[p] = rb.triangle_id[p];
    if (rb.triangle_id[p] < 0) continue;
    out.point[p] = dR * rb.point(p) + dt;
    out.normal[p] = dR * rb.normal(p);
  }
  if (where) where->uv.assign(np * n, Eigen::Vector2f(NAN, NAN));
}

namespace {

// Camera constants of the forward projection (float: the per-pixel work is all float).
struct ForwardCamera {
  float fx, fy, cx, cy, k1, k2, k3, p1, p2;
  float dfx, dfy, dcx, dcy;      // the depth buffers' pinhole camera (the set's grid)
  float wlim, hlim;              // its bounds for the depth lookup: (−½, w − ½)
  int depth_width, depth_height;
  float umin, umax, vmin, vmax;  // sampling window in the distorted image (border_px)
  float tol;                     // occlusion tolerance, m
  int width, height;
};

// One image of the set.
struct ForwardView {
  float R[9], t[3];  // T_camera_part
  const float* image;
  int stride;          // floats per image row
  const float* depth;  // camera Z per pinhole pixel (+inf: no surface)
  float du = 0, dv = 0;  // shift added to the distorted sample position (resample_latest)
};

// v inside [lo, hi], and lo for NaN (so the float-to-int conversions below are always defined).
[[gnu::always_inline]] inline float clamp_low_nan(float v, float lo, float hi) {
  return v > lo ? (v < hi ? v : hi) : lo;
}

// Forward-projects `count` part-frame points (structure of arrays) into one image: occlusion test
// against the image's depth buffer (nearest pinhole pixel), lens distortion, bilinear sample.
// ok[j] is cleared where the point is behind the camera, outside the image, occluded or outside
// the sampling window; value[j] is the sample (meaningless where the test failed), (u[j], v[j])
// the distorted sample position, NaN where the test failed. Branch-free over the points, so the
// compiler vectorises it (gathers) for the widest ISA of the machine.
// kSample = false: only the tests and the positions (value untouched; the caller samples the
// image itself).
template <bool kSample>
[[gnu::always_inline]] inline void forward_project_impl(
    const ForwardCamera& c, const ForwardView& view, int count, const float* __restrict X,
    const float* __restrict Y, const float* __restrict Z, std::int32_t* __restrict ok,
    float* __restrict value, float* __restrict su, float* __restrict sv) {
  const float r0 = view.R[0], r1 = view.R[1], r2 = view.R[2], r3 = view.R[3], r4 = view.R[4];
  const float r5 = view.R[5], r6 = view.R[6], r7 = view.R[7], r8 = view.R[8];
  const float t0 = view.t[0], t1 = view.t[1], t2 = view.t[2];
  const float fx = c.fx, fy = c.fy, cx = c.cx, cy = c.cy;
  const float k1 = c.k1, k2 = c.k2, k3 = c.k3, p1 = c.p1, p2 = c.p2;
  const float* __restrict img = view.image;
  const float* __restrict dep = view.depth;
  const int stride = view.stride, dw = c.depth_width;
  const float dfx = c.dfx, dfy = c.dfy, dcx = c.dcx, dcy = c.dcy;
  const float qu_max = static_cast<float>(c.depth_width - 1), qv_max = static_cast<float>(c.depth_height - 1);
  const float su_max = static_cast<float>(c.width - 2), sv_max = static_cast<float>(c.height - 2);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int j = 0; j < count; ++j) {
    const float xc = r0 * X[j] + r1 * Y[j] + r2 * Z[j] + t0;
    const float yc = r3 * X[j] + r4 * Y[j] + r5 * Z[j] + t1;
    const float zc = r6 * X[j] + r7 * Y[j] + r8 * Z[j] + t2;
    const bool front = zc > 0;
    const float iz = 1.0f / (front ? zc : 1.0f);
    const float x = xc * iz, y = yc * iz;
    // Occlusion: depth buffer of the image at the undistorted pinhole pixel of the set's grid
    // (nearest).
    const float uf = dfx * x + dcx, vf = dfy * y + dcy;
    const bool inside = (uf > -0.5f) & (vf > -0.5f) & (uf < c.wlim) & (vf < c.hlim);
    const int qu = static_cast<int>(clamp_low_nan(uf + 0.5f, 0.0f, qu_max));
    const int qv = static_cast<int>(clamp_low_nan(vf + 0.5f, 0.0f, qv_max));
    const bool visible = !(zc > dep[qv * dw + qu] + c.tol);
    // Sample the distorted image.
    const float rr = x * x + y * y;
    const float radial = 1 + rr * (k1 + rr * (k2 + rr * k3));
    const float xd = x * radial + 2 * p1 * x * y + p2 * (rr + 2 * x * x);
    const float yd = y * radial + p1 * (rr + 2 * y * y) + 2 * p2 * x * y;
    const float u = fx * xd + cx + view.du, v = fy * yd + cy + view.dv;
    const bool sampled = (u >= c.umin) & (u <= c.umax) & (v >= c.vmin) & (v <= c.vmax);
    const float uc = clamp_low_nan(u, 0.0f, su_max), vc = clamp_low_nan(v, 0.0f, sv_max);
    const int u0 = static_cast<int>(uc), v0 = static_cast<int>(vc);  // truncation = floor (≥ 0)
    const float a = uc - static_cast<float>(u0), b = vc - static_cast<float>(v0);
    const bool pass = front & inside & visible & sampled;
    ok[j] = pass ? ok[j] : 0;
    su[j] = pass ? u : nan;
    sv[j] = pass ? v : nan;
    if constexpr (!kSample) continue;
    const int q = v0 * stride + u0;
    const float i00 = img[q], i01 = img[q + 1], i10 = img[q + stride], i11 = img[q + stride + 1];
    value[j] = (1 - b) * ((1 - a) * i00 + a * i01) + b * ((1 - a) * i10 + a * i11);
  }
}

__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"))) void forward_project(
    const ForwardCamera& c, const ForwardView& view, int count, const float* __restrict X,
    const float* __restrict Y, const float* __restrict Z, std::int32_t* __restrict ok,
    float* __restrict value, float* __restrict su, float* __restrict sv) {
  forward_project_impl<true>(c, view, count, X, Y, Z, ok, value, su, sv);
}

// The tests and positions alone (the smoothed subset samples the image itself).
void forward_project_positions(const ForwardCamera& c, const ForwardView& view, int count,
                               const float* X, const float* Y, const float* Z, std::int32_t* ok,
                               float* su, float* sv) {
  forward_project_impl<false>(c, view, count, X, Y, Z, ok, nullptr, su, sv);
}

// The bilinear sample of a CV_32FC1 image at (u, v) inside [0, w − 1] × [0, h − 1] and the
// derivatives of its cell (the sample forward_project() takes).
void bilinear_sample(const cv::Mat& img, float u, float v, float& value, float& gu, float& gv) {
  const float uc = std::min(u, static_cast<float>(img.cols - 2)), vc = std::min(v, static_cast<float>(img.rows - 2));
  const int u0 = static_cast<int>(uc), v0 = static_cast<int>(vc);
  const float a = uc - static_cast<float>(u0), b = vc - static_cast<float>(v0);
  const float* r0 = img.ptr<float>(v0);
  const float* r1 = img.ptr<float>(v0 + 1);
  const float i00 = r0[u0], i01 = r0[u0 + 1], i10 = r1[u0], i11 = r1[u0 + 1];
  value = (1 - b) * ((1 - a) * i00 + a * i01) + b * ((1 - a) * i10 + a * i11);
  gu = (1 - b) * (i01 - i00) + b * (i11 - i10);
  gv = (1 - a) * (i10 - i00) + a * (i11 - i01);
}

// The cubic B-spline of a CV_32FC1 image (its pixels the control points: a smooth function of
// the position, C², that adds a blur of 1/3 px² per axis) at (u, v), and its derivatives with
// respect to (u, v); rows and columns outside the image repeat its border.
void bspline_sample(const cv::Mat& img, float u, float v, float& value, float& gu, float& gv) {
  const int u0 = static_cast<int>(std::floor(u)), v0 = static_cast<int>(std::floor(v));
  const auto weights = [](float t, float* w, float* dw) {
    const float s = 1 - t, t2 = t * t;
    w[0] = s * s * s / 6, w[1] = (3 * t2 * t - 6 * t2 + 4) / 6;
    w[2] = (-3 * t2 * t + 3 * t2 + 3 * t + 1) / 6, w[3] = t2 * t / 6;
    dw[0] = -0.5f * s * s, dw[1] = 1.5f * t2 - 2 * t, dw[2] = -1.5f * t2 + t + 0.5f, dw[3] = 0.5f * t2;
  };
  float wu[4], dwu[4], wv[4], dwv[4];
  weights(u - static_cast<float>(u0), wu, dwu);
  weights(v - static_cast<float>(v0), wv, dwv);
  int cols[4];
  for (int t = 0; t < 4; ++t) cols[t] = std::clamp(u0 - 1 + t, 0, img.cols - 1);
  float s = 0, su = 0, sv = 0;
  for (int tv = 0; tv < 4; ++tv) {
    const float* r = img.ptr<float>(std::clamp(v0 - 1 + tv, 0, img.rows - 1));
    float row = 0, drow = 0;
    for (int tu = 0; tu < 4; ++tu) row += wu[tu] * r[cols[tu]], drow += dwu[tu] * r[cols[tu]];
    s += wv[tv] * row, su += wv[tv] * drow, sv += dwv[tv] * row;
  }
  value = s, gu = su, gv = sv;
}

}  // namespace

namespace {

// `camera`: the full camera (w × h, distorted) the images are sampled in; `grid`: the pinhole
// camera of the depth buffers (the set's grid).
ForwardCamera make_forward_camera(const geometry::PinholeCamera& camera, const geometry::PinholeCamera& grid,
                                  const RegistrationConfig& config, int w, int h) {
  const auto& k = camera.intrinsics();
  const auto& g = grid.intrinsics();
  const auto& d = k.distortion;
  ForwardCamera c;
  c.fx = static_cast<float>(k.fx), c.fy = static_cast<float>(k.fy);
  c.cx = static_cast<float>(k.cx), c.cy = static_cast<float>(k.cy);
  c.k1 = static_cast<float>(d.k1), c.k2 = static_cast<float>(d.k2), c.k3 = static_cast<float>(d.k3);
  c.p1 = static_cast<float>(d.p1), c.p2 = static_cast<float>(d.p2);
  c.dfx = static_cast<float>(g.fx), c.dfy = static_cast<float>(g.fy);
  c.dcx = static_cast<float>(g.cx), c.dcy = static_cast<float>(g.cy);
  c.depth_width = g.width, c.depth_height = g.height;
  c.wlim = static_cast<float>(g.width) - 0.5f, c.hlim = static_cast<float>(g.height) - 0.5f;
  c.umin = static_cast<float>(config.border_px), c.vmin = c.umin;
  c.umax = static_cast<float>(w - 1 - config.border_px);
  c.vmax = static_cast<float>(h - 1 - config.border_px);
  c.tol = static_cast<float>(config.occlusion_tolerance_m);
  c.width = w, c.height = h;
  return c;
}

ForwardView make_forward_view(const geometry::Pose3& T_part_camera, const cv::Mat& image,
                              const std::vector<float>& depth, const Eigen::Vector2f& shift) {
  const geometry::Pose3 T_camera_part = T_part_camera.inverse();
  ForwardView view;
  for (int r = 0; r < 3; ++r) {
    for (int col = 0; col < 3; ++col) view.R[3 * r + col] = static_cast<float>(T_camera_part.linear()(r, col));
    view.t[r] = static_cast<float>(T_camera_part.translation()[r]);
  }
  view.image = image.ptr<float>(0);
  view.stride = static_cast<int>(image.step1());
  view.depth = depth.data();
  view.du = shift.x(), view.dv = shift.y();
  return view;
}

}  // namespace


SetStatus Registration::register_latest(RegisteredSet& out, SampleLocations* where) {
  const int n = config_.set_size;
  if (filled_ < slots_.size()) return SetStatus::kNotEnoughFrames;
  const Slot* set[32];
  begin_set(out, set, where);
  out.sample_shift_px.assign(static_cast<std::size_t>(n), Eigen::Vector2f::Zero());
  const std::size_t np = static_cast<std::size_t>(out.width) * static_cast<std::size_t>(out.height);
  // The reference pixels that hit the mesh, as structure of arrays (no allocation once sized).
  fp_pixel_.resize(np), fp_ok_.resize(np), fp_x_.resize(np), fp_y_.resize(np), fp_z_.resize(np);
  fp_value_.resize(np * static_cast<std::size_t>(n)), fp_u_.resize(np), fp_v_.resize(np);
  int m = 0;
  for (std::size_t p = 0; p < np; ++p) {
    if (out.triangle_id[p] < 0) continue;
    fp_pixel_[m] = static_cast<std::int32_t>(p);
    fp_x_[m] = out.point[p].x(), fp_y_[m] = out.point[p].y(), fp_z_[m] = out.point[p].z();
    ++m;
  }
  fp_count_ = m;
  fp_reference_frame_id_ = out.reference_frame_id;
  forward_pass(out, set, where);
  ++counters_.sets;
  return SetStatus::kOk;
}

SetStatus Registration::resample_latest(RegisteredSet& out, std::span<const Eigen::Vector2f> shift_px,
                                        SampleLocations* where) {
  const int n = config_.set_size;
  if (filled_ < slots_.size()) return SetStatus::kNotEnoughFrames;
  const Slot* set[32];
  window(set);
  if (out.n != n || out.reference_frame_id != set[n / 2]->frame_id ||
      fp_reference_frame_id_ != out.reference_frame_id ||
      out.width != pinhole_.width() / config_.grid_step_px ||
      out.height != pinhole_.height() / config_.grid_step_px || shift_px.size() != static_cast<std::size_t>(n)) {
    return SetStatus::kNotLatestSet;
  }
  for (const Eigen::Vector2f& s : shift_px) {
    if (!std::isfinite(s.x()) || !std::isfinite(s.y())) return SetStatus::kBadPose;
  }
  std::copy(shift_px.begin(), shift_px.end(), out.sample_shift_px.begin());
  if (where) where->uv.assign(out.valid.size() * static_cast<std::size_t>(n), Eigen::Vector2f(NAN, NAN));
  forward_pass(out, set, where);
  return SetStatus::kOk;
}

void Registration::forward_pass(RegisteredSet& out, const Slot* const* set, SampleLocations* where) {
  const int n = config_.set_size;
  const int w = pinhole_.width(), h = pinhole_.height();
  const ForwardCamera c = make_forward_camera(camera_, grid_, config_, w, h);
  const int m = fp_count_;
  std::fill(fp_ok_.begin(), fp_ok_.begin() + m, 1);
  const auto un = static_cast<std::size_t>(n);
  for (int i = 0; i < n; ++i) {
    const ForwardView view = make_forward_view(out.T_part_camera[static_cast<std::size_t>(i)], set[i]->image,
                                               set[i]->buffers.depth_m, out.sample_shift_px[static_cast<std::size_t>(i)]);
    // Samples of image i over the hit pixels, image-major; transposed into the pixel-major
    // virtual image once all N are done (one pass over it instead of N strided ones).
    float* value_i = fp_value_.data() + static_cast<std::size_t>(i) * static_cast<std::size_t>(m);
    forward_project(c, view, m, fp_x_.data(), fp_y_.data(), fp_z_.data(), fp_ok_.data(), value_i,
                    fp_u_.data(), fp_v_.data());
    if (where) {
      for (int j = 0; j < m; ++j) {
        where->uv[static_cast<std::size_t>(fp_pixel_[j]) * un + static_cast<std::size_t>(i)] =
            Eigen::Vector2f(fp_u_[j], fp_v_[j]);
      }
    }
  }
  std::fill(out.valid.begin(), out.valid.end(), std::uint8_t{0});
  std::size_t num_valid = 0;
  const auto um = static_cast<std::size_t>(m);
  for (int j = 0; j < m; ++j) {
    const auto p = static_cast<std::size_t>(fp_pixel_[j]);
    float* v = out.values.data() + p * un;
    const float* src = fp_value_.data() + static_cast<std::size_t>(j);
    for (std::size_t i = 0; i < un; ++i) v[i] = src[i * um];
    if (!fp_ok_[j]) continue;
    out.valid[p] = 1;
    ++num_valid;
  }
  out.num_valid = num_valid;
}

void Registration::reserve_subset(std::size_t max_pixels) {
  const std::size_t samples = max_pixels * static_cast<std::size_t>(config_.set_size);
  for (auto* v : {&gr_x_, &gr_y_, &gr_z_}) v->reserve(max_pixels);
  for (auto* v : {&gr_u_, &gr_v_}) v->reserve(samples);
  gr_ok_.reserve(samples);
  sub_pixels_.reserve(max_pixels);
  sub_poses_.reserve(static_cast<std::size_t>(config_.set_size));
}

void Registration::sample_subset(const RegisteredSet& set_in, std::span<const std::int32_t> pixels,
                                 float sigma_px, std::vector<float>& value, std::vector<Eigen::Vector2f>& gradient) {
  const int n = config_.set_size;
  const auto un = static_cast<std::size_t>(n);
  value.assign(pixels.size() * un, 0.0f);
  gradient.assign(pixels.size() * un, Eigen::Vector2f::Zero());
  if (filled_ < slots_.size() || set_in.n != n || pixels.empty() ||
      set_in.sample_shift_px.size() != un) {
    return;
  }
  const Slot* set[32];
  window(set);
  if (set_in.reference_frame_id != set[n / 2]->frame_id) return;  // not this window's set
  const int w = pinhole_.width(), h = pinhole_.height();
  const ForwardCamera c = make_forward_camera(camera_, grid_, config_, w, h);
  const std::size_t k = pixels.size();
  // The projections do not move with the shifts (they are added to the distorted positions):
  // the unshifted positions and the tests other than the sampling window are kept for the next
  // call on the same pixels of the same set (the refinement's steps).
  const bool cached = sub_reference_frame_id_ == set_in.reference_frame_id && sub_pixels_.size() == k &&
                      std::equal(pixels.begin(), pixels.end(), sub_pixels_.begin()) &&
                      std::equal(sub_poses_.begin(), sub_poses_.end(), set_in.T_part_camera.begin(),
                                 set_in.T_part_camera.end(),
                                 [](const geometry::Pose3& a, const geometry::Pose3& b) {
                                   return a.matrix() == b.matrix();
                                 });
  if (!cached) {
    sub_pixels_.assign(pixels.begin(), pixels.end());
    sub_poses_.assign(set_in.T_part_camera.begin(), set_in.T_part_camera.end());
    sub_reference_frame_id_ = set_in.reference_frame_id;
    gr_x_.resize(k), gr_y_.resize(k), gr_z_.resize(k);
    for (std::size_t j = 0; j < k; ++j) {
      const Eigen::Vector3f& X = set_in.point[static_cast<std::size_t>(pixels[j])];
      gr_x_[j] = X.x(), gr_y_[j] = X.y(), gr_z_[j] = X.z();
    }
    // Every test but the window: positions at zero shift, the window taken as the whole image.
    ForwardCamera open = c;
    open.umin = open.vmin = -1e30f, open.umax = open.vmax = 1e30f;
    gr_ok_.assign(k * un, 1);
    gr_u_.resize(k * un), gr_v_.resize(k * un);
    for (int i = 0; i < n; ++i) {
      const ForwardView view = make_forward_view(set_in.T_part_camera[static_cast<std::size_t>(i)], set[i]->image,
                                                 set[i]->buffers.depth_m, Eigen::Vector2f::Zero());
      const std::size_t o = static_cast<std::size_t>(i) * k;
      forward_project_positions(open, view, static_cast<int>(k), gr_x_.data(), gr_y_.data(), gr_z_.data(),
                                gr_ok_.data() + o, gr_u_.data() + o, gr_v_.data() + o);
    }
  }
  // σ is the smoothing in all: the grid step's box has already blurred each image by its
  // variance and the B-spline adds 1/3 px², so a Gaussian adds the rest (none if under
  // 0.05 px²), made once per frame the first time a set samples it.
  const float sigma = std::clamp(sigma_px, 0.0f, 8.0f);
  float gauss = 0;
  if (sigma > 0) {
    float box[4] = {1, 0, 0, 0};
    const int rb = config_.grid_step_px > 1 ? box_kernel(config_.grid_step_px, box) : 0;
    float box_var = 0;
    for (int d = 1; d <= rb; ++d) box_var += 2 * box[d] * static_cast<float>(d * d);
    const float rest = sigma * sigma - box_var - 1.0f / 3.0f;
    gauss = rest > 0.05f ? std::sqrt(rest) : 0.0f;
  }
  for (int i = 0; i < n; ++i) {
    Slot& slot = *slots_[(next_ + static_cast<std::size_t>(i)) % slots_.size()];
    const cv::Mat* image = &slot.image;
    if (gauss > 0) {
      if (slot.smoothed_sigma != gauss) {
        float kernel[25];
        const int r = gaussian_kernel(gauss, kernel);
        symmetric_filter(slot.image, slot.smoothed, kernel, r, filter_tmp_);
        slot.smoothed_sigma = gauss;
      }
      image = &slot.smoothed;
    }
    const Eigen::Vector2f shift = set_in.sample_shift_px[static_cast<std::size_t>(i)];
    const std::size_t o = static_cast<std::size_t>(i) * k;
    for (std::size_t j = 0; j < k; ++j) {
      const float u = gr_u_[o + j] + shift.x(), v = gr_v_[o + j] + shift.y();
      if (!gr_ok_[o + j] || !(u >= c.umin && u <= c.umax && v >= c.vmin && v <= c.vmax)) continue;
      float val, gu, gv;
      if (sigma > 0) {
        bspline_sample(*image, u, v, val, gu, gv);
      } else {
        bilinear_sample(*image, u, v, val, gu, gv);
      }
      value[j * un + static_cast<std::size_t>(i)] = val;
      gradient[j * un + static_cast<std::size_t>(i)] = {gu, gv};
    }
  }
}

SetStatus Registration::register_latest_planar(RegisteredSet& out, SampleLocations* where) {
  const int n = config_.set_size;
  if (filled_ < slots_.size()) return SetStatus::kNotEnoughFrames;
  const Slot* set[32];
  begin_set(out, set, where);
  out.sample_shift_px.assign(static_cast<std::size_t>(n), Eigen::Vector2f::Zero());
  fp_reference_frame_id_ = ~std::uint64_t{0};  // not resampled: resample_latest() refuses it
  const Slot& ref = *set[n / 2];
  const int w = pinhole_.width(), h = pinhole_.height();
  const std::size_t np = ref.buffers.depth_m.size();  // the set's grid
  // Median depth of the reference view: the plane the baseline assumes.
  std::vector<float> depths;
  depths.reserve(np / 16 + 1);
  for (std::size_t p = 0; p < np; p += 16) {
    if (ref.buffers.triangle_id[p] >= 0) depths.push_back(ref.buffers.depth_m[p]);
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
  for (std::size_t p = 0; p < out.valid.size(); ++p) {
    {
      if (out.triangle_id[p] < 0) continue;
      const Eigen::Vector2i q = out.reference_pixel(p);
      const int u = q.x(), v = q.y();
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
        float gu, gv;  // unused
        bilinear_sample(set[i]->image, su, sv, out.values[p * n + i], gu, gv);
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

namespace cfrp::mapping {

int grid_step_for_voxel(double voxel_m, double standoff_m, double fx_px) {
  if (!(voxel_m > 0 && standoff_m > 0 && fx_px > 0)) return 1;
  const double pixel_m = standoff_m / fx_px;
  return std::clamp(static_cast<int>(std::floor(voxel_m / pixel_m + 1e-9)), 1, 4);
}

}  // namespace cfrp::mapping
