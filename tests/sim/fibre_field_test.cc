// Fibre fields (sim/fibre_field.h, docs/fibre-field.md): unit axes, UD angle and tangency,
// weave and twill patterns, crimp, gaps, waviness statistics, misalignment patch, draping,
// presets, config validation, and the per-face PLY file (round trip and error cases).
#include "sim/fibre_field.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <numbers>
#include <random>

#include "sim/parts.h"

namespace cfrp::sim {
namespace {

using Eigen::Vector3d;
using ::testing::HasSubstr;

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;

// Axial angle of the XY projection of f, in degrees, in [0, 180).
double azimuth_deg(const Vector3d& f) {
  double a = std::atan2(f.y(), f.x()) / kDeg;
  a = std::fmod(a, 180.0);
  if (a < 0) a += 180.0;
  if (a >= 180.0 - 1e-12) a -= 180.0;
  return a;
}

// Signed axial difference a − b in (−90, 90].
double axial_diff_deg(double a, double b) {
  double d = std::fmod(a - b, 180.0);
  if (d > 90) d -= 180;
  if (d <= -90) d += 180;
  return d;
}

FibreFieldConfig clean(FibreFieldType type, double angle_deg) {
  FibreFieldConfig c;
  c.type = type;
  c.angle_deg = angle_deg;
  c.crimp_deg = 0;
  c.waviness_std_deg = 0;
  c.gap_width_mm = 0;
  c.texture_contrast = 0;
  return c;
}

FibreSample at(const FibreField& f, double x_mm, double y_mm,
               const Vector3d& n = Vector3d::UnitZ()) {
  return f.sample(Vector3d(x_mm * 1e-3, y_mm * 1e-3, 0.01), n, -1);
}

TEST(FibreFieldTest, DirectionsAreUnitAndSamplesInRangeForEveryType) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> pos(-0.2, 0.2), comp(-1.0, 1.0);
  for (const char* name : {"ud30+patch", "weave+patch", "twill+patch"}) {
    FibreFieldConfig c = fibre_field_preset(name);
    c.texture_contrast = 0.15;
    const auto field = make_fibre_field(c);
    for (int k = 0; k < 2000; ++k) {
      Vector3d n(comp(rng), comp(rng), std::abs(comp(rng)) + 0.05);
      n.normalize();
      const FibreSample s = field->sample(Vector3d(pos(rng), pos(rng), 0.0), n, k);
      ASSERT_NEAR(s.direction.norm(), 1.0, 1e-9) << name;
      ASSERT_TRUE(s.coverage == 0.0 || s.coverage == 1.0) << name;
      ASSERT_GE(s.texture, 1.0 - c.texture_contrast - 1e-12) << name;
      ASSERT_LE(s.texture, 1.0 + c.texture_contrast + 1e-12) << name;
      // Crimp tilts at most θ_c out of the tangent plane (waviness and patch stay in-plane).
      ASSERT_LE(std::abs(s.direction.dot(n)), std::sin(c.crimp_deg * kDeg) + 1e-9) << name;
    }
  }
}

TEST(FibreFieldTest, UnidirectionalIsTangentOnAFlatPatch) {
  FibreFieldConfig c = fibre_field_preset("ud30");
  c.crimp_deg = 0;
  const auto field = make_fibre_field(c);
  for (double x = -50; x <= 50; x += 7.3) {
    for (double y = -50; y <= 50; y += 6.1) {
      EXPECT_NEAR(at(*field, x, y).direction.z(), 0.0, 1e-12);
    }
  }
}

TEST(FibreFieldTest, UnidirectionalAngleEqualsConfiguredAngleModulo180) {
  for (double angle : {0.0, 17.5, 45.0, 90.0, 135.0, 179.0, -20.0, 200.0, -135.0}) {
    const auto field = make_fibre_field(clean(FibreFieldType::kUnidirectional, angle));
    for (double x : {-120.0, 0.3, 55.0}) {
      for (double y : {-33.0, 1.7, 80.0}) {
        const double got = azimuth_deg(at(*field, x, y).direction);
        EXPECT_NEAR(axial_diff_deg(got, angle), 0.0, 1e-9) << "angle " << angle;
      }
    }
  }
}

TEST(FibreFieldTest, PlainWeaveAlternatesWarpAndWeftByTow) {
  FibreFieldConfig c = clean(FibreFieldType::kPlainWeave, 0);
  c.tow_width_mm = 3;
  const auto field = make_fibre_field(c);
  for (int i = -6; i <= 6; ++i) {
    for (int j = -6; j <= 6; ++j) {
      const double expected = ((i + j) % 2 + 2) % 2 == 0 ? 0.0 : 90.0;  // warp on top: (i+j) even
      const FibreSample s = at(*field, (i + 0.5) * 3.0, (j + 0.5) * 3.0);
      EXPECT_NEAR(axial_diff_deg(azimuth_deg(s.direction), expected), 0.0, 1e-9)
          << "cell " << i << ", " << j;
    }
  }
}

TEST(FibreFieldTest, TwillHasThePeriodFourDiagonalPatternOnARotatedLattice) {
  FibreFieldConfig c = clean(FibreFieldType::kTwill, 45);
  c.tow_width_mm = 4;
  const auto field = make_fibre_field(c);
  const Eigen::Vector2d d(std::cos(45 * kDeg), std::sin(45 * kDeg)), dp(-d.y(), d.x());
  auto warp_on_top = [&](int i, int j) {
    const Eigen::Vector2d q = ((i + 0.5) * 4.0) * d + ((j + 0.5) * 4.0) * dp;
    const double az = azimuth_deg(at(*field, q.x(), q.y()).direction);
    const bool warp = std::abs(axial_diff_deg(az, 45)) < 1e-6;
    EXPECT_TRUE(warp || std::abs(axial_diff_deg(az, 135)) < 1e-6) << "neither ±45: " << az;
    return warp;
  };
  int differs_at_half_period = 0;
  for (int i = -8; i < 8; ++i) {
    for (int j = -8; j < 8; ++j) {
      const bool w = warp_on_top(i, j);
      EXPECT_EQ(w, (((i + j) % 4 + 4) % 4) < 2) << "cell " << i << ", " << j;
      EXPECT_EQ(w, warp_on_top(i + 4, j));
      EXPECT_EQ(w, warp_on_top(i, j + 4));
      differs_at_half_period += w != warp_on_top(i + 2, j);
    }
  }
  EXPECT_EQ(differs_at_half_period, 256) << "a 2/2 twill flips at half its period";
}

TEST(FibreFieldTest, CrimpTiltsAlongTheFloat) {
  FibreFieldConfig c = clean(FibreFieldType::kPlainWeave, 0);
  c.tow_width_mm = 3;
  c.crimp_deg = 6;
  const auto field = make_fibre_field(c);
  // Cell (0, 0): warp on top, float from x = 0 to 3 mm, centre at 1.5 mm.
  for (double frac : {0.05, 0.25, 0.5, 0.75, 0.95}) {
    const FibreSample s = at(*field, frac * 3.0, 1.5);
    const double theta = -6 * kDeg * std::sin(kPi * (frac - 0.5));
    EXPECT_NEAR(s.direction.z(), std::sin(theta), 1e-9) << frac;
    EXPECT_GT(s.direction.x(), 0.99);
  }
  // Cell (1, 0): weft on top, float along y from 0 to 3 mm.
  const FibreSample s = at(*field, 4.5, 0.3);
  EXPECT_NEAR(std::abs(s.direction.y()), std::cos(6 * kDeg * std::sin(kPi * 0.4)), 1e-9);
  EXPECT_NEAR(s.direction.z() * s.direction.y(),
              std::sin(6 * kDeg * std::sin(kPi * 0.4)) * std::cos(6 * kDeg * std::sin(kPi * 0.4)),
              1e-9);
}

TEST(FibreFieldTest, UnidirectionalIgnoresCrimp) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 10);
  c.crimp_deg = 6;
  const auto field = make_fibre_field(c);
  EXPECT_NEAR(at(*field, 1.0, 2.0).direction.z(), 0.0, 1e-12);
}

