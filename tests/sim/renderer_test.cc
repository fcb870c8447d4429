// Physics and convention checks of the simulator's image formation (MODELS.md A, B).
#include "sim/renderer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <cstdio>
#include <numbers>
#include <random>
#include <thread>

#include "geometry/pose.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/ray_caster.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"

namespace cfrp::sim {
namespace {

using geometry::deg_to_rad;
using geometry::Pose3;
using geometry::rad_to_deg;

// A flat square plate at Z = 0 (normal +Z), `half` metres from the centre to each side,
// subdivided so that vertex normals are exact.
geometry::TriangleMesh flat_plate(double half, int n = 4) {
  std::vector<Eigen::Vector3f> v;
  std::vector<Eigen::Vector3i> f;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      v.emplace_back(static_cast<float>(-half + 2 * half * i / n),
                     static_cast<float>(-half + 2 * half * j / n), 0.0f);
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      f.emplace_back(a, b, d);
      f.emplace_back(a, d, c);
    }
  }
  return geometry::TriangleMesh(std::move(v), std::move(f));
}

// Camera 0.15 m above the origin looking down (-Z), image +X along part +X.
Pose3 camera_above(double height) {
  return geometry::look_at({0, 0, height}, {0, 0, 0}, Eigen::Vector3d::UnitX());
}

FibreFieldConfig plain_ud(double angle_deg) {
  FibreFieldConfig c;
  c.type = FibreFieldType::kUnidirectional;
  c.angle_deg = angle_deg;
  c.waviness_std_deg = 0;
  c.gap_width_mm = 0;
  c.texture_contrast = 0;
  c.crimp_deg = 0;
  return c;
}

double axial_error_deg(double a_deg, double b_deg) {
  double d = std::fmod(std::abs(a_deg - b_deg), 180.0);
  return std::min(d, 180.0 - d);
}

// Static closed form of MODELS.md B over a patch of pixels around the image centre: S₂ summed
// over the patch (complex sums, not angles), LED azimuths measured in the part's XY plane from
// each surface point.
double estimate_angle_deg(const std::vector<cv::Mat>& images, const FrameTruth& truth,
                          const Sensor& sensor, const Pose3& T_part_camera, int half_patch) {
  std::complex<double> s2 = 0;
  const int w = truth.width, h = truth.height;
  for (int v = h / 2 - half_patch; v <= h / 2 + half_patch; ++v) {
    for (int u = w / 2 - half_patch; u <= w / 2 + half_patch; ++u) {
      const std::size_t idx = static_cast<std::size_t>(v) * w + u;
      if (truth.face[idx] < 0) continue;
      const Eigen::Vector3d X = truth.point[idx].cast<double>();
      for (std::size_t i = 0; i < images.size(); ++i) {
        const Eigen::Vector3d P = T_part_camera * sensor.nominal.led_positions_camera[i];
        const double phi = std::atan2(P.y() - X.y(), P.x() - X.x());
        s2 += static_cast<double>(images[i].at<std::uint16_t>(v, u)) *
              std::complex<double>(std::cos(2 * phi), std::sin(2 * phi));
      }
    }
  }
  return rad_to_deg(0.5 * std::atan2(-s2.imag(), -s2.real()));
}

class RendererTest : public ::testing::Test {
 protected:
  RendererTest() : mesh_(flat_plate(0.2)), caster_(mesh_), sensor_(make_sensor(SensorConfig{})) {}

  std::vector<cv::Mat> render_set(const FibreField& field, const Pose3& T, bool noise,
                                  FrameTruth* truth) {
    Renderer r(caster_, field, sensor_);
    RenderOptions o;
    o.noise = noise;
    std::vector<cv::Mat> images(static_cast<std::size_t>(sensor_.nominal.ring.count));
    for (int i = 0; i < sensor_.nominal.ring.count; ++i) {
      r.render(T, i, static_cast<std::uint64_t>(i), o, images[static_cast<std::size_t>(i)],
               i == 0 ? truth : nullptr);
    }
    return images;
  }

  geometry::TriangleMesh mesh_;
  RayCaster caster_;
  Sensor sensor_;
};

