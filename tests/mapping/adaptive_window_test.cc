// The estimator's noise prediction (FibreMeasurements::sigma_rad) and the neighbourhood that
// grows where the camera noise needs it (FibreEstimationConfig::smoothing_max_radius_px,
// smoothing_target_sigma_deg), on a set the simulator renders: a unidirectional field on Three
// Hills at 400×200 px, exact poses, a wide specular lobe (σ = 0.3 rad: weak modulation, so the
// camera noise dominates the per-pixel angle).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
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
  std::unique_ptr<sim::FibreField> field = sim::make_fibre_field(sim::fibre_field_preset("ud30"));
  sim::Sensor sensor;
  RegisteredSet set;
  FibreEstimationConfig ec;
  SurfaceFilterConfig fc;

  World() {
    sensor = sim::make_sensor(testing::small_sensor_config(0.3));
    const int n = sensor.nominal.ring.count;
    RegistrationConfig rc;
    rc.set_size = n;
    rc.pose_smoothing_degree = -1;  // exact poses
    Registration reg(mesh, geometry::PinholeCamera(sensor.nominal.camera), rc);
    for (const PosedImage& f : testing::render_frames(mesh, *field, sensor, n)) {
      EXPECT_EQ(reg.add_frame(f), SetStatus::kOk);
    }
    EXPECT_EQ(reg.register_latest(set), SetStatus::kOk);
    testing::configure_from_sensor_truth(sensor, ec, fc);
    ec.refinement.iterations = 0;
  }

  // Axial azimuth error (deg) of pixel p against the field.
  double error_deg(const FibreMeasurements& m, std::size_t p) const {
    const sim::FibreSample t =
        field->sample(set.point[p].cast<double>(), set.normal[p].cast<double>(), set.triangle_id[p]);
    const double d = std::abs(xy_azimuth_deg(m.direction[p].cast<double>()) - xy_azimuth_deg(t.direction));
    return std::min(d, 180.0 - d);
  }
};

const World& world() {
  static const World w;
  return w;
}