TEST(FibreFieldTest, GapsHaveZeroCoverageCentredOnTowBoundaries) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 0);
  c.tow_width_mm = 3;
  c.gap_width_mm = 0.4;
  const auto field = make_fibre_field(c);
  for (int k = -3; k <= 3; ++k) {
    for (double x : {-10.0, 0.0, 37.0}) {
      EXPECT_EQ(at(*field, x, 3.0 * k).coverage, 0.0);
      EXPECT_EQ(at(*field, x, 3.0 * k + 0.18).coverage, 0.0);
      EXPECT_EQ(at(*field, x, 3.0 * k - 0.18).coverage, 0.0);
      EXPECT_EQ(at(*field, x, 3.0 * k + 0.22).coverage, 1.0);
      EXPECT_EQ(at(*field, x, 3.0 * k - 0.22).coverage, 1.0);
      EXPECT_EQ(at(*field, x, 3.0 * k + 1.5).coverage, 1.0);
    }
  }
  // Rotated: at 90° the tows run along Y and the gaps sit at x = 3k mm.
  c.angle_deg = 90;
  const auto rotated = make_fibre_field(c);
  EXPECT_EQ(at(*rotated, 6.0, 11.0).coverage, 0.0);
  EXPECT_EQ(at(*rotated, 7.5, 11.0).coverage, 1.0);
  // Weave: the visible tow's edges; in warp-on-top cell (0, 0) the gap is along y = 0.
  FibreFieldConfig w = clean(FibreFieldType::kPlainWeave, 0);
  w.tow_width_mm = 3;
  w.gap_width_mm = 0.4;
  const auto weave = make_fibre_field(w);
  EXPECT_EQ(at(*weave, 1.5, 0.1).coverage, 0.0);
  EXPECT_EQ(at(*weave, 1.5, 1.5).coverage, 1.0);
  EXPECT_EQ(at(*weave, 4.4, 1.5).coverage, 1.0);  // weft-on-top cell (1, 0): its own centre
  EXPECT_EQ(at(*weave, 3.1, 1.5).coverage, 0.0);  // its edge at x = 3 mm
}