TEST_F(RendererTest, SecondHarmonicRecoversFibreAngleOnFlatPatch) {
  const Pose3 T = camera_above(0.15);
  double worst = 0;
  for (double angle : {0.0, 17.0, 45.0, 60.0, 90.0, 111.0, 135.0, 172.0}) {
    const auto field = make_fibre_field(plain_ud(angle));
    FrameTruth truth;
    const auto images = render_set(*field, T, /*noise=*/true, &truth);
    const double est = estimate_angle_deg(images, truth, sensor_, T, 10);
    EXPECT_LT(axial_error_deg(est, angle), 1.0) << "true " << angle << " estimated " << est;
    worst = std::max(worst, axial_error_deg(est, angle));
  }
  std::printf("second-harmonic angle error over 8 angles: worst %.3f deg\n", worst);
}

TEST_F(RendererTest, BrightestWhenLightIsPerpendicularToFibres) {
  // Fibres along part X: LEDs at camera azimuth ±90° (light from ±Y) must be brighter than those
  // at 0° / 180° (light along the fibres).
  const Pose3 T = camera_above(0.15);
  const auto field = make_fibre_field(plain_ud(0.0));
  const auto images = render_set(*field, T, /*noise=*/false, nullptr);
  const int u = sensor_.nominal.camera.width / 2, v = sensor_.nominal.camera.height / 2;
  const int n = sensor_.nominal.ring.count;  // 8: LED 0 at 0°, 2 at 90°, 4 at 180°, 6 at 270°
  ASSERT_EQ(n, 8);
  const auto I = [&](int i) { return images[static_cast<std::size_t>(i)].at<std::uint16_t>(v, u); };
  EXPECT_GT(I(2), 1.3 * I(0));
  EXPECT_GT(I(6), 1.3 * I(4));
  // Peak within the configured 70–80 % of full scale, never clipped.
  const double full = std::pow(2.0, sensor_.nominal.bit_depth) - 1;
  EXPECT_GT(I(2), 0.65 * full);
  EXPECT_LT(I(2), 0.85 * full);
}

TEST_F(RendererTest, GapsShowOnlyResinAndAreDarker) {
  FibreFieldConfig c = plain_ud(30.0);
  const auto fibre = make_fibre_field(c);
  const Pose3 T = camera_above(0.15);
  const auto lit = render_set(*fibre, T, false, nullptr);
  // Modulation across LEDs on fibre is strong; resin (coverage 0) is isotropic: compare the
  // spread of the 8 values at the centre pixel for a field of pure resin built as a gap-only
  // field is not available, so check the resin term through a field with coverage 0.
  struct ResinField : FibreField {
    FibreSample sample(const Eigen::Vector3d&, const Eigen::Vector3d&, int) const override {
      FibreSample s;
      s.coverage = 0;
      return s;
    }
  } resin;
  const auto dull = render_set(resin, T, false, nullptr);
  const int u = sensor_.nominal.camera.width / 2, v = sensor_.nominal.camera.height / 2;
  double fmin = 1e9, fmax = 0, rmin = 1e9, rmax = 0;
  for (int i = 0; i < 8; ++i) {
    const double a = lit[static_cast<std::size_t>(i)].at<std::uint16_t>(v, u);
    const double b = dull[static_cast<std::size_t>(i)].at<std::uint16_t>(v, u);
    fmin = std::min(fmin, a), fmax = std::max(fmax, a);
    rmin = std::min(rmin, b), rmax = std::max(rmax, b);
  }
  EXPECT_GT((fmax - fmin) / fmax, 0.3);   // fibre: strongly modulated
  EXPECT_LT((rmax - rmin) / rmax, 0.15);  // resin: nearly isotropic (gain spread only)
  EXPECT_LT(rmax, fmax);
}