// Per pixel (no averaging) the predicted σ is the scale of the error: the median of |error| / σ
// is near a Gaussian's (0.674; the camera noise is not the only error, and the tail of pixels
// whose fit went wrong is heavier), and the pixels predicted noisiest are the ones with the
// larger errors.
TEST(AdaptiveWindowTest, PredictedSigmaIsTheScaleOfThePerPixelError) {
  const World& w = world();
  FibreEstimationConfig ec = w.ec;
  ec.smoothing_radius_px = ec.smoothing_max_radius_px = 0;
  FibreMeasurements m;
  ASSERT_EQ(estimate_fibres(w.set, ec, w.fc, m), EstimateStatus::kOk);
  std::vector<std::pair<double, double>> pe;  // (predicted deg, error deg)
  std::vector<double> ratio;
  for (std::size_t p = 0; p < m.valid.size(); ++p) {
    if (!m.valid[p]) continue;
    EXPECT_EQ(m.window_radius_px[p], 0);
    ASSERT_GT(m.sigma_rad[p], 0) << p;
    pe.emplace_back(m.sigma_rad[p] * 180.0 / M_PI, w.error_deg(m, p));
    ratio.push_back(pe.back().second / pe.back().first);
  }
  ASSERT_GT(pe.size(), 5000u);
  const auto median = [](std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  std::sort(pe.begin(), pe.end());
  const std::size_t q = pe.size() / 4;
  std::vector<double> best, worst;
  for (std::size_t i = 0; i < q; ++i) best.push_back(pe[i].second), worst.push_back(pe[pe.size() - 1 - i].second);
  const double r50 = median(ratio), e_best = median(best), e_worst = median(worst);
  std::printf("%zu pixels: median |error| / predicted sigma %.3f (Gaussian 0.674); median error of "
              "the quarter predicted best %.3f deg, worst %.3f deg\n", pe.size(), r50, e_best, e_worst);
  EXPECT_GT(r50, 0.75 * 0.674);
  EXPECT_LT(r50, 1.5 * 0.674);
  EXPECT_GT(e_worst, 1.5 * e_best);
}

// With the wide lobe the 3 × 3 average is above the target noise: most pixels grow to 5 × 5,
// their predicted σ falls, and the error falls with it. A target every 3 × 3 average meets
// changes nothing: the result is the fixed window's, bit for bit.
TEST(AdaptiveWindowTest, GrowsWhereTheNoiseNeedsItAndNowhereElse) {
  const World& w = world();
  FibreEstimationConfig ec = w.ec;
  ec.smoothing_radius_px = 1;
  ec.smoothing_max_radius_px = 1;
  FibreMeasurements fixed, grown, loose;
  ASSERT_EQ(estimate_fibres(w.set, ec, w.fc, fixed), EstimateStatus::kOk);
  ec.smoothing_max_radius_px = 2;
  ec.smoothing_target_sigma_deg = 0.25;
  ASSERT_EQ(estimate_fibres(w.set, ec, w.fc, grown), EstimateStatus::kOk);
  ec.smoothing_target_sigma_deg = 10;
  ASSERT_EQ(estimate_fibres(w.set, ec, w.fc, loose), EstimateStatus::kOk);
  ASSERT_EQ(fixed.valid, grown.valid);
  EXPECT_EQ(fixed.angle_rad, loose.angle_rad);
  EXPECT_EQ(fixed.tilt_rad, loose.tilt_rad);
  const float target = static_cast<float>(0.25 * M_PI / 180);
  int n = 0, wide = 0, wide_over = 0, narrow_over = 0;
  double err_fixed = 0, err_grown = 0, sigma_fixed = 0, sigma_grown = 0;
  for (std::size_t p = 0; p < fixed.valid.size(); ++p) {
    if (!fixed.valid[p]) continue;
    ++n;
    EXPECT_EQ(fixed.window_radius_px[p], 1);
    EXPECT_EQ(loose.window_radius_px[p], 1);
    ASSERT_GE(grown.window_radius_px[p], 1);
    ASSERT_LE(grown.window_radius_px[p], 2);
    if (grown.window_radius_px[p] == 2) {
      ++wide;
      wide_over += grown.sigma_rad[p] > target;
      // It grew because the 3 × 3 prediction was above the target.
      EXPECT_GT(fixed.sigma_rad[p], target) << p;
    } else {
      narrow_over += grown.sigma_rad[p] > 1.0001f * target;
      EXPECT_EQ(grown.angle_rad[p], fixed.angle_rad[p]) << p;
    }
    err_fixed += w.error_deg(fixed, p);
    err_grown += w.error_deg(grown, p);
    sigma_fixed += fixed.sigma_rad[p];
    sigma_grown += grown.sigma_rad[p];
  }
  ASSERT_GT(n, 5000);
  std::printf("%d pixels, %d grew to 5x5 (%d of them still above the target); mean error %.3f -> "
              "%.3f deg, mean predicted sigma %.3f -> %.3f deg\n", n, wide, wide_over,
              err_fixed / n, err_grown / n, sigma_fixed / n * 180 / M_PI, sigma_grown / n * 180 / M_PI);
  EXPECT_EQ(narrow_over, 0);
  EXPECT_GT(wide, n / 2);
  EXPECT_LT(sigma_grown, 0.8 * sigma_fixed);
  EXPECT_LT(err_grown, 0.85 * err_fixed);
}

TEST(AdaptiveWindowTest, ConfigIsChecked) {
  FibreEstimationConfig ec = world().ec;
  EXPECT_TRUE(ec.validate().empty());
  ec.smoothing_radius_px = 2;
  ec.smoothing_max_radius_px = 1;  // a fixed 5 × 5 window
  EXPECT_TRUE(ec.validate().empty());
  ec.smoothing_max_radius_px = 9;
  EXPECT_FALSE(ec.validate().empty());
  ec.smoothing_max_radius_px = 3;
  ec.smoothing_target_sigma_deg = 0;
  EXPECT_FALSE(ec.validate().empty());
  ec.smoothing_target_sigma_deg = NAN;
  EXPECT_FALSE(ec.validate().empty());
}

}  // namespace
}  // namespace cfrp::mapping