TEST(FibreFieldTest, PatchRotatesByDeltaAtTheCentreAndNotOutside) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 20);
  c.patch = {10.0, -5.0, 20.0, 5.0};
  const auto field = make_fibre_field(c);
  EXPECT_NEAR(axial_diff_deg(azimuth_deg(at(*field, 10.0, -5.0).direction), 25.0), 0.0, 1e-9);
  double max_inside = 0;
  for (int k = 0; k < 36; ++k) {
    const double phi = k * 10 * kDeg;
    // Outside the disc: the configured angle (tows downstream are shifted, not turned).
    for (double r : {20.5, 25.0, 60.0}) {
      const double got =
          azimuth_deg(at(*field, 10 + r * std::cos(phi), -5 + r * std::sin(phi)).direction);
      EXPECT_NEAR(axial_diff_deg(got, 20.0), 0.0, 1e-9) << "r " << r << " phi " << k * 10;
    }
    for (double r : {2.0, 8.0, 14.0, 19.0}) {
      const double got =
          azimuth_deg(at(*field, 10 + r * std::cos(phi), -5 + r * std::sin(phi)).direction);
      max_inside = std::max(max_inside, std::abs(axial_diff_deg(got, 20.0)));
    }
  }
  RecordProperty("max_inside_deg", std::to_string(max_inside));
  EXPECT_LT(max_inside, 5.0 * 1.3) << "rotation inside the patch stays near delta";
  // Smooth: near the centre the rotation is still close to delta.
  EXPECT_NEAR(axial_diff_deg(azimuth_deg(at(*field, 10.5, -5.0).direction), 25.0), 0.0, 0.05);

  // Weave: both families turn by delta at the centre.
  FibreFieldConfig w = clean(FibreFieldType::kPlainWeave, 0);
  w.patch = {0.0, 0.0, 25.0, -4.0};
  const auto weave = make_fibre_field(w);
  const double az = azimuth_deg(at(*weave, 0.0, 0.0).direction);
  const double err =
      std::min(std::abs(axial_diff_deg(az, -4.0)), std::abs(axial_diff_deg(az, 86.0)));
  EXPECT_LT(err, 1e-9) << az;
}