TEST_F(RendererTest, TruthLiesOnThePlateAndIsDeterministicAcrossThreads) {
  const Pose3 T = geometry::look_at({0.02, -0.03, 0.14}, {0, 0, 0}, Eigen::Vector3d::UnitY());
  const auto field = make_fibre_field(plain_ud(45.0));
  Renderer r(caster_, *field, sensor_);
  RenderOptions one, two;
  one.threads = 1;
  two.threads = 2;
  cv::Mat a, b;
  FrameTruth ta, tb;
  r.render(T, 3, 7, one, a, &ta);
  r.render(T, 3, 7, two, b, &tb);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  ASSERT_EQ(ta.face.size(), tb.face.size());
  int hits = 0;
  for (std::size_t i = 0; i < ta.face.size(); ++i) {
    ASSERT_EQ(ta.face[i], tb.face[i]);
    if (ta.face[i] < 0) continue;
    ++hits;
    EXPECT_NEAR(ta.point[i].z(), 0.0f, 1e-7f);
    EXPECT_NEAR(ta.normal[i].z(), 1.0f, 1e-6f);
    EXPECT_NEAR(std::abs(ta.fibre[i].dot(Eigen::Vector3f(1, 1, 0).normalized())), 1.0f, 1e-5f);
  }
  EXPECT_EQ(hits, static_cast<int>(ta.face.size()));  // the plate fills the view
  // A different frame index draws different noise.
  cv::Mat c;
  r.render(T, 3, 8, one, c, nullptr);
  EXPECT_GT(cv::norm(a, c, cv::NORM_L1), 0.0);
}

TEST_F(RendererTest, PixelRaysFollowTheDistortedCameraModel) {
  // The truth point of pixel (u, v) must project back to (u, v) through the camera model.
  const Pose3 T = camera_above(0.15);
  const auto field = make_fibre_field(plain_ud(0.0));
  FrameTruth truth;
  render_set(*field, T, false, &truth);
  const geometry::PinholeCamera cam(sensor_.nominal.camera);
  for (int v : {0, 57, 199, 399}) {
    for (int u : {0, 401, 799}) {
      const std::size_t idx = static_cast<std::size_t>(v) * truth.width + u;
      ASSERT_GE(truth.face[idx], 0);
      const auto uv = cam.project(T.inverse() * truth.point[idx].cast<double>());
      ASSERT_TRUE(uv.has_value());
      EXPECT_NEAR(uv->x(), u, 2e-3);
      EXPECT_NEAR(uv->y(), v, 2e-3);
    }
  }
}

// The renderer samples the field over each pixel's footprint: diameter sqrt(Ω·t²/cos θ), Ω the
// pixel's solid angle (≈ cos³α / (fx·fy) near the centre), t the distance, θ the incidence.
TEST_F(RendererTest, FieldIsSampledOverThePixelFootprint) {
  struct Recorder final : FibreField {
    FibreSample sample(const Eigen::Vector3d&, const Eigen::Vector3d&, int) const override {
      return {};
    }
    FibreSample sample_area(const Eigen::Vector3d& p, const Eigen::Vector3d& n, int face,
                            double footprint_m) const override {
      samples.push_back({p, footprint_m});
      return sample(p, n, face);
    }
    mutable std::vector<std::pair<Eigen::Vector3d, double>> samples;  // threads = 1
  };
  const auto& cam = sensor_.nominal.camera;
  for (double tilt_deg : {0.0, 40.0}) {
    const double tilt = deg_to_rad(tilt_deg);
    const Eigen::Vector3d eye(0.15 * std::sin(tilt), 0.0, 0.15 * std::cos(tilt));
    const Pose3 T = geometry::look_at(eye, {0, 0, 0}, Eigen::Vector3d::UnitY());
    Recorder rec;
    Renderer r(caster_, rec, sensor_);
    RenderOptions o;
    o.threads = 1;
    o.noise = false;
    cv::Mat img;
    r.render(T, 0, 0, o, img, nullptr);
    ASSERT_GT(rec.samples.size(), 100000u);
    const Eigen::Vector3d axis = T.linear().col(2);
    double worst_centre = 0, worst_all = 0;
    for (const auto& [p, footprint] : rec.samples) {
      const Eigen::Vector3d ray = p - eye;
      const double t = ray.norm();
      const double cos_a = axis.dot(ray) / t, cos_view = std::abs(ray.z()) / t;
      const double expected =
          t * std::sqrt(cos_a * cos_a * cos_a / (cam.fx * cam.fy)) / std::sqrt(cos_view);
      const double err = std::abs(footprint / expected - 1.0);
      worst_all = std::max(worst_all, err);
      if (cos_a > 0.995) worst_centre = std::max(worst_centre, err);
    }
    std::printf("tilt %.0f deg: footprint at the centre %.4f mm (0.15 m / fx = %.4f mm); "
                "worst relative deviation from cos³α/(fx·fy): centre %.4f, image %.4f\n",
                tilt_deg, 1e3 * rec.samples[rec.samples.size() / 2 + cam.width / 2].second,
                0.15e3 / cam.fx, worst_centre, worst_all);
    EXPECT_LT(worst_centre, 0.01);
    EXPECT_LT(worst_all, 0.1);  // distortion changes the solid angle towards the corners
  }
}

