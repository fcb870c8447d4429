#include "sim/renderer.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <random>
#include <stdexcept>
#include <thread>

namespace cfrp::sim {
namespace {

// splitmix64: decorrelated per-row seeds from (seed, frame, row).
std::uint64_t mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// x^e with the common small integer exponents done by multiplication (x ≥ 0).
double power(double x, double e, int integer_e) {
  switch (integer_e) {
    case 0:
      return 1.0;
    case 1:
      return x;
    case 2:
      return x * x;
    case 3:
      return x * x * x;
    case 4: {
      const double x2 = x * x;
      return x2 * x2;
    }
    default:
      return std::pow(x, e);
  }
}

// e as an integer in [0, 4] when it is one exactly, else −1 (general pow).
int small_integer(double e) {
  return e >= 0 && e <= 4 && e == std::floor(e) ? static_cast<int>(e) : -1;
}

}  // namespace

// The per-frame constants of the pixel model (renderer.h) and the model itself: render_rows
// draws every pixel from electrons(), expected_electrons() gives it to diagnostics.
struct Renderer::FrameShading {
  FrameShading(const Sensor& sensor, const geometry::Pose3& T_part_camera, int led) {
    const SensorTruth& st = sensor.truth;
    const SensorNominal& sn = sensor.nominal;
    // A perfectly specular fibre pixel at the stand-off, on axis: A = 1, exp(.) = 1, l·f = 0.
    scale_e = st.peak_fraction * st.full_well_e / (1.0 + st.kd_over_ks);
    ambient_e = st.ambient_fraction * st.full_well_e;
    inv_two_sigma2 = 1.0 / (2.0 * st.lobe_sigma_rad * st.lobe_sigma_rad);
    kd_over_ks = st.kd_over_ks;
    resin_albedo = st.resin_albedo;
    // Geometric fall-off relative to the nominal geometry (on-axis point at the stand-off, LED
    // on the nominal ring): F = (r0/r)² · (cos_e / cos_e0)^e, so F = 1 there.
    const double d0 = sn.standoff_m;
    const double r0 = std::hypot(d0 - sn.ring.ring_z_m, sn.ring.radius_m);
    const double cos_e0 = (d0 - sn.ring.ring_z_m) / r0;
    emission_e = sn.ring.emission_exponent;
    emission_int = small_integer(emission_e);
    falloff_scale = r0 * r0 / power(cos_e0, emission_e, emission_int);
    led_part = T_part_camera * st.led_positions_camera[static_cast<std::size_t>(led)];
    axis_part = T_part_camera.linear().col(2);
    gain = st.led_gains[static_cast<std::size_t>(led)];
  }

  // Electrons of a lit surface point X (shading normal n, unit view direction towards the
  // camera, fibre sample fs over the pixel's footprint, vignetting factor of its pixel).
  double electrons(const Eigen::Vector3d& X, const Eigen::Vector3d& n, const Eigen::Vector3d& view,
                   const FibreSample& fs, double vignetting) const {
    const Eigen::Vector3d to_led = led_part - X;
    const double r = to_led.norm();
    const Eigen::Vector3d l = to_led / r;
    const Eigen::Vector3d hv = (l + view).normalized();
    const double hf = hv.dot(fs.direction), lf = l.dot(fs.direction);
    // The LED radiates along the optical axis; -l points from the LED to X.
    const double emission = power(std::max(0.0, -axis_part.dot(l)), emission_e, emission_int);
    const double falloff = falloff_scale / (r * r) * emission * vignetting;
    const double fibre_term = std::exp(-hf * hf * inv_two_sigma2) +
                              kd_over_ks * std::sqrt(std::max(0.0, 1.0 - lf * lf));
    const double cov = fs.footprint_coverage;  // fraction of the footprint on fibre
    const double radiance =
        cov * fs.texture * fibre_term + (1.0 - cov) * resin_albedo * n.dot(l);
    return ambient_e + scale_e * gain * falloff * radiance;
  }

