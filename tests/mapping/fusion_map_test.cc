#include "mapping/fusion_map.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"

namespace cfrp::mapping {
namespace {

constexpr float kDeg = std::numbers::pi_v<float> / 180;

Measurement make(float x, float y, float incl_deg, float dist, std::int64_t t = 0,
                 std::uint32_t frame = 0) {
  Measurement m;
  m.time_ns = t;
  m.point = Eigen::Vector3f(x, y, 0.01f);
  m.normal = Eigen::Vector3f::UnitZ();
  m.direction = Eigen::Vector3f::UnitX();
  m.azimuth_rad = 0.3f;
  m.confidence = 0.5f;
  m.inclination_rad = incl_deg * kDeg;
  m.distance_m = dist;
  m.triangle_id = 7;
  m.frame_id = frame;
  return m;
}

FusedVoxel only_voxel(const FusionMap& map) {
  std::vector<FusedVoxel> all;
  map.for_each_voxel([&](const FusedVoxel& v) { all.push_back(v); });
  EXPECT_EQ(all.size(), 1u);
  return all.empty() ? FusedVoxel{} : all[0];
}

// Inserts a and b in both orders; returns the kept voxel (checks both orders agree).
FusedVoxel winner(const Measurement& a, const Measurement& b) {
  FusionMap m1, m2;
  const Measurement ab[] = {a, b}, ba[] = {b, a};
  m1.insert(ab);
  m2.insert(ba);
  EXPECT_EQ(m1.encode_all_bricks()[0].bytes, m2.encode_all_bricks()[0].bytes);
  const FusedVoxel v = only_voxel(m1);
  EXPECT_EQ(v.count, 2u);
  return v;
}

TEST(FusionMap, BestViewSmallestInclinationWins) {
  const auto v = winner(make(0.1f, 0.1f, 2.0f, 0.15f, 5), make(0.1001f, 0.1f, 1.0f, 0.13f, 1));
  EXPECT_NEAR(v.inclination_rad, 1.0f * kDeg, 1e-4f);
  EXPECT_NEAR(v.distance_m, 0.13f, 1e-5f);
}

TEST(FusionMap, AnyFibreMeasurementOutranksNoFibre) {
  // "No fibre" (seen, no axis found) at a better view than the fibre measurement: the fibre one
  // is kept, in either order, and the count includes both.
  Measurement none = make(0.1f, 0.1f, 0.5f, 0.15f, 9);
  none.fibre = false;
  const auto v = winner(none, make(0.1f, 0.1f, 9.5f, 0.13f, 1));
  EXPECT_TRUE(v.fibre);
  EXPECT_NEAR(v.inclination_rad, 9.5f * kDeg, 1e-4f);
  EXPECT_GT(v.direction.x(), 0.9999f);
  // Alone it makes a voxel without an axis, azimuth or confidence, whatever it was given.
  FusionMap map;
  map.insert(std::span<const Measurement>(&none, 1));
  const FusedVoxel n = only_voxel(map);
  EXPECT_FALSE(n.fibre);
  EXPECT_EQ(n.direction, Eigen::Vector3f::Zero());
  EXPECT_EQ(n.confidence, 0.f);
  EXPECT_EQ(n.azimuth_rad, 0.f);
  EXPECT_EQ(n.count, 1u);
  // Two of them: the usual order among themselves (here: closer to the stand-off).
  Measurement none2 = make(0.1f, 0.1f, 2.0f, 0.151f, 1);
  none2.fibre = false;
  const auto w = winner(none, none2);
  EXPECT_FALSE(w.fibre);
  EXPECT_NEAR(w.distance_m, 0.15f, 1e-5f);
  // The filters apply with the true inclination: a "no fibre" view beyond the limit is rejected.
  Measurement steep = none;
  steep.inclination_rad = 20 * kDeg;
  FusionMap m3;
  m3.insert(std::span<const Measurement>(&steep, 1));
  EXPECT_EQ(m3.num_voxels(), 0u);
  EXPECT_EQ(m3.counters().rejected_inclination, 1u);
  // Through a brick encoding and back: still "no fibre".
  FusionMap m4;
  for (const auto& b : map.encode_all_bricks()) m4.load_brick(b.key, b.bytes);
  EXPECT_FALSE(only_voxel(m4).fibre);
  // Fibre statistics and summaries skip it.
  EXPECT_EQ(map.face_statistics(8)[7].voxels, 0u);
  EXPECT_TRUE(map.summarize(1).empty());
}

TEST(FusionMap, TieOnInclinationClosestToStandoffWins) {
  // |0.151 − 0.15| = 1 mm beats |0.148 − 0.15| = 2 mm, although the other is newer.
  const auto v = winner(make(0.1f, 0.1f, 3.0f, 0.151f, 1), make(0.1f, 0.1f, 3.0f, 0.148f, 9));
  EXPECT_NEAR(v.distance_m, 0.151f, 1e-5f);
  EXPECT_EQ(v.time_ns, 1);
}

TEST(FusionMap, TieOnInclinationAndDistanceNewerWins) {
  // Equal |distance − standoff| on both sides of the stand-off: the newer time wins.
  auto v = winner(make(0.1f, 0.1f, 3.0f, 0.152f, 4, 1), make(0.1f, 0.1f, 3.0f, 0.148f, 8, 0));
  EXPECT_EQ(v.time_ns, 8);
  EXPECT_NEAR(v.distance_m, 0.148f, 1e-5f);
  // Same time: the larger frame id wins.
  v = winner(make(0.1f, 0.1f, 3.0f, 0.15f, 4, 2), make(0.1f, 0.1f, 3.0f, 0.15f, 4, 3));
  EXPECT_EQ(v.frame_id, 3u);
}

TEST(FusionMap, FullTieBrokenByRecordBytes) {
  // Everything in the key equal, only the fibre direction differs: a fixed choice either way.
  Measurement a = make(0.1f, 0.1f, 3.0f, 0.15f, 4, 2), b = a;
  b.direction = Eigen::Vector3f(0, 1, 0);
  b.azimuth_rad = 1.2f;
  const auto v = winner(a, b);
  const bool is_a = std::abs(v.direction.x()) > 0.99f;
  const bool is_b = std::abs(v.direction.y()) > 0.99f;
  EXPECT_TRUE(is_a != is_b);
}

TEST(FusionMap, InclinationQuantisationSharesOneStep) {
  // Inclinations closer than one quantisation step (90°/65535) tie and fall to the distance.
  const float step = std::numbers::pi_v<float> / 2 / 65535;
  const auto v = winner(make(0.1f, 0.1f, 0, 0.149f, 0), make(0.1f, 0.1f, 0, 0.1502f, 0));
  EXPECT_NEAR(v.distance_m, 0.1502f, 1e-5f);
  Measurement a = make(0.1f, 0.1f, 0, 0.149f), b = make(0.1f, 0.1f, 0, 0.1502f);
  a.inclination_rad = 10 * step;          // quantises to 10
  b.inclination_rad = 10.4f * step;       // also 10 → tie → distance decides
  EXPECT_NEAR(winner(a, b).distance_m, 0.1502f, 1e-5f);
  b.inclination_rad = 9.4f * step;        // 9 → smaller wins outright
  EXPECT_NEAR(winner(a, b).distance_m, 0.1502f, 1e-5f);
  b.inclination_rad = 10.6f * step;       // 11 → a wins
  EXPECT_NEAR(winner(a, b).distance_m, 0.149f, 1e-5f);
}

TEST(FusionMap, FiltersCountRejections) {
  FusionMap map;
  std::vector<Measurement> ms = {
      make(0.1f, 0.1f, 9.99f, 0.15f),   // accepted (≤ 10°)
      make(0.2f, 0.1f, 10.01f, 0.15f),  // inclination
      make(0.3f, 0.1f, 1.0f, 0.1199f),  // distance (below 0.12)
      make(0.4f, 0.1f, 1.0f, 0.1801f),  // distance (above 0.18)
      make(0.5f, 0.1f, 1.0f, 0.12f),    // accepted (window inclusive)
      make(0.6f, 0.1f, 1.0f, 0.18f),    // accepted
      make(NAN, 0.1f, 1.0f, 0.15f),     // invalid point
      make(0.7f, 0.1f, NAN, 0.15f),     // invalid inclination
      make(1e6f, 0.1f, 1.0f, 0.15f),    // outside the key range (±4.2 km at 0.5 mm)
  };
  ms.push_back(make(0.8f, 0.1f, 1.0f, 0.15f));
  ms.back().normal = Eigen::Vector3f(NAN, 0, 1);  // invalid normal
  for (int threads : {1, 2}) {
    map.clear();
    map.insert(ms, threads);
    const auto& c = map.counters();
    EXPECT_EQ(c.offered, ms.size());
    EXPECT_EQ(c.accepted, 3u);
    EXPECT_EQ(c.rejected_inclination, 1u);
    EXPECT_EQ(c.rejected_distance, 2u);
    EXPECT_EQ(c.rejected_invalid, 4u);
    EXPECT_EQ(c.voxels_created, 3u);
    EXPECT_EQ(map.num_voxels(), 3u);
  }
}

TEST(FusionMap, RecordRoundTripsWithinQuantisation) {
  FusionMap map;
  Measurement m = make(0.12345f, -0.0678f, 4.321f, 0.14567f, 123456789012345, 77);
  m.point.z() = 0.0456f;
  m.normal = Eigen::Vector3f(0.1f, -0.2f, -0.97f).normalized();
  m.direction = Eigen::Vector3f(-0.3f, 0.9f, -0.1f).normalized();
  m.azimuth_rad = 2.9f;
  m.confidence = 0.321f;
  m.triangle_id = 4242;
  map.insert(std::span(&m, 1));
  const FusedVoxel v = only_voxel(map);
  EXPECT_EQ(v.key, map.voxel_of(m.point));
  EXPECT_LT((v.point - m.point).norm(), 1e-7f + 2e-5f * 0.0005f);
  EXPECT_LT(v.normal.cross(m.normal).norm(), 0.02f * kDeg);
  EXPECT_LT(v.direction.cross(m.direction).norm(), 0.02f * kDeg);
  EXPECT_GE(v.direction.z(), 0.f);  // axial canonical sign
  EXPECT_NEAR(v.azimuth_rad, 2.9f, 1e-4f);
  EXPECT_NEAR(v.confidence, 0.321f, 1e-4f);
  EXPECT_NEAR(v.inclination_rad, 4.321f * kDeg, 3e-5f);
  EXPECT_NEAR(v.distance_m, 0.14567f, 6e-6f);
  EXPECT_EQ(v.time_ns, 123456789012345);
  EXPECT_EQ(v.frame_id, 77u);
  EXPECT_EQ(v.triangle_id, 4242);
  EXPECT_EQ(v.count, 1u);
}

// Many measurements over a few cm², with deliberately coarse values so that every tie level is
// exercised (equal inclinations, equal |d − standoff|, equal times).
std::vector<Measurement> random_measurements(std::size_t n, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-0.01f, 0.01f), a(0, std::numbers::pi_v<float>);
  std::uniform_int_distribution<int> small(0, 3);
  std::vector<Measurement> ms(n);
  for (auto& m : ms) {
    m.point = Eigen::Vector3f(u(rng), u(rng), 0.1f * u(rng));
    m.normal = Eigen::Vector3f(0.1f * u(rng), 0.1f * u(rng), 1).normalized();
    const float psi = a(rng);
    m.direction = Eigen::Vector3f(std::cos(psi), std::sin(psi), 0.05f * u(rng)).normalized();
    m.azimuth_rad = psi;
    m.confidence = 0.25f * static_cast<float>(small(rng));
    m.inclination_rad = static_cast<float>(small(rng)) * 2 * kDeg + (small(rng) == 0 ? 11 * kDeg : 0);
    m.distance_m = 0.15f + 0.002f * static_cast<float>(small(rng) - 1);  // 0.148 … 0.154
    m.time_ns = small(rng);
    m.frame_id = static_cast<std::uint32_t>(small(rng));
    m.triangle_id = small(rng);
  }
  return ms;
}

std::vector<std::uint8_t> flatten(const FusionMap& map) {
  std::vector<std::uint8_t> out;
  for (const auto& b : map.encode_all_bricks()) {
    for (int s = 0; s < 8; ++s) out.push_back(static_cast<std::uint8_t>(b.key >> (8 * s)));
    out.insert(out.end(), b.bytes.begin(), b.bytes.end());
  }
  return out;
}

TEST(FusionMap, IndependentOfOrderThreadsAndBatching) {
  const auto ms = random_measurements(200000, 3);
  FusionMap ref;
  ref.insert(ms, 1);
  const auto ref_bytes = flatten(ref);
  ASSERT_GT(ref.num_voxels(), 5000u);
  EXPECT_GT(ref.counters().best_replaced, 1000u);
  std::mt19937_64 rng(11);
  for (int trial = 0; trial < 3; ++trial) {
    auto shuffled = ms;
    std::shuffle(shuffled.begin(), shuffled.end(), rng);
    for (int threads : {1, 2, 3}) {
      FusionMap map;
      // Uneven batches too.
      std::size_t pos = 0, step = 1000 + 7919 * static_cast<std::size_t>(trial);
      while (pos < shuffled.size()) {
        const std::size_t n = std::min(step, shuffled.size() - pos);
        map.insert(std::span(shuffled).subspan(pos, n), threads);
        pos += n;
      }
      EXPECT_EQ(flatten(map), ref_bytes) << "trial " << trial << " threads " << threads;
      EXPECT_EQ(map.counters().accepted, ref.counters().accepted);
      EXPECT_EQ(map.counters().rejected_inclination, ref.counters().rejected_inclination);
      EXPECT_EQ(map.num_voxels(), ref.num_voxels());
    }
  }
  // One call over many rounds per worker (the handoff buffers alternate between rounds).
  auto shuffled = ms;
  std::shuffle(shuffled.begin(), shuffled.end(), rng);
  for (int threads : {2, 3, 7}) {
    FusionMap map;
    map.insert(shuffled, threads);
    EXPECT_EQ(flatten(map), ref_bytes) << "one call, threads " << threads;
    EXPECT_EQ(map.counters().accepted, ref.counters().accepted);
    EXPECT_EQ(map.counters().voxels_created, ref.counters().voxels_created);
    EXPECT_EQ(map.counters().rejected_distance, ref.counters().rejected_distance);
  }
}

TEST(FusionMap, BrickEncodingRoundTripAndDirtyFlags) {
  const auto ms = random_measurements(50000, 4);
  FusionMap map;
  map.insert(ms);
  EXPECT_EQ(map.num_dirty_bricks(), map.num_bricks());
  const auto dirty = map.encode_dirty_bricks(true);
  EXPECT_EQ(dirty.size(), map.num_bricks());
  EXPECT_EQ(map.num_dirty_bricks(), 0u);
  EXPECT_TRUE(std::is_sorted(dirty.begin(), dirty.end(),
                             [](const BrickBlob& a, const BrickBlob& b) { return a.key < b.key; }));
  std::size_t voxels = 0;
  for (const auto& b : dirty) {
    ASSERT_GE(b.bytes.size(), kBrickHeaderBytes);
    EXPECT_EQ(b.bytes[0], kBrickEncodingVersion);
    EXPECT_EQ(b.bytes[1], kBrickLog2);
    const std::size_t n = b.bytes[2] | (b.bytes[3] << 8);
    EXPECT_EQ(b.bytes.size(), kBrickHeaderBytes + n * kBrickEntryBytes);
    voxels += n;
  }
  EXPECT_EQ(voxels, map.num_voxels());

  FusionMap copy;
  for (const auto& b : dirty) copy.load_brick(b.key, b.bytes);
  EXPECT_EQ(copy.num_dirty_bricks(), 0u);
  EXPECT_EQ(flatten(copy), flatten(map));
  // Continuing on the reloaded map gives the same as continuing on the original.
  const auto more = random_measurements(20000, 5);
  map.insert(more);
  copy.insert(more, 2);
  EXPECT_EQ(flatten(copy), flatten(map));
  EXPECT_GT(map.num_dirty_bricks(), 0u);
  EXPECT_LT(map.num_dirty_bricks(), map.num_bricks() + 1);
  EXPECT_EQ(copy.num_dirty_bricks(), map.num_dirty_bricks());
  map.clear_dirty();
  EXPECT_EQ(map.num_dirty_bricks(), 0u);
  // One new measurement dirties exactly one brick.
  const Measurement one = make(0.3f, 0.3f, 1, 0.15f);
  map.insert(std::span(&one, 1));
  const auto d1 = map.encode_dirty_bricks(false);
  ASSERT_EQ(d1.size(), 1u);
  EXPECT_EQ(map.num_dirty_bricks(), 1u);
  const Eigen::Vector3i k = map.voxel_of(one.point);
  EXPECT_EQ(d1[0].key, brick_key(Eigen::Vector3i(k.x() >> 3, k.y() >> 3, k.z() >> 3)));
  EXPECT_EQ(map.encode_brick(d1[0].key), d1[0].bytes);
}

TEST(FusionMap, LoadBrickRejectsBadBytes) {
  FusionMap map;
  const Measurement one = make(0.3f, 0.3f, 1, 0.15f);
  map.insert(std::span(&one, 1));
  const auto good = map.encode_all_bricks().at(0);
  FusionMap other;
  auto bad = good.bytes;
  bad[0] = 2;
  EXPECT_THROW(other.load_brick(good.key, bad), std::runtime_error);
  bad = good.bytes;
  bad.pop_back();
  EXPECT_THROW(other.load_brick(good.key, bad), std::runtime_error);
  FusionMapConfig c;
  c.voxel_size_m = 0.001;
  FusionMap coarse(c);
  EXPECT_THROW(coarse.load_brick(good.key, good.bytes), std::runtime_error);
  EXPECT_NO_THROW(other.load_brick(good.key, good.bytes));
  EXPECT_EQ(other.num_voxels(), 1u);
}

TEST(FusionMap, BrickKeyRoundTrip) {
  for (const Eigen::Vector3i& b : {Eigen::Vector3i(0, 0, 0), Eigen::Vector3i(-1, 5, -1048576),
                                  Eigen::Vector3i(1048575, -1048576, 3)}) {
    EXPECT_GE(brick_key(b), 0);
    EXPECT_EQ(brick_coords(brick_key(b)), b);
  }
}

TEST(FusionMap, RadiusQueryMatchesBruteForce) {
  const auto ms = random_measurements(30000, 6);
  FusionMap map;
  map.insert(ms);
  std::vector<FusedVoxel> all;
  map.for_each_voxel([&](const FusedVoxel& v) { all.push_back(v); });
  for (const Eigen::Vector3f& c : {Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(0.004f, -0.003f, 0)}) {
    for (float r : {0.0007f, 0.003f}) {
      const auto got = map.query_radius(c, r);
      std::size_t expect = 0;
      for (const auto& v : all) expect += (v.point - c).norm() <= r ? 1 : 0;
      EXPECT_EQ(got.size(), expect);
      for (const auto& v : got) EXPECT_LE((v.point - c).norm(), r * 1.0001f);
      EXPECT_GT(expect, 0u);
    }
  }
}

TEST(FusionMap, FaceStatisticsAndLevelsOfDetail) {
  const auto ms = random_measurements(30000, 7);
  FusionMap map;
  map.insert(ms);
  const auto faces = map.face_statistics(3);  // ids 0..3 in the data: id 3 ignored
  std::uint32_t by_face[4] = {};
  std::uint64_t meas[4] = {};
  map.for_each_voxel([&](const FusedVoxel& v) {
    ++by_face[v.triangle_id];
    meas[v.triangle_id] += v.count;
  });
  for (int f = 0; f < 3; ++f) {
    EXPECT_EQ(faces[static_cast<std::size_t>(f)].voxels, by_face[f]);
    EXPECT_EQ(faces[static_cast<std::size_t>(f)].measurements, meas[f]);
    EXPECT_GT(faces[static_cast<std::size_t>(f)].voxels, 0u);
  }
  for (int level : {1, 2}) {
    const auto cells = map.summarize(level);
    std::size_t voxels = 0;
    std::uint64_t m = 0;
    for (const auto& c : cells) {
      voxels += c.voxels;
      m += c.measurements;
    }
    EXPECT_EQ(voxels, map.num_voxels());
    EXPECT_EQ(m, map.counters().accepted);
    if (level == 1) {
      EXPECT_EQ(cells.size(), map.num_bricks());
    } else {
      EXPECT_LT(cells.size(), map.num_bricks());
    }
  }
  // A level-1 cell over an area with one fibre direction reports it.
  FusionMap uni;
  std::vector<Measurement> line;
  for (int i = 0; i < 64; ++i) line.push_back(make(0.0001f + 0.0005f * (i % 8), 0.0001f + 0.0005f * (i / 8), 1, 0.15f));
  uni.insert(line);
  const auto cells = uni.summarize(1);
  ASSERT_EQ(cells.size(), 1u);
  EXPECT_EQ(cells[0].voxels, 64u);
  EXPECT_GT(std::abs(cells[0].mean_direction.x()), 0.9999f);
  EXPECT_NEAR(cells[0].mean_azimuth_rad, 0.3f, 1e-3f);
}

TEST(FusionMap, InsertSetTakesValidPixels) {
  RegisteredSet set;
  FibreMeasurements fm;
  set.width = fm.width = 3;
  set.height = fm.height = 1;
  set.reference_frame_id = 42;
  set.point = {Eigen::Vector3f(0.01f, 0, 0), Eigen::Vector3f(0.02f, 0, 0), Eigen::Vector3f(0.03f, 0, 0)};
  set.normal.assign(3, Eigen::Vector3f::UnitZ());
  set.triangle_id = {5, 6, 7};
  fm.valid = {1, 0, 1};
  fm.no_fibre = {0, 1, 0};  // pixel 1: seen, the fit found no fibre
  fm.direction.assign(3, Eigen::Vector3f::UnitY());
  fm.angle_rad = {1.0f, 1.1f, 1.2f};
  fm.modulation = {0.4f, 0.5f, 0.6f};
  fm.inclination_rad = {0.01f, 0.02f, 0.03f};
  fm.distance_m = {0.15f, 0.15f, 0.151f};
  FusionMap map;
  map.insert_set(set, fm, 1000);
  std::vector<FusedVoxel> all;
  map.for_each_voxel([&](const FusedVoxel& v) { all.push_back(v); });
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].triangle_id, 5);
  EXPECT_TRUE(all[0].fibre);
  EXPECT_EQ(all[1].triangle_id, 6);
  EXPECT_FALSE(all[1].fibre);
  EXPECT_NEAR(all[1].distance_m, 0.15f, 1e-5f);
  EXPECT_EQ(all[2].triangle_id, 7);
  EXPECT_EQ(all[2].frame_id, 42u);
  EXPECT_EQ(all[2].time_ns, 1000);
  EXPECT_NEAR(all[2].confidence, 0.6f, 1e-4f);
  EXPECT_NEAR(all[2].azimuth_rad, 1.2f, 1e-4f);
  EXPECT_GT(all[2].direction.y(), 0.9999f);
  // Without the no_fibre array (an estimator that does not set it): valid pixels only.
  FibreMeasurements plain = fm;
  plain.no_fibre.clear();
  FusionMap map2;
  map2.insert_set(set, plain, 1000);
  EXPECT_EQ(map2.num_voxels(), 2u);
  // Inconsistent sizes: dropped and counted, no throw.
  fm.distance_m.pop_back();
  fm.accepted = 2;
  map.insert_set(set, fm, 2000);
  EXPECT_EQ(map.counters().rejected_invalid, 2u);
  EXPECT_EQ(map.num_voxels(), 3u);
}

TEST(FusionMap, ConfigValidation) {
  FusionMapConfig c;
  EXPECT_TRUE(c.validate().empty());
  c.voxel_size_m = 0;
  c.max_inclination_deg = 100;
  c.min_distance_m = 0.2;
  EXPECT_EQ(c.validate().size(), 3u);
  EXPECT_THROW(FusionMap{c}, std::invalid_argument);
}

}  // namespace
}  // namespace cfrp::mapping
