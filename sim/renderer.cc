#include "sim/renderer.h"

#include <algorithm>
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

}  // namespace

Renderer::Renderer(const RayCaster& caster, const FibreField& field, const Sensor& sensor)
    : caster_(caster), field_(field), sensor_(sensor) {
  const geometry::PinholeCamera cam(sensor.nominal.camera);
  rays_camera_ = cam.ray_table();
}

void Renderer::render(const geometry::Pose3& T_part_camera, int led, std::uint64_t frame_index,
                      const RenderOptions& options, cv::Mat& image, FrameTruth* truth) const {
  if (!geometry::is_valid_pose(T_part_camera)) {
    throw std::invalid_argument("Renderer::render: T_part_camera is not a valid rigid transform");
  }
  const int n_leds = static_cast<int>(sensor_.truth.led_positions_camera.size());
  if (led < 0 || led >= n_leds) throw std::invalid_argument("Renderer::render: LED index out of range");
  const int w = sensor_.nominal.camera.width, h = sensor_.nominal.camera.height;
  image.create(h, w, CV_16UC1);
  if (truth && options.want_truth) {
    const std::size_t n = static_cast<std::size_t>(w) * h;
    truth->width = w;
    truth->height = h;
    truth->face.assign(n, -1);
    truth->point.assign(n, Eigen::Vector3f::Zero());
    truth->normal.assign(n, Eigen::Vector3f::Zero());
    truth->fibre.assign(n, Eigen::Vector3f::Zero());
    truth->coverage.assign(n, 0.0f);
  } else {
    truth = nullptr;
  }
  const int threads = std::max(1, std::min(options.threads, h));
  if (threads == 1) {
    render_rows(T_part_camera, led, frame_index, options, 0, h, image, truth);
    return;
  }
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) {
    const int r0 = h * t / threads, r1 = h * (t + 1) / threads;
    pool.emplace_back([&, r0, r1] {
      render_rows(T_part_camera, led, frame_index, options, r0, r1, image, truth);
    });
  }
  for (auto& th : pool) th.join();
}