  double scale_e = 0, ambient_e = 0, inv_two_sigma2 = 0, kd_over_ks = 0, resin_albedo = 0;
  double emission_e = 0, falloff_scale = 0, gain = 1;
  int emission_int = 0;
  Eigen::Vector3d led_part, axis_part;
};

double Renderer::expected_electrons(const geometry::Pose3& T_part_camera, int led,
                                    const Eigen::Vector3d& X, const Eigen::Vector3d& n,
                                    const FibreSample& fs) const {
  const int n_leds = static_cast<int>(sensor_.truth.led_positions_camera.size());
  if (led < 0 || led >= n_leds) {
    throw std::invalid_argument("Renderer::expected_electrons: LED index out of range");
  }
  const FrameShading shading(sensor_, T_part_camera, led);
  const Eigen::Vector3d to_camera = T_part_camera.translation() - X;
  const Eigen::Vector3d view = to_camera.normalized();
  const Eigen::Vector3d l = (shading.led_part - X).normalized();
  if (n.dot(l) <= 0) return shading.ambient_e;
  // Vignetting: cos^k of the ray off the optical axis (the same for the distorted pixel).
  const double cos_vig = std::max(0.0, -shading.axis_part.dot(view));
  const double k = sensor_.truth.vignetting_exponent;
  return shading.electrons(X, n, view, fs, power(cos_vig, k, small_integer(k)));
}

Renderer::Renderer(const RayCaster& caster, const FibreField& field, const Sensor& sensor)
    : caster_(caster), field_(field), sensor_(sensor) {
  const geometry::PinholeCamera cam(sensor.nominal.camera);
  rays_camera_ = cam.ray_table();
  // Vignetting depends on the pixel only: cos of its ray off the optical axis (camera +Z).
  const double k = sensor.truth.vignetting_exponent;
  const int k_int = small_integer(k);
  vignetting_.resize(rays_camera_.size());
  for (std::size_t i = 0; i < rays_camera_.size(); ++i) {
    const Eigen::Vector3d rc = rays_camera_[i].cast<double>();
    const double cos_vig = rc.allFinite() ? std::max(0.0, rc.z() / rc.norm()) : 0.0;
    vignetting_[i] = power(cos_vig, k, k_int);
  }
  // Pixel footprint scale: sqrt of each pixel's solid angle Ω (sr), from the ray table by
  // central differences of the unit rays (one-sided at the border; distortion included):
  // Ω ≈ |∂r/∂u × ∂r/∂v|. Where a neighbour is missing, the undistorted pinhole's
  // cos³α / (fx·fy). The footprint on the surface is sqrt(Ω·t² / cos θ) (render_rows).
  const int w = sensor.nominal.camera.width, h = sensor.nominal.camera.height;
  const double fxfy = sensor.nominal.camera.fx * sensor.nominal.camera.fy;
  pixel_scale_.assign(rays_camera_.size(), 0.0f);
  auto ray = [&](int u, int v) {
    return rays_camera_[static_cast<std::size_t>(v) * w + u].cast<double>();
  };
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const Eigen::Vector3d r = ray(u, v);
      if (!r.allFinite()) continue;
      const int u0 = std::max(0, u - 1), u1 = std::min(w - 1, u + 1);
      const int v0 = std::max(0, v - 1), v1 = std::min(h - 1, v + 1);
      const Eigen::Vector3d du = (ray(u1, v) - ray(u0, v)) / std::max(1, u1 - u0);
      const Eigen::Vector3d dv = (ray(u, v1) - ray(u, v0)) / std::max(1, v1 - v0);
      double omega = du.cross(dv).norm();
      if (!std::isfinite(omega) || u1 == u0 || v1 == v0) {
        const double c = std::max(0.0, r.z() / r.norm());
        omega = c * c * c / fxfy;
      }
      pixel_scale_[static_cast<std::size_t>(v) * w + u] = static_cast<float>(std::sqrt(omega));
    }
  }
}