// The aliasing the footprint removes: the 8 images of a set are taken from camera positions a
// fraction of a pixel apart (a moving sensor), each surface point is read from each image at
// its projection (bilinear, as registration does) and the static closed form gives its angle.
// Point-sampled texture differs between the images at sub-pixel offsets and adds angle error;
// the pixel-area texture much less.
TEST_F(RendererTest, AreaSampledTextureAddsLessAngleErrorUnderSubPixelMotion) {
  FibreFieldConfig c = plain_ud(30.0);
  c.texture_contrast = 0.1;
  const auto field = make_fibre_field(c);
  struct PointSampled final : FibreField {  // the default sample_area: the point sample
    explicit PointSampled(const FibreField& f) : inner(f) {}
    FibreSample sample(const Eigen::Vector3d& p, const Eigen::Vector3d& n,
                       int face) const override {
      return inner.sample(p, n, face);
    }
    const FibreField& inner;
  } point(*field);
  const geometry::PinholeCamera cam(sensor_.nominal.camera);
  auto rms_error = [&](const FibreField& f) {
    Renderer r(caster_, f, sensor_);
    RenderOptions o;
    o.noise = false;
    std::vector<cv::Mat> images(8);
    std::vector<Pose3> poses(8);
    for (int i = 0; i < 8; ++i) {
      const double dx = 0.15e-3 * 0.37 * i;  // 0.37 px per image along X
      poses[static_cast<std::size_t>(i)] =
          geometry::look_at({dx, 0, 0.15}, {dx, 0, 0}, Eigen::Vector3d::UnitX());
      r.render(poses[static_cast<std::size_t>(i)], i, static_cast<std::uint64_t>(i), o,
               images[static_cast<std::size_t>(i)], nullptr);
    }
    double sum2 = 0;
    int count = 0;
    for (double y = -5e-3; y <= 5e-3; y += 0.0371e-3) {
      const Eigen::Vector3d X(1e-3, y, 0.0);
      std::complex<double> s2 = 0;
      for (int i = 0; i < 8; ++i) {
        const Pose3& T = poses[static_cast<std::size_t>(i)];
        const auto uv = cam.project(T.inverse() * X);
        const cv::Mat& img = images[static_cast<std::size_t>(i)];
        const int u0 = static_cast<int>(std::floor(uv->x())),
                  v0 = static_cast<int>(std::floor(uv->y()));
        const double a = uv->x() - u0, b = uv->y() - v0;
        auto px = [&](int dv, int du) {
          return static_cast<double>(img.at<std::uint16_t>(v0 + dv, u0 + du));
        };
        const double value =
            (1 - b) * ((1 - a) * px(0, 0) + a * px(0, 1)) + b * ((1 - a) * px(1, 0) + a * px(1, 1));
        const Eigen::Vector3d P =
            T * sensor_.nominal.led_positions_camera[static_cast<std::size_t>(i)];
        const double phi = std::atan2(P.y() - X.y(), P.x() - X.x());
        s2 += value * std::complex<double>(std::cos(2 * phi), std::sin(2 * phi));
      }
      const double angle = rad_to_deg(0.5 * std::atan2(-s2.imag(), -s2.real()));
      const double e = axial_error_deg(angle, 30.0);
      sum2 += e * e;
      ++count;
    }
    return std::sqrt(sum2 / count);
  };
  const auto flat = make_fibre_field(plain_ud(30.0));
  const double e_none = rms_error(*flat);  // the closed form's own bias, no texture
  const double e_point = rms_error(point), e_area = rms_error(*field);
  std::printf(
      "sub-pixel motion: rms angle error without texture %.3f deg; texture 0.1 point-sampled "
      "%.3f deg, pixel-area %.3f deg\n",
      e_none, e_point, e_area);
  EXPECT_LT(e_area - e_none, 0.8 * (e_point - e_none));
}

