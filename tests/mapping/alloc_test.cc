// No heap allocation per frame in steady state: this binary replaces the global operator new
// and counts calls while frames are projected with reused ProjectionBuffers.
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <vector>
#include <cstdlib>
#include <new>

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"
#include "mapping/surface_projector.h"
#include "tests/mapping/test_meshes.h"

namespace {
std::atomic<long> g_allocations{0};

void* counted_alloc(std::size_t n, std::size_t align) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (n == 0) n = 1;
  void* p = align > alignof(std::max_align_t)
                ? std::aligned_alloc(align, (n + align - 1) / align * align)
                : std::malloc(n);
  if (!p) throw std::bad_alloc();
  return p;
}
}  // namespace

void* operator new(std::size_t n) { return counted_alloc(n, 0); }
void* operator new[](std::size_t n) { return counted_alloc(n, 0); }
void* operator new(std::size_t n, std::align_val_t a) {
  return counted_alloc(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a) {
  return counted_alloc(n, static_cast<std::size_t>(a));
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace cfrp::mapping {
namespace {

TEST(SteadyState, CounterSeesAllocations) {
  const long before = g_allocations.load();
  auto v = std::make_unique<std::vector<int>>(100);
  EXPECT_GE(g_allocations.load() - before, 2);
  // Resizing buffers for a larger image allocates (once).
  ProjectionBuffers out;
  const long b2 = g_allocations.load();
  out.resize(64, 32, ProjectionMode::kSurface);
  EXPECT_GT(g_allocations.load() - b2, 0);
}

TEST(SteadyState, NoHeapAllocationPerFrame) {
  const auto mesh = testing::make_grid(0.3, 60, 0.3);
  const auto cam = testing::make_camera(200, 100, 250.0);
  std::vector<geometry::Pose3> poses;
  for (int k = 0; k < 40; ++k) {
    const double a = 0.1 * k;
    const Eigen::Vector3d target(0.1 * std::cos(a), 0.1 * std::sin(a), 0);
    // Includes a close view (near-plane clipping) and an oblique one.
    const double standoff = k % 10 == 0 ? 0.004 : 0.15;
    poses.push_back(testing::look_at(target + Eigen::Vector3d(0.05 * std::sin(a), 0, standoff),
                                     target, {std::cos(a), std::sin(a), 0}));
  }
  // Mesh vertices: points on the surface, some in view.
  const std::vector<Eigen::Vector3f> points = mesh.vertices();
  std::vector<std::uint8_t> visible(points.size());
  for (const auto& backend : available_backends()) {
    auto p = make_surface_projector(backend, mesh);
    for (const ProjectionMode mode : {ProjectionMode::kDepthOnly, ProjectionMode::kSurface,
                                      ProjectionMode::kSurfaceWithNormals}) {
      ProjectionBuffers out;
      ASSERT_EQ(p->project(cam, poses[0], mode, out), ProjectionStatus::kOk);  // sizes buffers
      const long before = g_allocations.load();
      std::size_t hits = 0;
      for (const auto& T : poses) {
        ASSERT_EQ(p->project(cam, T, mode, out), ProjectionStatus::kOk);
        hits += check_visibility(out, points, 1e-3, visible).num_visible;
      }
      EXPECT_EQ(g_allocations.load() - before, 0) << backend << " mode " << static_cast<int>(mode);
      EXPECT_GT(hits, 0u);
    }
  }
}

// The real-time fibre path: sliding-window registration (projection of each new frame, forward
// projection into the set) and estimate_fibres() with the default (Gauss–Newton) cone solver and
// the grid solver, and the registration refinement, over many sets; also refused frames and sets.
TEST(SteadyState, NoHeapAllocationPerSetInRegistrationAndEstimation) {
  constexpr double kPi = 3.14159265358979323846;
  const auto mesh = testing::make_grid(0.3, 60, 0.3);
  const auto cam = testing::make_camera(200, 100, 250.0);
  constexpr int kN = 8;
  // Images of a fibre-like surface: brightness modulated with the LED azimuth, a spatial ramp.
  std::vector<cv::Mat> images;
  for (int led = 0; led < kN; ++led) {
    cv::Mat im(100, 200, CV_16UC1);
    for (int v = 0; v < 100; ++v) {
      for (int u = 0; u < 200; ++u) {
        const double a = 2 * kPi * led / kN;
        im.at<std::uint16_t>(v, u) = static_cast<std::uint16_t>(
            900 + 600 * std::cos(2 * (a - 0.4 - 0.002 * u)) + 2 * v);
      }
    }
    images.push_back(im);
  }
  const cv::Mat wrong_size(50, 200, CV_16UC1, cv::Scalar(100));
  FibreEstimationConfig ec;
  for (int i = 0; i < kN; ++i) {
    const double a = 2 * kPi * i / kN;
    ec.led_positions_camera.emplace_back(0.0866 * std::cos(a), 0.0866 * std::sin(a), 0.0);
  }
  SurfaceFilterConfig fc;
  fc.max_inclination_deg = 30;
  // The synthetic images are no cone model: accept every fitted pixel, so that the refinement
  // has pixels to work on.
  ec.min_modulation = 0;
  ec.max_residual = 1.0;
  ec.refinement.max_residual = 1.0;
  ec.refinement.min_pixels = 50;
  // The default solver also on a grid of step 3 (RegistrationConfig::grid_step_px: the images
  // prefiltered on arrival).
  const std::pair<ConeSolver, int> runs[] = {{ConeSolver::kGaussNewton, 1},
                                             {ConeSolver::kGridGaussNewton, 1},
                                             {ConeSolver::kGridGaussNewton, 3},
                                             {ConeSolver::kGridSearch, 1}};
  for (const auto& [solver, step] : runs) {
    ec.cone.solver = solver;
    RegistrationConfig rc;
    rc.grid_step_px = step;
    Registration reg(mesh, cam, rc);
    RegisteredSet set;
    FibreMeasurements meas;
    RegistrationRefiner refiner;
    int refined = 0;
    auto pose = [](int k) {
      const Eigen::Vector3d eye(-0.05 + 0.0008 * k, 0.01, 0.15);
      return testing::look_at(eye, eye - Eigen::Vector3d(0, 0, 0.15));
    };
    // Warm-up: every slot holds a frame, every output buffer is sized.
    int k = 0;
    for (; k < 2 * kN; ++k) {
      ASSERT_EQ(reg.add_frame({images[k % kN], pose(k), k % kN, static_cast<std::uint64_t>(k)}),
                SetStatus::kOk);
      if (reg.register_latest(set) == SetStatus::kOk) refiner.estimate(reg, set, ec, fc, meas);
    }
    const long before = g_allocations.load();
    std::uint64_t fitted = 0;
    int sets = 0;
    const int end = solver == ConeSolver::kGridSearch ? k + 3 : k + 40;
    for (; k < end; ++k) {
      // A refused frame now and then (wrong size): counted, no allocation either.
      if (k % 17 == 0) {
        EXPECT_EQ(reg.add_frame({wrong_size, pose(k), k % kN, static_cast<std::uint64_t>(k)}),
                  SetStatus::kBadImage);
      }
      ASSERT_EQ(reg.add_frame({images[k % kN], pose(k), k % kN, static_cast<std::uint64_t>(k)}),
                SetStatus::kOk);
      if (reg.register_latest(set) != SetStatus::kOk) continue;
      // With the registration refinement (subset fits, shifts, resampling, then the estimation).
      ShiftRefinementStats rs;
      ASSERT_EQ(refiner.estimate(reg, set, ec, fc, meas, nullptr, &rs), EstimateStatus::kOk);
      refined += rs.applied ? 1 : 0;
      // Pixels that reached the per-pixel fit (the synthetic images need not look like fibres).
      fitted += meas.accepted + meas.rejected_low_modulation + meas.rejected_residual +
                meas.rejected_ill_conditioned;
      ++sets;
    }
    EXPECT_EQ(g_allocations.load() - before, 0) << "solver " << static_cast<int>(solver) << " step " << step;
    EXPECT_GT(sets, 0);
    EXPECT_GT(refined, 0) << "solver " << static_cast<int>(solver);
    EXPECT_GT(fitted, 1000u) << "solver " << static_cast<int>(solver) << " step " << step;
  }
}

}  // namespace
}  // namespace cfrp::mapping