void Renderer::render_rows(const geometry::Pose3& T_part_camera, int led,
                           std::uint64_t frame_index, const RenderOptions& options, int row_begin,
                           int row_end, cv::Mat& image, FrameTruth* truth) const {
  const SensorTruth& st = sensor_.truth;
  const SensorNominal& sn = sensor_.nominal;
  const int w = sn.camera.width;
  const double full_scale_dn = std::pow(2.0, sn.bit_depth) - 1.0;
  const double dn_per_e = full_scale_dn / st.full_well_e;
  // A perfectly specular fibre pixel at the stand-off, on axis: A = 1, exp(.) = 1, l·f = 0.
  const double scale_e = st.peak_fraction * st.full_well_e / (1.0 + st.kd_over_ks);
  const double ambient_e = st.ambient_fraction * st.full_well_e;
  const double inv_two_sigma2 = 1.0 / (2.0 * st.lobe_sigma_rad * st.lobe_sigma_rad);
  // Geometric fall-off relative to the nominal geometry (on-axis point at the stand-off, LED on
  // the nominal ring): F = (r0/r)² · (cos_e / cos_e0)^e, so F = 1 there.
  const double d0 = sn.standoff_m;
  const double r0 = std::hypot(d0 - sn.ring.ring_z_m, sn.ring.radius_m);
  const double cos_e0 = (d0 - sn.ring.ring_z_m) / r0;
  const double emission0 = std::pow(cos_e0, sn.ring.emission_exponent);

  const Eigen::Matrix3d R = T_part_camera.linear();
  const Eigen::Vector3d cam_origin = T_part_camera.translation();
  const Eigen::Vector3f origin_f = cam_origin.cast<float>();
  const Eigen::Vector3d led_part = T_part_camera * st.led_positions_camera[static_cast<std::size_t>(led)];
  const Eigen::Vector3d axis_part = R.col(2);
  const double gain = st.led_gains[static_cast<std::size_t>(led)];

  const auto& mesh = caster_.mesh();
  const auto& faces = mesh.faces();
  const auto& verts = mesh.vertices();
  const auto& vnormals = mesh.vertex_normals();

  std::normal_distribution<double> unit_normal(0.0, 1.0);
  Eigen::Vector3f dirs[8];
  bool valid[8];
  RayHit hits[8];
  for (int v = row_begin; v < row_end; ++v) {
    std::mt19937_64 rng(mix(mix(st.noise_seed ^ mix(frame_index)) ^ static_cast<std::uint64_t>(v)));
    auto* row = image.ptr<std::uint16_t>(v);
    for (int u0 = 0; u0 < w; u0 += 8) {
      for (int k = 0; k < 8; ++k) {
        const int u = u0 + k;
        valid[k] = u < w;
        if (valid[k]) {
          const Eigen::Vector3f& rc = rays_camera_[static_cast<std::size_t>(v) * w + u];
          valid[k] = rc.allFinite();
          dirs[k] = valid[k] ? Eigen::Vector3f((R * rc.cast<double>()).cast<float>())
                             : Eigen::Vector3f::UnitZ();
        }
      }
      caster_.intersect8(origin_f, dirs, valid, hits);
      for (int k = 0; k < 8 && u0 + k < w; ++k) {
        const int u = u0 + k;
        const std::size_t idx = static_cast<std::size_t>(v) * w + u;
        double electrons = ambient_e;
        const RayHit& hit = hits[k];
        if (valid[k] && hit.face >= 0) {
          const Eigen::Vector3i& f = faces[static_cast<std::size_t>(hit.face)];
          const double b1 = hit.u, b2 = hit.v, b0 = 1.0 - b1 - b2;
          const Eigen::Vector3d dir = dirs[k].cast<double>().normalized();
          // Hit point from the barycentrics (more accurate than origin + t·dir in float).
          const Eigen::Vector3d X = b0 * verts[f[0]].cast<double>() +
                                    b1 * verts[f[1]].cast<double>() +
                                    b2 * verts[f[2]].cast<double>();
          Eigen::Vector3d n = (b0 * vnormals[f[0]].cast<double>() + b1 * vnormals[f[1]].cast<double>() +
                               b2 * vnormals[f[2]].cast<double>());
          const Eigen::Vector3d ng = mesh.face_normals()[static_cast<std::size_t>(hit.face)].cast<double>();
          const bool front = ng.dot(dir) < 0;  // back faces are seen from inside the solid
          if (n.squaredNorm() < 1e-20) n = ng;
          n.normalize();
          FibreSample fs;
          if (front) {
            fs = field_.sample(X, n, hit.face);
            const Eigen::Vector3d view = -dir;
            Eigen::Vector3d to_led = led_part - X;
            const double r = to_led.norm();
            const Eigen::Vector3d l = to_led / r;
            const double n_dot_l = n.dot(l);
            bool lit = n_dot_l > 0 && ng.dot(l) > 0;
            if (lit && st.shadows) {
              lit = !caster_.occluded((X + ng * 1e-6).cast<float>(), l.cast<float>(), 1e-5f,
                                      static_cast<float>(r) - 1e-4f);
            }
            if (lit) {
              const Eigen::Vector3d hv = (l + view).normalized();
              const Eigen::Vector3d& fib = fs.direction;
              const double hf = hv.dot(fib), lf = l.dot(fib);
              // The LED radiates along the optical axis; -l points from the LED to X.
              const double emission =
                  std::pow(std::max(0.0, axis_part.dot(-l)), sn.ring.emission_exponent);
              const double cos_vig = std::max(0.0, axis_part.dot(dir));
              const double falloff = (r0 * r0) / (r * r) * (emission / emission0) *
                                     std::pow(cos_vig, st.vignetting_exponent);
              const double fibre_term =
                  std::exp(-hf * hf * inv_two_sigma2) +
                  st.kd_over_ks * std::sqrt(std::max(0.0, 1.0 - lf * lf));
              const double radiance = fs.coverage * fs.texture * fibre_term +
                                      (1.0 - fs.coverage) * st.resin_albedo * n_dot_l;
              electrons += scale_e * gain * falloff * radiance;
            }
          }
          if (truth && front) {  // a back face is seen from inside the solid: no surface
            truth->face[idx] = hit.face;
            truth->point[idx] = X.cast<float>();
            truth->normal[idx] = n.cast<float>();
            truth->fibre[idx] = fs.direction.cast<float>();
            truth->coverage[idx] = static_cast<float>(fs.coverage);
          }
        }
        if (options.noise) {
          const double sigma = std::sqrt(st.read_noise_e * st.read_noise_e + std::max(0.0, electrons));
          electrons += sigma * unit_normal(rng);
        }
        const double dn = std::round(electrons * dn_per_e);
        row[u] = static_cast<std::uint16_t>(std::clamp(dn, 0.0, full_scale_dn));
      }
    }
  }
}

}  // namespace cfrp::sim