TEST(FibreFieldTest, WavinessHasTheConfiguredStdAndIsSmoothAndSeeded) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 0);
  c.waviness_std_deg = 2.0;
  c.waviness_correlation_mm = 8.0;
  c.seed = 42;
  const auto field = make_fibre_field(c);
  double sum = 0, sum2 = 0, max_step = 0;
  int n = 0;
  for (double x = -300; x <= 300; x += 3.0) {
    for (double y = -300; y <= 300; y += 3.0) {
      const double a = axial_diff_deg(azimuth_deg(at(*field, x, y).direction), 0.0);
      const double b = axial_diff_deg(azimuth_deg(at(*field, x + 0.05, y + 0.05).direction), 0.0);
      max_step = std::max(max_step, std::abs(a - b));
      sum += a;
      sum2 += a * a;
      ++n;
    }
  }
  const double mean = sum / n, sd = std::sqrt(sum2 / n - mean * mean);
  RecordProperty("angle_std_deg", std::to_string(sd));
  RecordProperty("max_step_deg", std::to_string(max_step));
  EXPECT_LT(std::abs(mean), 0.3);
  EXPECT_NEAR(sd, 2.0, 0.3);
  EXPECT_LT(max_step, 0.2) << "not smooth at 0.07 mm";
  // Same seed → same field; another seed → another field.
  const auto same = make_fibre_field(c);
  c.seed = 43;
  const auto other = make_fibre_field(c);
  EXPECT_EQ(at(*field, 12.3, 4.5).direction, at(*same, 12.3, 4.5).direction);
  EXPECT_GT((at(*field, 12.3, 4.5).direction - at(*other, 12.3, 4.5).direction).norm(), 1e-6);
}

TEST(FibreFieldTest, TextureVariesAcrossButNotAlongTheFibre) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 0);
  c.texture_contrast = 0.1;
  const auto field = make_fibre_field(c);
  double lo = 2, hi = 0;
  for (double y = 0; y < 3.0; y += 0.01) {
    const double a = at(*field, 5.0, y).texture;
    EXPECT_DOUBLE_EQ(a, at(*field, 47.0, y).texture) << "striations run along the fibre";
    lo = std::min(lo, a);
    hi = std::max(hi, a);
  }
  EXPECT_GT(hi - lo, 0.08);
  const auto flat = make_fibre_field(clean(FibreFieldType::kUnidirectional, 0));
  EXPECT_EQ(at(*flat, 1.0, 1.0).texture, 1.0);
}

// Pixel footprint (docs/fibre-field.md "Pixel footprint"): footprint 0 is the point sample, bit
// for bit, for every field type with everything switched on.
TEST(FibreFieldTest, ZeroFootprintReproducesThePointSampleExactly) {
  for (const char* name : {"ud30", "weave+patch", "twill"}) {
    FibreFieldConfig c = fibre_field_preset(name);
    c.gap_width_mm = 0.4;
    const auto field = make_fibre_field(c);
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<double> pos(-0.05, 0.05), tilt(-0.4, 0.4);
    for (int i = 0; i < 2000; ++i) {
      const Vector3d p(pos(rng), pos(rng), 0.01);
      const Vector3d n = Vector3d(tilt(rng), tilt(rng), 1.0).normalized();
      const FibreSample a = field->sample(p, n, -1), b = field->sample_area(p, n, -1, 0.0);
      ASSERT_EQ(a.direction, b.direction) << name << " " << i;
      ASSERT_EQ(a.coverage, b.coverage) << name << " " << i;
      ASSERT_EQ(a.texture, b.texture) << name << " " << i;
      ASSERT_EQ(b.footprint_coverage, b.coverage) << name << " " << i;
      ASSERT_EQ(a.footprint_coverage, a.coverage) << name << " " << i;
    }
  }
}

