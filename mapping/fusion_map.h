// FusionMap: the best-view fused fibre map of a part surface (DESIGN.md §1, docs/fusion-map.md).
//
// A sparse voxel grid anchored at the part-frame origin (voxel (i, j, k) spans
// [i·s, (i+1)·s) × … with s = voxel_size_m, default 0.5 mm), stored VDB-style: bricks of 8³
// voxels under a hashed top level. Per occupied voxel it keeps ONE measurement, the best view,
// plus the number of measurements that fell into it. Best view is a strict total order on the
// (quantised) records, so the fused map does not depend on insertion order or thread count —
// same map, bit for bit, in the brick encoding below:
//   1. smaller view inclination,
//   2. then smaller |distance − standoff|,
//   3. then newer: larger time_ns, then larger frame_id,
//   4. then the record's remaining bytes compared lexicographically (an arbitrary but fixed key).
// Comparisons run on the quantised values that are stored (PackedVoxel), never on floats.
// `count` is the number of accepted measurements of the voxel (sum, saturating at 2³²−1).
// "No fibre" measurements (Measurement::fibre = false: seen, but the fit found no fibre axis —
// resin, gaps, tows crossing in the footprint) pass the same filters and are stored with
// inclination_q = 65535 (kNoFibreInclinationQ; a fibre measurement's is clamped to 65534), so
// any fibre measurement of the voxel outranks them by rule 1. Such a voxel counts as inspected
// surface (coverage) and carries no direction (FusedVoxel::fibre = false); fibre statistics,
// deviation, exports and the live map skip it.
//
// Filters (counted, never thrown): non-finite input, view inclination > max_inclination_deg,
// distance outside [min_distance_m, max_distance_m], points outside the key range (±2²⁰ bricks).
//
// Coarse levels: level 0 = voxels, level 1 = one cell per brick (8 voxels = 4 mm), level 2 = one
// cell per 8³ bricks (32 mm); summarize() gives the mean point and axial mean fibre direction of
// each cell from its leaves (brick summaries are cached and recomputed only for changed bricks).
//
// Persistence: every brick carries a dirty flag set when any voxel of it changes. The store takes
// the changed bricks as (key, bytes) with encode_dirty_bricks() and loads them back with
// load_brick(). Brick byte encoding, version 1, little-endian, no padding:
//   header (8 bytes): u8 version = 1 | u8 log2 brick dim = 3 | u16 n (voxels, 1…512)
//                     | f32 voxel_size_m
//   n entries of 44 bytes, ascending voxel index:
//     u16 voxel index (x + 8y + 64z within the brick) | u16 inclination_q | u16 distance_q
//     | u32 frame_id | i64 time_ns | u16 point_q[3] | i16 normal_oct[2] | i16 direction_oct[2]
//     | u16 azimuth_q | u16 confidence_q | i32 triangle_id | u32 count
//   Quantisation (PackedVoxel): see its field comments. Brick key (int64): brick coordinates
//   (bx, by, bz) = floor(voxel / 8), each biased by 2²⁰ into 21 bits, key = bx | by << 21 |
//   bz << 42 (always ≥ 0). brick_key()/brick_coords() convert.
//
// Threading: thread-compatible (one owner, e.g. the fusion stage). insert*() with threads > 1
// runs that many workers inside the call: each filters its own slices of the input and owns the
// bricks whose key hash falls in its partition; measurements of other workers' bricks are handed
// over at a barrier per round, so no locks on the hot path. All other calls must not overlap an
// insert.
// Units: metres, radians, nanoseconds.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace cfrp::mapping {

struct FibreMeasurements;
struct RegisteredSet;

struct FusionMapConfig {
  double voxel_size_m = 0.0005;
  double max_inclination_deg = 10;  // view inclination filter (optical axis vs surface normal)
  double min_distance_m = 0.12;     // distance filter window
  double max_distance_m = 0.18;
  double standoff_m = 0.15;         // best-view tie break: |distance − standoff|
  // Every violation, one message each; empty when valid.
  std::vector<std::string> validate() const;
};