TEST_F(RendererTest, RejectsInvalidPoseAndLed) {
  const auto field = make_fibre_field(plain_ud(0.0));
  Renderer r(caster_, *field, sensor_);
  cv::Mat img;
  Pose3 bad = camera_above(0.15);
  bad.translation().x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(r.render(bad, 0, 0, {}, img, nullptr), std::invalid_argument);
  EXPECT_THROW(r.render(camera_above(0.15), 8, 0, {}, img, nullptr), std::invalid_argument);
}

// ---- performance paths: packets, work sharing, reused truth, tabulated waviness ----------------

bool truth_equal(const FrameTruth& a, const FrameTruth& b) {
  return a.width == b.width && a.height == b.height && a.face == b.face && a.point == b.point &&
         a.normal == b.normal && a.fibre == b.fibre && a.coverage == b.coverage;
}

TEST(RendererPartTest, WovenCurvedPartIsDeterministicAcrossThreadsAndReusedTruth) {
  // A curved part with the default weave (waviness on): the field's lazily built tables are
  // filled concurrently by three threads in one renderer and by one thread in the other.
  const geometry::TriangleMesh mesh = make_three_hills();
  const RayCaster caster(mesh);
  const Sensor sensor = make_sensor(SensorConfig{});
  const auto traj = plan_path(mesh, sensor.nominal.camera, ScanPathConfig{});
  const auto field_a = make_fibre_field(fibre_field_preset("twill+patch"));
  const auto field_b = make_fibre_field(fibre_field_preset("twill+patch"));
  const Renderer ra(caster, *field_a, sensor), rb(caster, *field_b, sensor);
  RenderOptions one, three;
  one.threads = 1;
  three.threads = 3;
  const Pose3 T = traj.at(traj.duration() / 3);
  cv::Mat a, b;
  FrameTruth ta, tb;
  ra.render(T, 5, 11, one, a, &ta);
  rb.render(T, 5, 11, three, b, &tb);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  EXPECT_TRUE(truth_equal(ta, tb));
  int hits = 0, misses = 0;
  for (const int f : ta.face) (f >= 0 ? hits : misses) += 1;
  EXPECT_GT(hits, 1000);

  // The truth arrays are reused from frame to frame without clearing: a frame seen from far off
  // the part (most rays miss) must leave no stale surface behind.
  const Pose3 off = geometry::look_at(T.translation() + Eigen::Vector3d(0.25, 0.0, 0.05),
                                      T.translation() + Eigen::Vector3d(0.6, 0.0, -0.2),
                                      Eigen::Vector3d::UnitY());
  FrameTruth fresh;
  cv::Mat c, d;
  ra.render(off, 2, 12, three, c, &ta);  // ta still holds the first frame
  ra.render(off, 2, 12, one, d, &fresh);
  EXPECT_EQ(cv::norm(c, d, cv::NORM_INF), 0.0);
  EXPECT_TRUE(truth_equal(ta, fresh));
  int off_misses = 0;
  for (const int f : fresh.face) off_misses += f < 0;
  EXPECT_GT(off_misses, static_cast<int>(fresh.face.size()) / 2) << "the second view must miss";
  for (std::size_t i = 0; i < fresh.face.size(); ++i) {
    if (fresh.face[i] >= 0) continue;
    ASSERT_EQ(ta.point[i], Eigen::Vector3f::Zero());
    ASSERT_EQ(ta.coverage[i], 0.0f);
  }
}