// The filtered texture and coverage are the box averages of the point values across the tows
// (numerically integrated here), and the striations' variance over sub-pixel positions falls
// as the footprint grows. Direction and coverage stay the point values.
TEST(FibreFieldTest, FootprintBoxFiltersTextureAndCoverageAcrossTheTows) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 0);
  c.texture_contrast = 0.1;
  c.gap_width_mm = 0.4;
  const auto field = make_fibre_field(c);
  const Vector3d n = Vector3d::UnitZ();
  auto box_mean = [&](double y_mm, double width_mm, bool coverage) {
    constexpr int kSteps = 2000;
    double sum = 0;
    for (int k = 0; k < kSteps; ++k) {
      const double y = y_mm + width_mm * ((k + 0.5) / kSteps - 0.5);
      const FibreSample s = at(*field, 5.0, y);
      sum += coverage ? s.coverage : s.texture;
    }
    return sum / kSteps;
  };
  double worst_tex = 0, worst_cov = 0, partial = 0;
  for (double width_mm : {0.05, 0.15, 0.3}) {
    for (double y = 0.05; y < 3.0; y += 0.0371) {
      const Vector3d p(5e-3, y * 1e-3, 0.01);
      const FibreSample point = field->sample(p, n, -1);
      const FibreSample area = field->sample_area(p, n, -1, width_mm * 1e-3);
      EXPECT_EQ(area.direction, point.direction);
      EXPECT_EQ(area.coverage, point.coverage);
      worst_cov =
          std::max(worst_cov, std::abs(area.footprint_coverage - box_mean(y, width_mm, true)));
      if (area.footprint_coverage > 0 && area.footprint_coverage < 1) ++partial;
      // Striations exact; the edge darkening's Gaussian is moment-matched (≲ 1e−4 of A here).
      // Only where the box lies inside one tow, off the gap (straddling boxes keep the centre's
      // tow phases and are mostly resin).
      if (y > 0.2 + 0.5 * width_mm && y < 2.8 - 0.5 * width_mm) {
        worst_tex = std::max(worst_tex, std::abs(area.texture - box_mean(y, width_mm, false)));
      }
    }
  }
  std::printf("footprint filter: worst |texture − box mean| %.2e, |coverage − box mean| %.2e\n",
              worst_tex, worst_cov);
  EXPECT_LT(worst_tex, 2e-4);
  EXPECT_LT(worst_cov, 2e-3);
  EXPECT_GT(partial, 5) << "footprints straddling a gap edge see partial coverage";

  // Sub-pixel shifts: std of A over shifts within ±0.075 mm of tow-interior points.
  auto shift_std = [&](double width_mm) {
    double sum = 0, sum2 = 0;
    int count = 0;
    for (double y0 = 0.8; y0 < 2.2; y0 += 0.2) {
      for (double dy = -0.075; dy <= 0.075; dy += 0.005) {
        const double a =
            field->sample_area(Vector3d(5e-3, (y0 + dy) * 1e-3, 0.01), n, -1, width_mm * 1e-3)
                .texture;
        sum += a;
        sum2 += a * a;
        ++count;
      }
    }
    const double mean = sum / count;
    return std::sqrt(std::max(0.0, sum2 / count - mean * mean));
  };
  double last = shift_std(0.0);
  std::printf("texture std over sub-pixel shifts: footprint 0 mm %.5f", last);
  for (double width_mm : {0.05, 0.1, 0.15, 0.25}) {
    const double now = shift_std(width_mm);
    std::printf(", %.2f mm %.5f", width_mm, now);
    EXPECT_LT(now, last) << width_mm;
    last = now;
  }
  std::printf("\n");
}

// On a surface sloping across the tows the footprint covers less of the lattice coordinate:
// tilting the normal by α about the fibre is a flat footprint of width · cos α.
TEST(FibreFieldTest, FootprintAcrossASlopeShrinksByTheCosineOfTheSlope) {
  FibreFieldConfig c = clean(FibreFieldType::kUnidirectional, 0);
  c.texture_contrast = 0.1;
  c.gap_width_mm = 0.3;
  const auto field = make_fibre_field(c);
  const double alpha = 0.5;
  const Vector3d tilted(0.0, std::sin(alpha), std::cos(alpha));
  for (double y = 0.0; y < 3.0; y += 0.05) {
    const Vector3d p(5e-3, y * 1e-3, 0.01);
    const FibreSample a = field->sample_area(p, tilted, -1, 0.2e-3);
    const FibreSample b = field->sample_area(p, Vector3d::UnitZ(), -1, 0.2e-3 * std::cos(alpha));
    EXPECT_NEAR(a.texture, b.texture, 1e-12) << y;
    EXPECT_NEAR(a.footprint_coverage, b.footprint_coverage, 1e-12) << y;
  }
  // Fields without sub-face detail: the default is the point sample.
  struct Constant final : FibreField {
    FibreSample sample(const Vector3d&, const Vector3d&, int) const override {
      FibreSample s;
      s.coverage = 0.25;
      s.texture = 0.9;
      return s;
    }
  } constant;
  const FibreSample s = constant.sample_area(Vector3d::Zero(), Vector3d::UnitZ(), 0, 1e-3);
  EXPECT_EQ(s.coverage, 0.25);
  EXPECT_EQ(s.footprint_coverage, 0.25);
  EXPECT_EQ(s.texture, 0.9);
}