// One measurement as the fusion takes it (the bench and tests build these directly; insert_set()
// converts a registered set + its fibre measurements).
struct Measurement {
  std::int64_t time_ns = 0;         // when it was taken (the scan's clock)
  Eigen::Vector3f point;            // on the surface, part frame (m)
  Eigen::Vector3f normal;           // unit surface normal, part frame
  Eigen::Vector3f direction;        // unit fibre axis, part frame (axial: d ≡ −d)
  float azimuth_rad = 0;            // ψ in the tangent basis (tangent_basis()), [0, π)
  float confidence = 0;             // modulation, clamped to [0, 1] when stored
  float inclination_rad = 0;        // view inclination, [0, π/2]
  float distance_m = 0;             // along the ray from the camera
  std::int32_t triangle_id = -1;    // mesh face (−1: unknown)
  std::uint32_t frame_id = 0;       // reference frame of the set (low 32 bits)
  bool fibre = true;                // false: seen, no fibre axis (direction etc. ignored)
};

// The inclination_q of a "no fibre" record (see the top of this header).
inline constexpr std::uint16_t kNoFibreInclinationQ = 65535;

// The stored record (48 bytes in memory plus an 8-byte hot copy of count, inclination_q and
// distance_q that insertions read; 44 bytes in the brick encoding, `voxel` included).
struct PackedVoxel {
  std::int64_t time_ns = 0;
  std::uint32_t frame_id = 0;
  std::int32_t triangle_id = -1;
  std::uint32_t count = 0;
  // Quantisation: round(x) = ⌊x + ½⌋ (half up), clamped to the field's range.
  std::uint16_t inclination_q = 0;   // round(inclination / (π/2) · 65535)
  std::uint16_t distance_q = 0;      // round(distance / 10 µm), saturating (max 0.65535 m)
  std::uint16_t point_q[3] = {};     // q = min(⌊frac · 65536⌋, 65535), frac the position in
                                     // the voxel; point = corner + (q + 0.5) / 65536 · s
  std::int16_t normal_oct[2] = {};   // octahedral unit vector, components · 32767
  std::int16_t direction_oct[2] = {};// octahedral, axial: sign chosen so that z ≥ 0 (then y, x)
  std::uint16_t azimuth_q = 0;       // round(ψ / π · 65536) mod 65536
  std::uint16_t confidence_q = 0;    // round(clamp(c, 0, 1) · 65535)
  std::uint16_t voxel = 0;           // index within the brick: x + 8y + 64z
  std::uint16_t reserved = 0;        // 0
};
static_assert(sizeof(PackedVoxel) == 48);

// A decoded voxel.
struct FusedVoxel {
  bool fibre = true;                 // false: "no fibre" (no direction, azimuth, confidence)
  Eigen::Vector3i key;               // voxel coordinates (i, j, k)
  Eigen::Vector3f point, normal, direction;
  float azimuth_rad = 0, confidence = 0, inclination_rad = 0, distance_m = 0;
  std::int64_t time_ns = 0;
  std::uint32_t frame_id = 0;
  std::int32_t triangle_id = -1;
  std::uint32_t count = 0;
};

struct FusionCounters {
  std::uint64_t offered = 0;               // measurements passed to insert*()
  std::uint64_t accepted = 0;              // passed the filters (sum of voxel counts)
  std::uint64_t rejected_invalid = 0;      // non-finite, or point outside the key range
  std::uint64_t rejected_inclination = 0;
  std::uint64_t rejected_distance = 0;
  std::uint64_t voxels_created = 0;
  std::uint64_t best_replaced = 0;         // an existing voxel got a better view
};

// Per mesh face, over the voxels whose best view hit that face.
struct FaceStatistics {
  std::uint32_t voxels = 0;
  std::uint64_t measurements = 0;            // sum of voxel counts
  double mean_inclination_rad = 0, mean_confidence = 0;
  Eigen::Vector3f mean_direction = Eigen::Vector3f::Zero();  // axial mean (principal axis of
                                                             // Σ d dᵀ), 0 when no voxel
};

// One cell of a coarse level (summarize()).
struct LodCell {
  Eigen::Vector3i key;                 // cell coordinates at its level
  Eigen::Vector3f mean_point;
  Eigen::Vector3f mean_direction;      // axial mean of the voxel directions
  float mean_azimuth_rad = 0;          // axial mean of ψ, [0, π)
  float best_inclination_rad = 0;
  std::uint32_t voxels = 0;
  std::uint64_t measurements = 0;
};