TEST(RendererPartTest, PacketShadowRaysAgreeWithSingleRays) {
  const geometry::TriangleMesh mesh = make_three_hills();
  const RayCaster caster(mesh);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> xy(-0.12f, 0.12f), unit(-1.0f, 1.0f);
  int occluded = 0, free = 0, mismatches = 0;
  for (int packet = 0; packet < 400; ++packet) {
    Eigen::Vector3f org[8], dir[8];
    float t_near[8], t_far[8];
    bool valid[8], blocked[8];
    for (int k = 0; k < 8; ++k) {
      // A surface point (straight down from above), towards a point above and to the side.
      const Eigen::Vector3f top(xy(rng), xy(rng), 1.0f);
      const RayHit hit = caster.intersect(top, -Eigen::Vector3f::UnitZ());
      valid[k] = hit.face >= 0 && k != 5;  // lane 5 always skipped
      const Eigen::Vector3f X = top - hit.t * Eigen::Vector3f::UnitZ();
      const Eigen::Vector3f led(X.x() + 0.3f * unit(rng), X.y() + 0.3f * unit(rng),
                                X.z() + 0.02f + 0.05f * std::abs(unit(rng)));
      org[k] = X + 1e-5f * Eigen::Vector3f::UnitZ();
      dir[k] = (led - X).normalized();
      t_near[k] = 1e-5f;
      t_far[k] = (led - X).norm();
    }
    caster.occluded8(org, dir, t_near, t_far, valid, blocked);
    for (int k = 0; k < 8; ++k) {
      if (!valid[k]) {
        EXPECT_FALSE(blocked[k]) << "an invalid lane is never occluded";
        continue;
      }
      const bool single = caster.occluded(org[k], dir[k], t_near[k], t_far[k]);
      mismatches += single != blocked[k];
      (single ? occluded : free) += 1;
    }
  }
  EXPECT_GT(occluded, 100);
  EXPECT_GT(free, 100);
  EXPECT_LE(mismatches, 2) << "packet and single-ray traversal disagree";
}

TEST(RendererPartTest, ConcurrentFieldSamplingMatchesSequential) {
  // The waviness tables are built on first use; concurrent first uses must give the same field.
  const auto seq = make_fibre_field(fibre_field_preset("weave"));
  const auto par = make_fibre_field(fibre_field_preset("weave"));
  constexpr int kN = 40000;
  std::vector<Eigen::Vector3d> pts(kN);
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> pos(-0.25, 0.25);
  for (auto& p : pts) p = Eigen::Vector3d(pos(rng), pos(rng), 0.0);
  std::vector<FibreSample> a(kN), b(kN);
  for (int i = 0; i < kN; ++i) a[i] = seq->sample(pts[i], Eigen::Vector3d::UnitZ(), -1);
  std::vector<std::thread> pool;
  for (int t = 0; t < 4; ++t) {
    pool.emplace_back([&, t] {
      for (int i = t; i < kN; i += 4) b[i] = par->sample(pts[i], Eigen::Vector3d::UnitZ(), -1);
    });
  }
  for (auto& th : pool) th.join();
  for (int i = 0; i < kN; ++i) {
    ASSERT_EQ(a[i].direction, b[i].direction) << i;
    ASSERT_EQ(a[i].coverage, b[i].coverage) << i;
    ASSERT_EQ(a[i].texture, b[i].texture) << i;
  }
}