TEST(FibreFieldTest, DrapingOnATiltedNormalStaysTangent) {
  for (const char* name : {"ud0", "ud60", "weave", "twill+patch"}) {
    FibreFieldConfig c = fibre_field_preset(name);
    c.crimp_deg = 0;
    const auto field = make_fibre_field(c);
    for (const Vector3d& raw : {Vector3d(0.3, -0.5, 1.0), Vector3d(-0.9, 0.2, 0.4),
                                Vector3d(0.0, 1.0, 0.05), Vector3d(0.7, 0.7, 0.1)}) {
      const Vector3d n = raw.normalized();
      for (double x : {-7.0, 2.0, 11.0}) {
        const FibreSample s = at(*field, x, 3.3, n);
        EXPECT_NEAR(s.direction.dot(n), 0.0, 1e-12) << name;
        EXPECT_NEAR(s.direction.norm(), 1.0, 1e-12);
      }
    }
  }
  // UD: f is the projection of d: it lies in span(d, n).
  const auto ud = make_fibre_field(clean(FibreFieldType::kUnidirectional, 30));
  const Vector3d d(std::cos(30 * kDeg), std::sin(30 * kDeg), 0),
      n = Vector3d(0.3, -0.5, 1).normalized();
  const Vector3d f = at(*ud, 0, 0, n).direction;
  EXPECT_NEAR(f.dot(d.cross(n)), 0.0, 1e-12);
  EXPECT_GT(f.dot(d), 0.9);
}

TEST(FibreFieldTest, WallFacingTheFibresFallsBackToVertical) {
  const auto ud = make_fibre_field(clean(FibreFieldType::kUnidirectional, 0));
  for (const Vector3d& n : {Vector3d(1, 0, 0), Vector3d(-1, 0, 0)}) {
    const Vector3d f = at(*ud, 1, 1, n).direction;
    EXPECT_NEAR(std::abs(f.z()), 1.0, 1e-12);
  }
  // Close to it the projection is used and still tangent and unit.
  const Vector3d n = Vector3d(1, 1e-4, 1e-4).normalized();
  const Vector3d f = at(*ud, 1, 1, n).direction;
  EXPECT_NEAR(f.dot(n), 0.0, 1e-9);
  EXPECT_NEAR(f.norm(), 1.0, 1e-12);
}

TEST(FibreFieldTest, Presets) {
  EXPECT_EQ(fibre_field_preset("ud0").type, FibreFieldType::kUnidirectional);
  EXPECT_EQ(fibre_field_preset("ud45").angle_deg, 45.0);
  EXPECT_EQ(fibre_field_preset("ud90").angle_deg, 90.0);
  EXPECT_EQ(fibre_field_preset("ud-22.5").angle_deg, -22.5);
  EXPECT_EQ(fibre_field_preset("ud0").patch.radius_mm, 0.0);
  const FibreFieldConfig weave = fibre_field_preset("weave");
  EXPECT_EQ(weave.type, FibreFieldType::kPlainWeave);
  EXPECT_EQ(weave.angle_deg, 0.0);
  const FibreFieldConfig twill = fibre_field_preset("twill+patch");
  EXPECT_EQ(twill.type, FibreFieldType::kTwill);
  EXPECT_EQ(twill.angle_deg, 45.0);
  EXPECT_GT(twill.patch.radius_mm, 0.0);
  EXPECT_EQ(twill.patch.delta_deg, 5.0);
  EXPECT_EQ(twill.patch.center_x_mm, 0.0);
  for (const char* name :
       {"ud0", "ud45", "ud90", "ud12.5+patch", "weave", "twill", "weave+patch"}) {
    EXPECT_TRUE(fibre_field_preset(name).validate().empty()) << name;
    EXPECT_NE(make_fibre_field(fibre_field_preset(name)), nullptr);
  }
}

TEST(FibreFieldTest, InvalidPresetNamesThrowListingValidOnes) {
  for (const char* name : {"", "ud", "udx", "ud45x", "ud 45", "weave+", "twill+patchx", "+patch",
                           "plain", "UD0", "udnan"}) {
    try {
      fibre_field_preset(name);
      ADD_FAILURE() << "accepted '" << name << "'";
    } catch (const std::invalid_argument& e) {
      EXPECT_THAT(e.what(), HasSubstr("'" + std::string(name) + "'"));
      EXPECT_THAT(e.what(), HasSubstr("ud<angle"));
      EXPECT_THAT(e.what(), HasSubstr("weave"));
      EXPECT_THAT(e.what(), HasSubstr("twill"));
      EXPECT_THAT(e.what(), HasSubstr("+patch"));
    }
  }
}

