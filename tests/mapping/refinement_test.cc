// Registration refinement from the cone model (mapping/fibre_mapping.h, RegistrationRefiner)
// and the resampling it relies on (Registration::resample_latest, sample_subset), on sets the
// simulator renders: a 0/90 weave on Three Hills at 400×200 px, exact poses (so the true shift
// of every image is zero and any shift put in is the registration error). Also the gate of the
// estimator's neighbourhood average, which the weave's tow boundaries need.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "sim/ray_caster.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"
#include "tests/mapping/rendered_sensor.h"

namespace cfrp::mapping {
namespace {

struct World {
  geometry::TriangleMesh mesh = sim::make_three_hills();
  std::unique_ptr<sim::FibreField> field = sim::make_fibre_field(sim::fibre_field_preset("weave"));
  sim::Sensor sensor;
  std::vector<PosedImage> frames;
  FibreEstimationConfig ec;
  SurfaceFilterConfig fc;

  World() {
    sensor = sim::make_sensor(testing::small_sensor_config());
    // n + 1 consecutive frames from the middle of the path (over the part).
    frames = testing::render_frames(mesh, *field, sensor, sensor.nominal.ring.count + 1);
    testing::configure_from_sensor_truth(sensor, ec, fc);
  }
};

const World& world() {
  static const World w;
  return w;
}

RegistrationConfig exact_pose_config() {
  RegistrationConfig rc;
  rc.set_size = world().sensor.nominal.ring.count;
  rc.pose_smoothing_degree = -1;  // the poses are exact: keep them
  return rc;
}

// Feeds the first n frames (the second set, if `second`, also the next one).
void feed(Registration& reg, bool second = false) {
  const World& w = world();
  const std::size_t count = static_cast<std::size_t>(w.sensor.nominal.ring.count) + (second ? 1 : 0);
  for (std::size_t j = 0; j < count; ++j) ASSERT_EQ(reg.add_frame(w.frames[j]), SetStatus::kOk);
}

// A registration with exact poses that has registered the first set into `set`.
struct Registered {
  Registration reg{world().mesh, geometry::PinholeCamera(world().sensor.nominal.camera), exact_pose_config()};
  RegisteredSet set;
  FibreMeasurements meas;
  Registered() {
    feed(reg);
    EXPECT_EQ(reg.register_latest(set), SetStatus::kOk);
  }
};

// Per image i ≠ reference, shifts of up to `amplitude` px in each axis (fixed seed).
std::vector<Eigen::Vector2f> injected_shifts(int n, float amplitude, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  std::vector<Eigen::Vector2f> s(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2f d(u(rng), u(rng));
    s[static_cast<std::size_t>(i)] = i == n / 2 ? Eigen::Vector2f(0, 0) : Eigen::Vector2f(amplitude * d);
  }
  return s;
}

double mean_norm(const std::vector<Eigen::Vector2f>& s) {
  double sum = 0;
  for (const auto& v : s) sum += v.norm();
  return sum / static_cast<double>(s.size() - 1);  // the reference's is zero
}

TEST(ResampleTest, ZeroShiftsReproduceTheRegistrationAndAShiftMovesEverySample) {
  Registration reg(world().mesh, geometry::PinholeCamera(world().sensor.nominal.camera), exact_pose_config());
  feed(reg);
  RegisteredSet set, again;
  SampleLocations where, where2;
  ASSERT_EQ(reg.register_latest(set, &where), SetStatus::kOk);
  ASSERT_GT(set.num_valid, 20000u);
  again = set;
  const int n = set.n;
  std::vector<Eigen::Vector2f> zero(static_cast<std::size_t>(n), Eigen::Vector2f::Zero());
  ASSERT_EQ(reg.resample_latest(again, zero, &where2), SetStatus::kOk);
  EXPECT_EQ(again.values, set.values);
  EXPECT_EQ(again.valid, set.valid);
  // A shift of (0.4, −0.25) px in image 2: its sample positions move by exactly that, the
  // others stay, and its values change.
  std::vector<Eigen::Vector2f> shift = zero;
  shift[2] = Eigen::Vector2f(0.4f, -0.25f);
  ASSERT_EQ(reg.resample_latest(again, shift, &where2), SetStatus::kOk);
  EXPECT_EQ(again.sample_shift_px[2], shift[2]);
  std::size_t compared = 0, changed = 0;
  for (std::size_t p = 0; p < set.valid.size(); ++p) {
    if (!set.valid[p] || !again.valid[p]) continue;
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector2f d = where2.uv[p * n + i] - where.uv[p * n + i];
      ASSERT_LT((d - shift[static_cast<std::size_t>(i)]).norm(), 1e-4f) << "pixel " << p << " image " << i;
      if (i != 2) {
        ASSERT_EQ(again.value(p, i), set.value(p, i));
      } else {
        changed += again.value(p, i) != set.value(p, i);
      }
    }
    ++compared;
  }
  EXPECT_GT(compared, 20000u);
  EXPECT_GT(changed, compared / 2);
}

TEST(ResampleTest, RefusesASetThatIsNotTheLatestAndNonFiniteShifts) {
  Registered r;
  auto& [reg, set, meas] = r;
  RegisteredSet planar;
  std::vector<Eigen::Vector2f> shift(static_cast<std::size_t>(set.n), Eigen::Vector2f::Zero());
  shift[1].x() = NAN;
  EXPECT_EQ(reg.resample_latest(set, shift), SetStatus::kBadPose);
  shift[1].x() = 0;
  ASSERT_EQ(reg.register_latest_planar(planar), SetStatus::kOk);
  EXPECT_EQ(reg.resample_latest(planar, shift), SetStatus::kNotLatestSet);
  // The set of an earlier window: after the next frame the window has moved on.
  ASSERT_EQ(reg.register_latest(set), SetStatus::kOk);
  ASSERT_EQ(reg.add_frame(world().frames[static_cast<std::size_t>(set.n)]), SetStatus::kOk);
  EXPECT_EQ(reg.resample_latest(set, shift), SetStatus::kNotLatestSet);
}

TEST(ResampleTest, SmoothedSubsetSamplesAndGradientsAgreeWithFiniteDifferences) {
  Registered r;
  auto& [reg, set, meas] = r;
  std::vector<std::int32_t> pixels;
  for (std::size_t p = 0; p < set.valid.size(); p += 997) {
    if (set.valid[p]) pixels.push_back(static_cast<std::int32_t>(p));
  }
  ASSERT_GT(pixels.size(), 20u);
  const int n = set.n;
  std::vector<float> v0, vp, vm;
  std::vector<Eigen::Vector2f> g0, g;
  reg.sample_subset(set, pixels, 1.0f, v0, g0);
  // Central differences of the smoothed sample over ±h, per axis.
  constexpr float h = 0.05f;
  std::vector<Eigen::Vector2d> fd(v0.size());
  for (int axis = 0; axis < 2; ++axis) {
    for (const float sign : {1.0f, -1.0f}) {
      Eigen::Vector2f d(0, 0);
      d[axis] = sign * h;
      for (int i = 0; i < n; ++i) set.sample_shift_px[static_cast<std::size_t>(i)] = d;
      reg.sample_subset(set, pixels, 1.0f, sign > 0 ? vp : vm, g);
    }
    for (std::size_t k = 0; k < v0.size(); ++k) fd[k][axis] = (vp[k] - vm[k]) / (2.0 * h);
  }
  double max_err = 0, max_grad = 0;
  for (std::size_t k = 0; k < v0.size(); ++k) {
    if (g0[k] == Eigen::Vector2f::Zero()) continue;
    max_err = std::max(max_err, (fd[k] - g0[k].cast<double>()).norm());
    max_grad = std::max(max_grad, g0[k].cast<double>().norm());
  }
  EXPECT_GT(max_grad, 5.0);             // DN per pixel: the weave has structure
  EXPECT_LT(max_err, 0.02 * max_grad);  // the derivative of the smooth sample
  // σ = 0: the bilinear sample, which is the set's own value.
  for (int i = 0; i < n; ++i) set.sample_shift_px[static_cast<std::size_t>(i)] = Eigen::Vector2f::Zero();
  reg.sample_subset(set, pixels, 0.0f, v0, g0);
  for (std::size_t k = 0; k < pixels.size(); ++k) {
    for (int i = 0; i < n; ++i) {
      const float a = set.value(static_cast<std::size_t>(pixels[k]), i);
      EXPECT_NEAR(v0[k * static_cast<std::size_t>(n) + static_cast<std::size_t>(i)], a, 1e-4f * a);
    }
  }
}

// Misregistered by up to 0.4 px per axis and image, the refinement brings the shifts back near
// zero (the truth) and the cone fits' residuals back near those of the exact registration.
TEST(RefinementTest, RecoversShiftsPutIntoAnExactRegistration) {
  const World& w = world();
  Registered r;
  auto& [reg, set, meas] = r;
  FibreEstimationConfig ec = w.ec;
  ec.refinement.iterations = 0;
  ASSERT_EQ(estimate_fibres(set, ec, w.fc, meas), EstimateStatus::kOk);
  // The cone fits' mean residual: what the refinement minimises (the per-pixel angles move
  // with the noise of each resampling and say little one by one).
  const auto mean_residual = [](const FibreMeasurements& m) {
    double sum = 0;
    int count = 0;
    for (std::size_t p = 0; p < m.valid.size(); ++p) {
      if (m.valid[p]) sum += m.residual[p], ++count;
    }
    return sum / std::max(1, count);
  };
  const double exact = mean_residual(meas);

  const auto injected = injected_shifts(set.n, 0.4f, 3);
  ASSERT_EQ(reg.resample_latest(set, injected), SetStatus::kOk);
  ASSERT_EQ(estimate_fibres(set, ec, w.fc, meas), EstimateStatus::kOk);
  const double misregistered = mean_residual(meas);
  ASSERT_GT(misregistered, 1.2 * exact);

  ec.refinement = ShiftRefinementConfig{};
  RegistrationRefiner refiner;
  ShiftRefinementStats st;
  ASSERT_EQ(refiner.estimate(reg, set, ec, w.fc, meas, nullptr, &st), EstimateStatus::kOk);
  ASSERT_TRUE(st.applied);
  EXPECT_GE(st.iterations, 2);
  EXPECT_GT(st.pixels, 500);
  const double residual = mean_norm(set.sample_shift_px);
  const double put_in = mean_norm(injected);
  EXPECT_GT(put_in, 0.25);
  EXPECT_LT(residual, 0.35 * put_in) << "mean |shift| " << put_in << " px -> " << residual << " px";
  std::printf("mean |shift| %.3f px -> %.3f px in %d steps\n", put_in, residual, st.iterations);
  EXPECT_EQ(set.sample_shift_px[static_cast<std::size_t>(set.n / 2)], Eigen::Vector2f(0, 0));
  const double refined = mean_residual(meas);
  EXPECT_LT(refined, exact + 0.25 * (misregistered - exact))
      << "mean fit residual: exact " << exact << ", misregistered " << misregistered << ", refined " << refined;
}

TEST(RefinementTest, LeavesAnExactRegistrationNearlyWhereItIs) {
  const World& w = world();
  Registered r;
  auto& [reg, set, meas] = r;
  RegistrationRefiner refiner;
  ShiftRefinementStats st;
  ASSERT_EQ(refiner.estimate(reg, set, w.ec, w.fc, meas, nullptr, &st), EstimateStatus::kOk);
  ASSERT_TRUE(st.applied);
  for (const auto& s : set.sample_shift_px) EXPECT_LT(s.norm(), 0.15f) << s.transpose();
}

TEST(RefinementTest, DoesNothingWhenOffForOtherModelsOrWithTooFewPixels) {
  const World& w = world();
  Registered r;
  auto& [reg, set, meas] = r;
  FibreMeasurements plain;
  const std::vector<float> values = set.values;
  RegistrationRefiner refiner;
  ShiftRefinementStats st;
  FibreEstimationConfig ec = w.ec;
  ec.refinement.iterations = 0;
  ASSERT_EQ(refiner.estimate(reg, set, ec, w.fc, meas, nullptr, &st), EstimateStatus::kOk);
  EXPECT_FALSE(st.applied);
  // Off, it is estimate_fibres() itself.
  ASSERT_EQ(estimate_fibres(set, ec, w.fc, plain), EstimateStatus::kOk);
  EXPECT_EQ(meas.angle_rad, plain.angle_rad);
  EXPECT_EQ(meas.valid, plain.valid);
  ec = w.ec;
  ec.model = FibreModel::kHarmonic;
  ASSERT_EQ(refiner.estimate(reg, set, ec, w.fc, meas, nullptr, &st), EstimateStatus::kOk);
  EXPECT_FALSE(st.applied);
  ec = w.ec;
  ec.refinement.min_pixels = 10'000'000;
  ASSERT_EQ(refiner.estimate(reg, set, ec, w.fc, meas, nullptr, &st), EstimateStatus::kOk);
  EXPECT_FALSE(st.applied);
  EXPECT_EQ(set.values, values);
  for (const auto& s : set.sample_shift_px) EXPECT_EQ(s, Eigen::Vector2f(0, 0));
  ec = w.ec;
  ec.refinement.stride_px = 0;
  EXPECT_FALSE(ec.validate().empty());
}

// FibreEstimationConfig::smoothing_gate_deg: where a 3×3 neighbourhood holds both tow families
// (the warp beside the weft), the gated average leaves the other family out and is closer to
// the truth; where every neighbour is within the gate it is the ungated average, bit for bit.
TEST(SmoothingGateTest, LeavesTheOtherTowFamilyOutAndChangesNothingElse) {
  const World& w = world();
  Registered r;
  FibreEstimationConfig ec = w.ec;
  ec.refinement.iterations = 0;
  FibreMeasurements single, open, gated;
  ec.smoothing_radius_px = 0;
  ec.smoothing_max_radius_px = 0;  // fixed windows: the gate alone
  ASSERT_EQ(estimate_fibres(r.set, ec, w.fc, single), EstimateStatus::kOk);
  ec.smoothing_radius_px = ec.smoothing_max_radius_px = 1;
  ec.smoothing_gate_deg = 90;
  ASSERT_EQ(estimate_fibres(r.set, ec, w.fc, open), EstimateStatus::kOk);
  ec.smoothing_gate_deg = 30;
  ASSERT_EQ(estimate_fibres(r.set, ec, w.fc, gated), EstimateStatus::kOk);
  ASSERT_EQ(open.valid, gated.valid);
  const int width = r.set.width, height = r.set.height;
  const auto axial_deg = [](double a, double b) {
    const double d = std::abs(std::remainder(a - b, M_PI));
    return d * 180.0 / M_PI;
  };
  const auto error_deg = [&](const FibreMeasurements& m, std::size_t p) {
    const sim::FibreSample t = w.field->sample(r.set.point[p].cast<double>(),
                                               r.set.normal[p].cast<double>(), r.set.triangle_id[p]);
    const double d = std::abs(xy_azimuth_deg(m.direction[p].cast<double>()) - xy_azimuth_deg(t.direction));
    return std::min(d, 180.0 - d);
  };
  int clean = 0, clean_differs = 0, mixed = 0;
  double err_open = 0, err_gated = 0;
  for (int v = 1; v + 1 < height; ++v) {
    for (int u = 1; u + 1 < width; ++u) {
      const std::size_t p = static_cast<std::size_t>(v) * width + u;
      if (!single.valid[p]) continue;
      double widest = 0;
      for (int dv = -1; dv <= 1; ++dv) {
        for (int du = -1; du <= 1; ++du) {
          const std::size_t q = static_cast<std::size_t>(v + dv) * width + (u + du);
          if (single.valid[q]) widest = std::max(widest, axial_deg(single.angle_rad[q], single.angle_rad[p]));
        }
      }
      if (widest < 25) {
        ++clean;
        clean_differs += open.angle_rad[p] != gated.angle_rad[p] || open.tilt_rad[p] != gated.tilt_rad[p];
      } else if (widest > 60) {
        ++mixed;
        err_open += error_deg(open, p);
        err_gated += error_deg(gated, p);
      }
    }
  }
  ASSERT_GT(clean, 10000);
  EXPECT_EQ(clean_differs, 0);
  ASSERT_GT(mixed, 200);
  err_open /= mixed, err_gated /= mixed;
  std::printf("%d clean pixels, %d mixed: mean azimuth error %.3f deg ungated, %.3f gated\n", clean,
              mixed, err_open, err_gated);
  EXPECT_LT(err_gated, 0.7 * err_open) << "mixed pixels " << mixed;
  ec.smoothing_gate_deg = 0;
  EXPECT_FALSE(ec.validate().empty());
}

}  // namespace
}  // namespace cfrp::mapping