void Renderer::render(const geometry::Pose3& T_part_camera, int led, std::uint64_t frame_index,
                      const RenderOptions& options, cv::Mat& image, FrameTruth* truth) const {
  if (!geometry::is_valid_pose(T_part_camera)) {
    throw std::invalid_argument("Renderer::render: T_part_camera is not a valid rigid transform");
  }
  const int n_leds = static_cast<int>(sensor_.truth.led_positions_camera.size());
  if (led < 0 || led >= n_leds)
    throw std::invalid_argument("Renderer::render: LED index out of range");
  const int w = sensor_.nominal.camera.width, h = sensor_.nominal.camera.height;
  image.create(h, w, CV_16UC1);
  if (truth && options.want_truth) {
    // Every pixel is written by render_rows(): no fill here (the arrays keep their capacity
    // from frame to frame).
    const std::size_t n = static_cast<std::size_t>(w) * h;
    truth->width = w;
    truth->height = h;
    truth->face.resize(n);
    truth->point.resize(n);
    truth->normal.resize(n);
    truth->fibre.resize(n);
    truth->coverage.resize(n);
  } else {
    truth = nullptr;
  }
  // Rows are handed out in chunks from a shared counter (the top and bottom of an image often
  // cost very differently: misses are cheap). The result does not depend on who renders a row.
  constexpr int kRowsPerChunk = 4;
  const int n_chunks = (h + kRowsPerChunk - 1) / kRowsPerChunk;
  const int threads = std::max(1, std::min(options.threads, n_chunks));
  std::atomic<int> next_chunk{0};
  auto work = [&] {
    for (int c = next_chunk.fetch_add(1); c < n_chunks; c = next_chunk.fetch_add(1)) {
      const int r0 = c * kRowsPerChunk, r1 = std::min(h, r0 + kRowsPerChunk);
      render_rows(T_part_camera, led, frame_index, options, r0, r1, image, truth);
    }
  };
  if (threads == 1) {
    work();
    return;
  }
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(threads - 1));
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();  // the calling thread is worker 0
  for (auto& th : pool) th.join();
}