// A changed brick for the store.
struct BrickBlob {
  std::int64_t key = 0;
  std::vector<std::uint8_t> bytes;     // version-1 encoding (above)
};

inline constexpr int kBrickLog2 = 3;                   // 8³ voxels per brick
inline constexpr int kBrickDim = 1 << kBrickLog2;
inline constexpr std::uint8_t kBrickEncodingVersion = 1;
inline constexpr std::size_t kBrickHeaderBytes = 8, kBrickEntryBytes = 44;

std::int64_t brick_key(const Eigen::Vector3i& brick_coords);
Eigen::Vector3i brick_coords(std::int64_t key);

class FusionMap {
 public:
  // Throws std::invalid_argument listing every problem of config.validate().
  explicit FusionMap(const FusionMapConfig& config = {});
  ~FusionMap();
  FusionMap(FusionMap&&) noexcept;
  FusionMap& operator=(FusionMap&&) noexcept;

  // Batch insertion; threads clamped to 1…64 (workers own disjoint brick partitions). Never
  // throws on data.
  void insert(std::span<const Measurement> measurements, int threads = 1);
  // A registered set and the fibre measurements estimated from it (same grid): every pixel with
  // fibres.valid — point, normal, triangle from `set`; direction, azimuth, confidence
  // (modulation), inclination, distance from `fibres`; frame id = set.reference_frame_id.
  // The inclination/distance filters apply again (with this map's config).
  void insert_set(const RegisteredSet& set, const FibreMeasurements& fibres,
                  std::int64_t time_ns, int threads = 1);

  // --- reading ------------------------------------------------------------------------------
  const FusionMapConfig& config() const { return config_; }
  const FusionCounters& counters() const { return counters_; }
  std::size_t num_voxels() const;
  std::size_t num_bricks() const;
  // Heap bytes held by the map (bricks, records, tables, insertion buffers): for bytes per voxel.
  std::size_t memory_bytes() const;

  Eigen::Vector3i voxel_of(const Eigen::Vector3f& p_part) const;
  bool occupied(const Eigen::Vector3i& key) const;
  // The fused voxel at voxel coordinates `key`, if occupied.
  bool find(const Eigen::Vector3i& key, FusedVoxel& out) const;
  // Every voxel, ascending brick key then voxel index (deterministic).
  void for_each_voxel(const std::function<void(const FusedVoxel&)>& fn) const;
  // Raw records of every brick in ascending key order (fast path for exporters).
  void for_each_brick(
      const std::function<void(std::int64_t key, std::span<const PackedVoxel>)>& fn) const;
  FusedVoxel decode(std::int64_t brick_key, const PackedVoxel& v) const;
  // Voxels whose stored point lies within `radius_m` of `center` (ascending key order).
  std::vector<FusedVoxel> query_radius(const Eigen::Vector3f& center, float radius_m) const;
  // One entry per face id in [0, num_faces); voxels with other triangle ids are ignored.
  std::vector<FaceStatistics> face_statistics(std::size_t num_faces) const;
  // level 1: per brick; level 2: per 8³ bricks. Ascending cell key (z, y, x).
  std::vector<LodCell> summarize(int level) const;

  // --- persistence --------------------------------------------------------------------------
  // Bricks changed since the last clear_dirty() (or load), ascending key; clear = true also
  // clears their flags (what a checkpoint does after the store committed — pass false and call
  // clear_dirty() after the commit if the commit may fail).
  std::vector<BrickBlob> encode_dirty_bricks(bool clear);
  void clear_dirty();
  std::size_t num_dirty_bricks() const;
  // Encoding of one brick (empty vector if the brick does not exist); all bricks ascending.
  std::vector<std::uint8_t> encode_brick(std::int64_t key) const;
  std::vector<BrickBlob> encode_all_bricks() const;
  // Replaces brick `key` with the decoded bytes (not dirty afterwards). Throws
  // std::runtime_error naming the problem: unknown version, brick dim, voxel size different
  // from the config's, size ≠ header + n · 44, voxel index out of range or not ascending.
  void load_brick(std::int64_t key, std::span<const std::uint8_t> bytes);
  void clear();  // removes every voxel and resets the counters

 private:
  struct Impl;
  FusionMapConfig config_;
  FusionCounters counters_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::mapping
