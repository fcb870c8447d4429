// No heap allocation per frame in steady state: this binary replaces the global operator new
// and counts calls while frames are projected with reused ProjectionBuffers.
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <vector>
#include <cstdlib>
#include <new>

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

}  // namespace
}  // namespace cfrp::mapping