void Renderer::render_rows(const geometry::Pose3& T_part_camera, int led, std::uint64_t frame_index,
                           const RenderOptions& options, int row_begin, int row_end, cv::Mat& image,
                           FrameTruth* truth) const {
  const SensorTruth& st = sensor_.truth;
  const SensorNominal& sn = sensor_.nominal;
  const int w = sn.camera.width;
  const double full_scale_dn = std::pow(2.0, sn.bit_depth) - 1.0;
  const double dn_per_e = full_scale_dn / st.full_well_e;
  const double read_var_e2 = st.read_noise_e * st.read_noise_e;
  const FrameShading shading(sensor_, T_part_camera, led);

  const Eigen::Matrix3d R = T_part_camera.linear();
  const Eigen::Vector3f origin_f = T_part_camera.translation().cast<float>();
  const Eigen::Vector3d& led_part = shading.led_part;

  const auto& mesh = caster_.mesh();
  const auto& faces = mesh.faces();
  const auto& verts = mesh.vertices();
  const auto& cnormals = mesh.corner_normals();  // crease-aware shading normals
  const auto& fnormals = mesh.face_normals();

  // Per packet of eight pixels: primary rays, then the surface and the field at each front hit,
  // then one packet of shadow rays, then shading and noise in pixel order.
  struct Shade {
    Eigen::Vector3d X, n, l, dir;
    double r = 0, n_dot_l = 0;
    FibreSample fs;
    bool front = false, lit = false;
  };
  std::normal_distribution<double> unit_normal(0.0, 1.0);
  Eigen::Vector3f dirs[8];
  bool valid[8];
  RayHit hits[8];
  Shade px[8];
  Eigen::Vector3f shadow_org[8], shadow_dir[8];
  float shadow_near[8], shadow_far[8];
  bool shadow_valid[8], blocked[8];
  for (int v = row_begin; v < row_end; ++v) {
    std::mt19937_64 rng(mix(mix(st.noise_seed ^ mix(frame_index)) ^ static_cast<std::uint64_t>(v)));
    auto* row = image.ptr<std::uint16_t>(v);
    for (int u0 = 0; u0 < w; u0 += 8) {
      const int n_px = std::min(8, w - u0);
      for (int k = 0; k < 8; ++k) {
        const int u = u0 + k;
        valid[k] = u < w;
        dirs[k] = Eigen::Vector3f::UnitZ();
        if (valid[k]) {
          const Eigen::Vector3f& rc = rays_camera_[static_cast<std::size_t>(v) * w + u];
          valid[k] = rc.allFinite();
          if (valid[k]) dirs[k] = (R * rc.cast<double>()).cast<float>();
        }
      }
      caster_.intersect8(origin_f, dirs, valid, hits);
      bool any_shadow = false;
      for (int k = 0; k < 8; ++k) {
        Shade& p = px[k];
        p.front = p.lit = false;
        shadow_valid[k] = false;
        shadow_org[k] = origin_f;
        shadow_dir[k] = Eigen::Vector3f::UnitZ();
        shadow_near[k] = 0.0f;
        shadow_far[k] = 0.0f;
        const RayHit& hit = hits[k];
        if (k >= n_px || !valid[k] || hit.face < 0) continue;
        const Eigen::Vector3i& f = faces[static_cast<std::size_t>(hit.face)];
        const double b1 = hit.u, b2 = hit.v, b0 = 1.0 - b1 - b2;
        const Eigen::Vector3d dir = dirs[k].cast<double>().normalized();
        p.dir = dir;
        const Eigen::Vector3d ng = fnormals[static_cast<std::size_t>(hit.face)].cast<double>();
        p.front = ng.dot(dir) < 0;  // back faces are seen from inside the solid
        if (!p.front) continue;
        // Hit point from the barycentrics (more accurate than origin + t·dir in float).
        p.X = b0 * verts[f[0]].cast<double>() + b1 * verts[f[1]].cast<double>() +
              b2 * verts[f[2]].cast<double>();
        const std::size_t c0 = 3 * static_cast<std::size_t>(hit.face);
        p.n = b0 * cnormals[c0].cast<double>() + b1 * cnormals[c0 + 1].cast<double>() +
              b2 * cnormals[c0 + 2].cast<double>();
        if (p.n.squaredNorm() < 1e-20) p.n = ng;
        p.n.normalize();
        // Pixel footprint on the surface (diameter, m): sqrt(Ω·t²/cos θ), θ the incidence of
        // the view ray on the shading normal (cos θ ≥ 0.1: at most 3.2× the frontal size).
        const double cos_view = std::max(0.1, std::abs(p.n.dot(dir)));
        const double footprint = pixel_scale_[static_cast<std::size_t>(v) * w + u0 + k] *
                                 static_cast<double>(hit.t) / std::sqrt(cos_view);
        p.fs = field_.sample_area(p.X, p.n, hit.face, footprint);
        const Eigen::Vector3d to_led = led_part - p.X;
        p.r = to_led.norm();
        p.l = to_led / p.r;
        p.n_dot_l = p.n.dot(p.l);
        p.lit = p.n_dot_l > 0 && ng.dot(p.l) > 0;
        if (p.lit && st.shadows) {
          shadow_valid[k] = true;
          any_shadow = true;
          shadow_org[k] = (p.X + ng * 1e-6).cast<float>();
          shadow_dir[k] = p.l.cast<float>();
          shadow_near[k] = 1e-5f;
          shadow_far[k] = static_cast<float>(p.r) - 1e-4f;
        }
      }
      if (any_shadow) {
        caster_.occluded8(shadow_org, shadow_dir, shadow_near, shadow_far, shadow_valid, blocked);
        for (int k = 0; k < 8; ++k) {
          if (shadow_valid[k] && blocked[k]) px[k].lit = false;
        }
      }
      for (int k = 0; k < n_px; ++k) {
        const int u = u0 + k;
        const std::size_t idx = static_cast<std::size_t>(v) * w + u;
        const Shade& p = px[k];
        double electrons =
            p.lit ? shading.electrons(p.X, p.n, -p.dir, p.fs, vignetting_[idx]) : shading.ambient_e;
        if (truth) {  // a back face is seen from inside the solid: no surface
          if (p.front) {
            truth->face[idx] = hits[k].face;
            truth->point[idx] = p.X.cast<float>();
            truth->normal[idx] = p.n.cast<float>();
            truth->fibre[idx] = p.fs.direction.cast<float>();
            truth->coverage[idx] = static_cast<float>(p.fs.coverage);
          } else {
            truth->face[idx] = -1;
            truth->point[idx].setZero();
            truth->normal[idx].setZero();
            truth->fibre[idx].setZero();
            truth->coverage[idx] = 0.0f;
          }
        }
        if (options.noise) {
          const double sigma = std::sqrt(read_var_e2 + std::max(0.0, electrons));
          electrons += sigma * unit_normal(rng);
        }
        const double dn = std::round(electrons * dn_per_e);
        row[u] = static_cast<std::uint16_t>(std::clamp(dn, 0.0, full_scale_dn));
      }
    }
  }
}

}  // namespace cfrp::sim