// The UD waviness angle against an independent evaluation of the documented field
// (docs/fibre-field.md: 24 modes k ~ N(0, I/ℓ²), φ ~ U(0, 2π) from mt19937_64(seed) with
// uniform = (x >> 11)·2^−53 and Box–Muller normals; amplitude from the slope std along s). The
// field is tabulated and interpolated for speed; it must stay within 2e−3° of the formula, and be
// smooth across its table cells (1 mm) and tiles (16 mm).
TEST(RendererPartTest, TabulatedWavinessMatchesTheDocumentedField) {
  FibreFieldConfig c = plain_ud(0.0);
  c.waviness_std_deg = 2.0;
  c.waviness_correlation_mm = 8.0;
  c.seed = 77;
  const auto field = make_fibre_field(c);
  std::mt19937_64 engine(c.seed);
  const auto uniform = [&] { return static_cast<double>(engine() >> 11) * 0x1.0p-53; };
  const auto normal = [&] {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  };
  const double ell = 8e-3;
  double ks[24], kt[24], ph[24], sum_k2 = 0;
  for (int m = 0; m < 24; ++m) {
    ks[m] = normal() / ell;
    kt[m] = normal() / ell;
    ph[m] = 2.0 * std::numbers::pi * uniform();
    sum_k2 += ks[m] * ks[m];
  }
  const double amp = std::tan(deg_to_rad(2.0)) / std::sqrt(0.5 * sum_k2);
  const auto expected_deg = [&](double x, double y) {
    double us = 0, ut = 0;
    for (int m = 0; m < 24; ++m) {
      const double sn = std::sin(ks[m] * x + kt[m] * y + ph[m]);
      us -= amp * sn * ks[m];
      ut -= amp * sn * kt[m];
    }
    return rad_to_deg(std::atan2(us, 1.0 - ut));
  };
  const auto got_deg = [&](double x, double y) {
    const Eigen::Vector3d f = field->sample({x, y, 0.0}, Eigen::Vector3d::UnitZ(), -1).direction;
    return rad_to_deg(std::atan2(f.y() * (f.x() < 0 ? -1 : 1), std::abs(f.x())));
  };
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> pos(-0.3, 0.3);
  double max_err = 0, sd = 0;
  for (int i = 0; i < 20000; ++i) {
    const double x = pos(rng), y = pos(rng), e = expected_deg(x, y);
    max_err = std::max(max_err, std::abs(got_deg(x, y) - e));
    sd += e * e;
  }
  RecordProperty("max_error_deg", std::to_string(max_err));
  EXPECT_GT(std::sqrt(sd / 20000), 1.5) << "the reference must see the configured waviness";
  EXPECT_LT(max_err, 2e-3);
  // Along a line across many cells and tiles, in 2 µm steps: each step follows the formula's
  // step (a seam between cells or tiles would show as a jump of up to the error above).
  double max_step_error = 0, max_step = 0;
  double prev_got = got_deg(-0.05, 0.0123 - 0.015), prev_exp = expected_deg(-0.05, 0.0123 - 0.015);
  for (double x = -0.05; x < 0.05; x += 2e-6) {
    const double g = got_deg(x, 0.0123 + 0.3 * x), e = expected_deg(x, 0.0123 + 0.3 * x);
    max_step_error = std::max(max_step_error, std::abs((g - prev_got) - (e - prev_exp)));
    max_step = std::max(max_step, std::abs(g - prev_got));
    prev_got = g;
    prev_exp = e;
  }
  RecordProperty("max_step_deg", std::to_string(max_step));
  RecordProperty("max_step_error_deg", std::to_string(max_step_error));
  EXPECT_LT(max_step_error, 1e-4);
}

TEST(SensorTest, InvalidConfigListsEveryViolation) {
  SensorConfig c;
  c.ring.count = 2;
  c.fps_hz = -1;
  c.lobe_sigma_rad = 0;
  try {
    make_sensor(c);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("leds.count"), std::string::npos) << msg;
    EXPECT_NE(msg.find("fps_hz"), std::string::npos) << msg;
    EXPECT_NE(msg.find("lobe_sigma_rad"), std::string::npos) << msg;
  }
}

TEST(SensorTest, TrueLedsDifferFromNominalWithinTheConfiguredSpread) {
  SensorConfig c;
  const Sensor s = make_sensor(c);
  ASSERT_EQ(s.truth.led_gains.size(), 8u);
  double max_dev = 0;
  for (std::size_t i = 0; i < 8; ++i) {
    EXPECT_LE(std::abs(s.truth.led_gains[i] - 1.0), c.led_gain_spread);
    max_dev = std::max(max_dev, std::abs(s.truth.led_gains[i] - 1.0));
    EXPECT_LT((s.truth.led_positions_camera[i] - s.nominal.led_positions_camera[i]).norm(), 0.005);
  }
  EXPECT_GT(max_dev, 0.0);
  // LED zenith seen from the surface at the stand-off ≈ 30°.
  const double zenith = std::atan2(c.ring.radius_m, c.standoff_m);
  EXPECT_NEAR(rad_to_deg(zenith), 30.0, 0.1);
}

}  // namespace
}  // namespace cfrp::sim
