// The store with the real FusionMap: a scan inserts batches and checkpoints the dirty bricks
// after each (as the daemon does), the writer dies without closing, and the map loaded back from
// the store is the live map bit for bit (brick encoding), ready for the exports.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <random>
#include <vector>

#include "mapping/exporters.h"
#include "mapping/fusion_map.h"
#include "sim/parts.h"
#include "store/scan_store.h"

namespace cfrp::store {
namespace {

namespace fs = std::filesystem;

// Top-down measurements on random surface points of `mesh` (uniform in area), `per_voxel` per
// 0.5 mm voxel area, in `batches` batches by x (a sweep).
std::vector<std::vector<mapping::Measurement>> sweep(const geometry::TriangleMesh& mesh,
                                                     double per_voxel, int batches) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(0, 1);
  const double s = 0.0005;
  std::vector<std::vector<mapping::Measurement>> out(batches);
  const double x0 = mesh.bounds().min.x(), w = mesh.bounds().size().x();
  std::int64_t t = 0;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const double expect = mesh.face_areas()[f] / (s * s) * per_voxel;
    const auto n = static_cast<std::size_t>(expect) + (u(rng) < expect - std::floor(expect) ? 1 : 0);
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d a = mesh.vertex(fi, 0).cast<double>();
    const Eigen::Vector3d e1 = mesh.vertex(fi, 1).cast<double>() - a;
    const Eigen::Vector3d e2 = mesh.vertex(fi, 2).cast<double>() - a;
    const Eigen::Vector3f nf = mesh.face_normals()[f];
    for (std::size_t i = 0; i < n; ++i) {
      double x = u(rng), y = u(rng);
      if (x + y > 1) {
        x = 1 - x;
        y = 1 - y;
      }
      mapping::Measurement m;
      m.point = (a + x * e1 + y * e2).cast<float>();
      m.normal = nf;
      const float psi = static_cast<float>(0.8 * m.point.x() / 0.2 + 0.3);
      m.direction = Eigen::Vector3f(std::cos(psi), std::sin(psi), 0);
      m.azimuth_rad = std::fmod(psi + 10 * static_cast<float>(M_PI), static_cast<float>(M_PI));
      m.inclination_rad = std::acos(std::clamp(nf.z(), -1.f, 1.f)) + 0.01f * static_cast<float>(u(rng));
      m.distance_m = 0.15f + 0.002f * static_cast<float>(u(rng));
      m.confidence = static_cast<float>(u(rng));
      m.triangle_id = fi;
      m.time_ns = ++t;
      m.frame_id = static_cast<std::uint32_t>(t / 1000);
      const int b = std::clamp(static_cast<int>((m.point.x() - x0) / w * batches), 0, batches - 1);
      out[b].push_back(m);
    }
  }
  return out;
}

TEST(StoreMapTest, CheckpointedScanReloadsBitForBitAfterTheWriterDies) {
  const fs::path dir = fs::temp_directory_path() / ("cfrp_store_map_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const fs::path db = dir / "scans.db";
  const auto mesh = sim::make_three_hills();
  const auto batches = sweep(mesh, 2, 12);
  mapping::FusionMap live;
  std::int64_t id = 0;
  std::size_t written = 0;
  {
    ScanStore store(db);
    id = store.create_scan({"three_hills", "", "oracle", "voxel_size_mm = 0.5"});
    store.set_state(id, ScanState::kScanning);
    for (const auto& batch : batches) {
      live.insert(batch, 2);
      const auto dirty = live.encode_dirty_bricks(/*clear=*/false);
      std::vector<BrickView> views;
      for (const auto& b : dirty) views.push_back({b.key, b.bytes});
      store.checkpoint(id, views);
      live.clear_dirty();  // only after the commit
      written += dirty.size();
    }
  }  // the writer goes away with the scan still "scanning"
  ASSERT_GT(live.num_voxels(), 100000u);
  EXPECT_GT(written, live.num_bricks());  // bricks on the sweep front were written twice
  ScanStore store(db);
  ASSERT_EQ(store.open_report().interrupted_scans, std::vector<std::int64_t>{id});
  const ScanRecord r = store.resume_scan(id);
  EXPECT_EQ(r.checkpoint_seq, static_cast<std::int64_t>(batches.size()));
  EXPECT_EQ(r.num_bricks, static_cast<std::int64_t>(live.num_bricks()));
  mapping::FusionMap loaded;
  store.for_each_brick(id, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
    loaded.load_brick(key, bytes);
  });
  EXPECT_EQ(loaded.num_voxels(), live.num_voxels());
  EXPECT_EQ(loaded.num_dirty_bricks(), 0u);
  const auto a = live.encode_all_bricks(), b = loaded.encode_all_bricks();
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].key, b[i].key);
    ASSERT_EQ(a[i].bytes, b[i].bytes) << "brick " << a[i].key;
  }
  store.close_scan(id, ScanState::kDone, "{}");
  // Exports from the reloaded map.
  const auto points = mapping::points_from_map(loaded);
  ASSERT_EQ(points.size(), loaded.num_voxels());
  mapping::write_fused_ply(dir / "map.ply", points);
  EXPECT_GT(fs::file_size(dir / "map.ply"), points.size() * mapping::kPlyRecordBytes);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace cfrp::store