TEST(FibreFieldTest, InvalidConfigReportsEveryViolation) {
  FibreFieldConfig c;
  c.tow_width_mm = 0;
  c.angle_deg = std::nan("");
  c.texture_contrast = 1.5;
  EXPECT_EQ(c.validate().size(), 3u);
  try {
    make_fibre_field(c);
    ADD_FAILURE() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("tow_width_mm"));
    EXPECT_THAT(e.what(), HasSubstr("angle_deg"));
    EXPECT_THAT(e.what(), HasSubstr("texture_contrast"));
  }
  FibreFieldConfig g;
  g.gap_width_mm = 3.0;
  EXPECT_EQ(g.validate().size(), 1u);
}

// ---- per-face file --------------------------------------------------------------------------

class FibreFieldFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("cfrp_fibre_field_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::filesystem::path file(const std::string& name) const { return dir_ / name; }
  void write_text(const std::filesystem::path& p, const std::string& text) const {
    std::ofstream(p, std::ios::binary) << text;
  }
  // Two triangles (a unit square).
  static geometry::TriangleMesh square() {
    return geometry::TriangleMesh({{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}},
                                  {{0, 1, 2}, {0, 2, 3}});
  }
  static std::string ascii(const std::string& props, const std::string& faces, int count = 2) {
    return "ply\nformat ascii 1.0\ncomment test\nelement vertex 4\nproperty float x\n"
           "property float y\nproperty float z\nelement face " +
           std::to_string(count) + "\nproperty list uchar int vertex_indices\n" + props +
           "end_header\n"
           "0 0 0\n1 0 0\n1 1 0\n0 1 0\n" +
           faces;
  }
  void expect_error(const std::filesystem::path& p, const geometry::TriangleMesh& mesh,
                    const std::string& what) const {
    try {
      load_fibre_field(p, mesh);
      ADD_FAILURE() << "loaded " << p;
    } catch (const std::runtime_error& e) {
      EXPECT_THAT(e.what(), HasSubstr(p.string()));
      EXPECT_THAT(e.what(), HasSubstr(what));
    }
  }

  std::filesystem::path dir_;
};

constexpr const char* kDirCov =
    "property float fx\nproperty float fy\nproperty float fz\nproperty float coverage\n";

TEST_F(FibreFieldFileTest, BinaryRoundTripOnAPart) {
  const geometry::TriangleMesh mesh = make_three_hills();
  FibreFieldConfig c = fibre_field_preset("twill+patch");
  c.gap_width_mm = 0.8;
  const auto field = make_fibre_field(c);
  write_fibre_field(file("f.ply"), mesh, *field);
  const auto loaded = load_fibre_field(file("f.ply"), mesh);
  int gaps = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const int fi = static_cast<int>(f);
    const Vector3d centroid =
        (mesh.vertex(fi, 0).cast<double>() + mesh.vertex(fi, 1).cast<double>() +
         mesh.vertex(fi, 2).cast<double>()) /
        3.0;
    const Vector3d n = mesh.face_normals()[f].cast<double>();
    const FibreSample truth = field->sample(centroid, n, fi);
    const FibreSample back = loaded->sample(centroid, n, fi);
    ASSERT_GT(std::abs(truth.direction.dot(back.direction)), 1 - 1e-6) << "face " << f;
    ASSERT_EQ(truth.coverage, back.coverage) << "face " << f;
    // A fabric's other yarn family round-trips too: unit, tangent, and not the visible one.
    ASSERT_GT(std::abs(truth.other_direction.dot(back.other_direction)), 1 - 1e-6) << "face " << f;
    ASSERT_NEAR(back.other_direction.norm(), 1.0, 1e-6);
    ASSERT_NEAR(back.other_direction.dot(n), 0.0, 1e-5);
    // Projected onto a slope the two families close up (the draping is a projection):
    // |cos| = sin²α / (1 + cos²α), 0.33 at 45°.
    if (n.z() > 0.7) {
      ASSERT_LT(std::abs(back.other_direction.dot(back.direction)), 0.4) << "face " << f;
    }
    gaps += back.coverage == 0;
  }
  EXPECT_GT(gaps, 0);
  EXPECT_EQ(loaded->sample(Vector3d::Zero(), Vector3d::UnitZ(), -1).coverage, 0.0);
  EXPECT_EQ(loaded->sample(Vector3d::Zero(), Vector3d::UnitZ(), 1 << 30).coverage, 0.0);
}

TEST_F(FibreFieldFileTest, AsciiWithoutCoverageLoadsAndNormalises) {
  write_text(file("a.ply"), ascii("property float fx\nproperty float fy\nproperty float fz\n",
                                  "3 0 1 2 2 0 0\n3 0 2 3 0 0.5 0.5\n"));
  const auto f = load_fibre_field(file("a.ply"), square());
  const FibreSample s0 = f->sample(Vector3d::Zero(), Vector3d::UnitZ(), 0);
  const FibreSample s1 = f->sample(Vector3d::Zero(), Vector3d::UnitZ(), 1);
  EXPECT_NEAR((s0.direction - Vector3d::UnitX()).norm(), 0.0, 1e-7);
  EXPECT_NEAR((s1.direction - Vector3d(0, 1, 1).normalized()).norm(), 0.0, 1e-7);
  EXPECT_EQ(s0.coverage, 1.0);
  EXPECT_EQ(s0.other_direction, Vector3d::Zero());  // no wx wy wz: a single family
}

TEST_F(FibreFieldFileTest, ErrorsNameTheFileAndTheProblem) {
  const geometry::TriangleMesh mesh = square();
  expect_error(file("missing.ply"), mesh, "cannot open");

  write_text(file("notply.ply"), "solid x\nfacet normal 0 0 1\n");
  expect_error(file("notply.ply"), mesh, "not a PLY file");

  write_text(file("count.ply"), ascii(kDirCov, "3 0 1 2 1 0 0 1\n", 1));
  expect_error(file("count.ply"), mesh, "has 1 faces but the mesh has 2");

  write_text(file("nan.ply"), ascii(kDirCov, "3 0 1 2 1 0 0 1\n3 0 2 3 nan 0 0 1\n"));
  expect_error(file("nan.ply"), mesh, "face 1: direction");
  expect_error(file("nan.ply"), mesh, "not finite");

  write_text(file("zero.ply"), ascii(kDirCov, "3 0 1 2 0 0 0 1\n3 0 2 3 1 0 0 1\n"));
  expect_error(file("zero.ply"), mesh, "face 0: direction (0, 0, 0) is zero");

  write_text(file("cov.ply"), ascii(kDirCov, "3 0 1 2 1 0 0 1\n3 0 2 3 1 0 0 1.5\n"));
  expect_error(file("cov.ply"), mesh, "coverage");

  write_text(file("somew.ply"), ascii(std::string(kDirCov) + "property float wx\n",
                                      "3 0 1 2 1 0 0 1 0\n3 0 2 3 1 0 0 1 0\n"));
  expect_error(file("somew.ply"), mesh, "only some of wx, wy, wz");

  write_text(file("nofx.ply"),
             ascii("property float fy\nproperty float fz\n", "3 0 1 2 0 0\n3 0 2 3 0 0\n"));
  expect_error(file("nofx.ply"), mesh, "lacks property fx");

  write_text(file("short.ply"), ascii(kDirCov, "3 0 1 2 1 0 0 1\n3 0 2 3 1 0\n"));
  expect_error(file("short.ply"), mesh, "truncated");

  write_text(file("quad.ply"), ascii(kDirCov, "4 0 1 2 3 1 0 0 1\n3 0 2 3 1 0 0 1\n"));
  expect_error(file("quad.ply"), mesh, "triangles only");

  write_text(file("noface.ply"),
             "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nend_header\n");
  expect_error(file("noface.ply"), mesh, "no 'face' element");

  // A binary file cut short.
  const auto field = make_fibre_field(fibre_field_preset("ud0"));
  write_fibre_field(file("b.ply"), mesh, *field);
  const auto size = std::filesystem::file_size(file("b.ply"));
  std::filesystem::resize_file(file("b.ply"), size - 5);
  expect_error(file("b.ply"), mesh, "truncated");

  EXPECT_THROW(write_fibre_field(dir_ / "no_such_dir" / "x.ply", mesh, *field), std::runtime_error);
}

}  // namespace
}  // namespace cfrp::sim
