#include "mapping/fusion_map.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <barrier>
#include <bit>
#include <cmath>
#include <cstring>
#include <numbers>
#include <stdexcept>
#include <thread>
#ifdef CFRP_FUSION_PROFILE
#include <time.h>

#include <cstdio>
#endif

#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#include "mapping/fibre_mapping.h"
#include "mapping/registration.h"

namespace cfrp::mapping {

static_assert(std::endian::native == std::endian::little, "brick encoding assumes little endian");

namespace {

constexpr int kShardBits = 6;
constexpr int kNumShards = 1 << kShardBits;  // fixed: layout does not depend on thread count
constexpr int kMaxInsertThreads = kNumShards;
constexpr int kBrickVoxels = kBrickDim * kBrickDim * kBrickDim;
constexpr std::int64_t kCoordBias = std::int64_t{1} << 20;  // brick coordinate bias
constexpr double kMaxVoxelCoord = static_cast<double>(kCoordBias * kBrickDim);
constexpr double kInclScale = 65535.0 / (std::numbers::pi / 2);
constexpr double kDistScale = 1e5;  // 10 µm units
constexpr float kPi = std::numbers::pi_v<float>;

inline std::uint64_t mix(std::int64_t key) {
  std::uint64_t h = static_cast<std::uint64_t>(key) * 0x9E3779B97F4A7C15ull;
  return h ^ (h >> 31);
}
inline int shard_of(std::uint64_t h) { return static_cast<int>(h >> (64 - kShardBits)); }

// ⌊x⌋ without a libm call (x finite, |x| < 2³¹).
inline int floor_int(double x) {
  const int i = static_cast<int>(x);
  return i - (x < i ? 1 : 0);
}
// Quantisation rounds half up: q = ⌊x · scale + ½⌋, clamped to [0, 65535].
inline std::uint16_t quantize_u16(double x) {
  if (!(x > 0)) return 0;
  if (x >= 65535.0) return 65535;
  return static_cast<std::uint16_t>(static_cast<int>(x + 0.5));
}
inline std::uint16_t quantize_inclination(float incl) {
  return quantize_u16(static_cast<double>(incl) * kInclScale);
}
// The stored inclination key: "no fibre" records rank after every fibre record.
inline std::uint16_t inclination_key(const Measurement& m) {
  return m.fibre ? std::min<std::uint16_t>(quantize_inclination(m.inclination_rad),
                                           kNoFibreInclinationQ - 1)
                 : kNoFibreInclinationQ;
}
inline std::uint16_t quantize_distance(float d) {
  return quantize_u16(static_cast<double>(d) * kDistScale);
}

Eigen::Vector3f oct_decode(const std::int16_t in[2]) {
  float x = in[0] / 32767.f, y = in[1] / 32767.f;
  const float z = 1 - std::abs(x) - std::abs(y);
  if (z < 0) {
    const float ox = (1 - std::abs(y)) * (x >= 0 ? 1.f : -1.f);
    const float oy = (1 - std::abs(x)) * (y >= 0 ? 1.f : -1.f);
    x = ox;
    y = oy;
  }
  Eigen::Vector3f v(x, y, z);
  const float n = v.norm();
  return n > 0 ? Eigen::Vector3f(v / n) : Eigen::Vector3f::UnitZ();
}

// Axial canonical sign: z > 0, or z == 0 and y > 0, or z == y == 0 and x ≥ 0.
Eigen::Vector3f axial_canonical(const Eigen::Vector3f& d) {
  const bool flip = d.z() < 0 || (d.z() == 0 && (d.y() < 0 || (d.y() == 0 && d.x() < 0)));
  return flip ? Eigen::Vector3f(-d) : d;
}

// Quantised comparison key beyond inclination/distance/time: the record's remaining bytes.
inline auto tail_tuple(const PackedVoxel& v) {
  return std::tie(v.distance_q, v.triangle_id, v.point_q[0], v.point_q[1], v.point_q[2],
                  v.normal_oct[0], v.normal_oct[1], v.direction_oct[0], v.direction_oct[1],
                  v.azimuth_q, v.confidence_q);
}

// True when a is the better view (strict total order on record contents, count excluded).
inline bool better(const PackedVoxel& a, const PackedVoxel& b, int standoff_q) {
  if (a.inclination_q != b.inclination_q) return a.inclination_q < b.inclination_q;
  const int da = std::abs(int{a.distance_q} - standoff_q);
  const int db = std::abs(int{b.distance_q} - standoff_q);
  if (da != db) return da < db;
  if (a.time_ns != b.time_ns) return a.time_ns > b.time_ns;
  if (a.frame_id != b.frame_id) return a.frame_id > b.frame_id;
  return tail_tuple(a) < tail_tuple(b);
}

struct BrickSummary {
  Eigen::Vector3d sum_p = Eigen::Vector3d::Zero();
  Eigen::Matrix3d sum_dd = Eigen::Matrix3d::Zero();
  double c2 = 0, s2 = 0;
  float best_incl = 0;
  std::uint32_t voxels = 0;
  std::uint64_t measurements = 0;
  void add(const BrickSummary& o) {
    if (o.voxels == 0) return;
    best_incl = voxels == 0 ? o.best_incl : std::min(best_incl, o.best_incl);
    sum_p += o.sum_p;
    sum_dd += o.sum_dd;
    c2 += o.c2;
    s2 += o.s2;
    voxels += o.voxels;
    measurements += o.measurements;
  }
};

Eigen::Vector3f principal_axis(const Eigen::Matrix3d& m) {
  if (m.trace() <= 0) return Eigen::Vector3f::Zero();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(m);
  return axial_canonical(es.eigenvectors().col(2).cast<float>().normalized());
}

template <typename T>
void put(std::uint8_t*& p, T v) {
  std::memcpy(p, &v, sizeof(T));
  p += sizeof(T);
}
template <typename T>
T get(const std::uint8_t*& p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  p += sizeof(T);
  return v;
}

}  // namespace

std::int64_t brick_key(const Eigen::Vector3i& b) {
  const auto u = [](int c) { return static_cast<std::int64_t>(c) + kCoordBias; };
  return u(b.x()) | (u(b.y()) << 21) | (u(b.z()) << 42);
}

Eigen::Vector3i brick_coords(std::int64_t key) {
  constexpr std::int64_t m = (std::int64_t{1} << 21) - 1;
  return Eigen::Vector3i(static_cast<int>((key & m) - kCoordBias),
                         static_cast<int>(((key >> 21) & m) - kCoordBias),
                         static_cast<int>(((key >> 42) & m) - kCoordBias));
}

std::vector<std::string> FusionMapConfig::validate() const {
  std::vector<std::string> p;
  if (!(voxel_size_m > 0 && voxel_size_m <= 0.1))
    p.push_back("fusion.voxel_size_m must be in (0, 0.1] m, got " + std::to_string(voxel_size_m));
  if (!(max_inclination_deg >= 0 && max_inclination_deg <= 90))
    p.push_back("fusion.max_inclination_deg must be in [0, 90], got " +
                std::to_string(max_inclination_deg));
  if (!(min_distance_m >= 0 && min_distance_m < max_distance_m && max_distance_m <= 0.65))
    p.push_back("fusion distance window must satisfy 0 ≤ min_distance_m < max_distance_m ≤ 0.65 m");
  if (!(standoff_m >= 0 && standoff_m <= 0.65))
    p.push_back("fusion.standoff_m must be in [0, 0.65] m, got " + std::to_string(standoff_m));
  return p;
}

// The fields every insertion reads (8 bytes, parallel to the records): the count lives only
// here, inclination_q and distance_q are copies of the record's. Most insertions touch only this.
struct Hot {
  std::uint32_t count;
  std::uint16_t inclination_q, distance_q;
};

struct Brick {
  std::int64_t key = 0;
  bool dirty = false;
  mutable bool summary_stale = true;
  mutable BrickSummary summary;
  std::uint16_t slot[kBrickVoxels] = {};  // 0: empty, else index + 1 into records
  std::vector<PackedVoxel> records;       // count field not maintained: see full()
  std::vector<Hot> hot;

  PackedVoxel full(std::size_t i) const {
    PackedVoxel r = records[i];
    r.count = hot[i].count;
    return r;
  }
};

// Open addressing (linear probing) over (key, brick) pairs in one array, so a probe touches one
// cache line; key −1 = empty. Load factor ≤ 1/2.
struct Shard {
  struct Entry {
    std::int64_t key;
    Brick* brick;
  };
  std::vector<Entry> table;
  std::vector<std::unique_ptr<Brick>> bricks;
  std::size_t mask = 0;

  Brick* find(std::int64_t key, std::uint64_t h) const {
    if (table.empty()) return nullptr;
    for (std::size_t i = h & mask;; i = (i + 1) & mask) {
      if (table[i].key == key) return table[i].brick;
      if (table[i].key < 0) return nullptr;
    }
  }
  void grow() {
    const std::size_t n = table.empty() ? 64 : table.size() * 2;
    table.assign(n, Entry{-1, nullptr});
    mask = n - 1;
    for (auto& b : bricks) place(b.get(), mix(b->key));
  }
  void place(Brick* b, std::uint64_t h) {
    std::size_t i = h & mask;
    while (table[i].key >= 0) i = (i + 1) & mask;
    table[i] = {b->key, b};
  }
  Brick* get_or_create(std::int64_t key, std::uint64_t h) {
    if (Brick* b = find(key, h)) return b;
    if ((bricks.size() + 1) * 2 > table.size()) grow();
    bricks.push_back(std::make_unique<Brick>());
    Brick* b = bricks.back().get();
    b->key = key;
    place(b, h);
    return b;
  }
};

// A filtered measurement on its way to the worker that owns its brick (insert(), threads > 1).
struct Handoff {
  const Measurement* m;
  std::int64_t key;
  std::uint16_t vi, incl_q, dist_q;
};

// Per worker, on its own cache lines: the handoff buffers it fills for the other workers, two
// generations (rounds alternate, so one barrier per round suffices).
struct alignas(64) WorkerBuffers {
  std::vector<Handoff> to[2][kMaxInsertThreads];
  std::size_t used[2][kMaxInsertThreads] = {};
};

struct FusionMap::Impl {
  Shard shards[kNumShards];
  std::vector<Measurement> scratch;
  std::vector<WorkerBuffers> workers;  // insert() with threads > 1

  Brick* find(std::int64_t key) const {
    const std::uint64_t h = mix(key);
    return shards[shard_of(h)].find(key, h);
  }
  std::vector<const Brick*> sorted_bricks() const {
    std::vector<const Brick*> out;
    for (const auto& s : shards)
      for (const auto& b : s.bricks) out.push_back(b.get());
    std::sort(out.begin(), out.end(),
              [](const Brick* a, const Brick* b) { return a->key < b->key; });
    return out;
  }
};

FusionMap::FusionMap(const FusionMapConfig& config) : config_(config) {
  const auto problems = config.validate();
  if (!problems.empty()) {
    std::string msg = "invalid fusion map config:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw std::invalid_argument(msg);
  }
  impl_ = std::make_unique<Impl>();
}
FusionMap::~FusionMap() = default;
FusionMap::FusionMap(FusionMap&&) noexcept = default;
FusionMap& FusionMap::operator=(FusionMap&&) noexcept = default;

namespace {

struct InsertContext {
  double inv_s;
  float max_incl, min_dist, max_dist;
  int standoff_q;
};

// std::nearbyint to int (current rounding mode, round-to-nearest-even by default) without the
// libm call; x finite and |x| < 2³¹.
inline int round_to_int(float x) {
#if defined(__SSE__)
  return _mm_cvtss_si32(_mm_set_ss(x));
#else
  return static_cast<int>(std::nearbyint(x));
#endif
}

// Octahedral encoding of a unit vector (Meyer et al. 2010), components · 32767.
inline void oct_encode(const Eigen::Vector3f& v, std::int16_t out[2]) {
  const float l1 = std::abs(v.x()) + std::abs(v.y()) + std::abs(v.z());
  float x = 0, y = 0;
  if (l1 > 0) {
    x = v.x() / l1;
    y = v.y() / l1;
    if (v.z() < 0) {
      const float ox = (1 - std::abs(y)) * (x >= 0 ? 1.f : -1.f);
      const float oy = (1 - std::abs(x)) * (y >= 0 ? 1.f : -1.f);
      x = ox;
      y = oy;
    }
  }
  out[0] = static_cast<std::int16_t>(std::clamp(round_to_int(x * 32767.f), -32767, 32767));
  out[1] = static_cast<std::int16_t>(std::clamp(round_to_int(y * 32767.f), -32767, 32767));
}

// Full record from a measurement (voxel coordinates already known).
inline void encode(const Measurement& m, const double f[3], std::uint16_t incl_q,
                   std::uint16_t dist_q, PackedVoxel& r) {
  r.time_ns = m.time_ns;
  r.frame_id = m.frame_id;
  r.triangle_id = m.triangle_id;
  r.inclination_q = incl_q;
  r.distance_q = dist_q;
  for (int a = 0; a < 3; ++a)
    r.point_q[a] = static_cast<std::uint16_t>(std::clamp(f[a] * 65536.0, 0.0, 65535.0));
  oct_encode(m.normal, r.normal_oct);
  oct_encode(axial_canonical(m.direction), r.direction_oct);
  // fmod(ψ, π) is ψ itself on [0, π) and on (−π, 0) (sign of the dividend): skip the call there.
  float psi = m.azimuth_rad;
  if (!(psi >= 0 && psi < kPi)) {
    if (!(psi > -kPi && psi < 0)) psi = std::fmod(psi, kPi);
    if (psi < 0) psi += kPi;
  }
  r.azimuth_q = static_cast<std::uint16_t>(
      static_cast<std::uint32_t>(round_to_int(psi / kPi * 65536.f)) & 0xFFFFu);
  r.confidence_q =
      static_cast<std::uint16_t>(round_to_int(std::clamp(m.confidence, 0.f, 1.f) * 65535.f));
  r.reserved = 0;
  if (incl_q == kNoFibreInclinationQ) {  // no fibre: no axis, azimuth or confidence stored
    r.direction_oct[0] = r.direction_oct[1] = 0;
    r.azimuth_q = 0;
    r.confidence_q = 0;
  }
}

// Position of the point in its voxel (the same double arithmetic as the key).
inline void voxel_fraction(const Measurement& m, double inv_s, double f[3]) {
  for (int a = 0; a < 3; ++a) {
    const double x = m.point[a] * inv_s;
    f[a] = x - floor_int(x);
  }
}

struct alignas(64) LocalCounters {
  std::uint64_t accepted = 0, rejected_invalid = 0, rejected_inclination = 0, rejected_distance = 0,
                voxels_created = 0, best_replaced = 0;
  void add_to(FusionCounters& c) const {
    c.accepted += accepted;
    c.rejected_invalid += rejected_invalid;
    c.rejected_inclination += rejected_inclination;
    c.rejected_distance += rejected_distance;
    c.voxels_created += voxels_created;
    c.best_replaced += best_replaced;
  }
};

// An accepted measurement whose brick this worker owns, waiting in a block for its update.
struct Pending {
  const Measurement* m;
  Brick* b;
  std::uint16_t vi, incl_q, dist_q;
};

// The voxel update of one block: (1) read the slots (prefetched when the block was filled) and
// prefetch the hot entries, (2) update. The two dependent cache misses of a voxel visit overlap
// across the block.
void update_block(const Pending* p, int n, const InsertContext& c, LocalCounters& cnt) {
  for (int k = 0; k < n; ++k) {
    const std::uint16_t sl = p[k].b->slot[p[k].vi];
    if (sl != 0) __builtin_prefetch(&p[k].b->hot[sl - 1u], 1);
  }
  cnt.accepted += static_cast<std::uint64_t>(n);
  for (int k = 0; k < n; ++k) {
    const Measurement& m = *p[k].m;
    Brick* b = p[k].b;
    const std::uint16_t incl_q = p[k].incl_q, dist_q = p[k].dist_q;
    b->dirty = true;
    b->summary_stale = true;
    std::uint16_t& slot = b->slot[p[k].vi];
    double f[3];
    if (slot == 0) {
      voxel_fraction(m, c.inv_s, f);
      PackedVoxel& r = b->records.emplace_back();
      encode(m, f, incl_q, dist_q, r);
      r.count = 0;
      r.voxel = p[k].vi;
      b->hot.push_back({1, incl_q, dist_q});
      slot = static_cast<std::uint16_t>(b->records.size());
      ++cnt.voxels_created;
      continue;
    }
    Hot& h = b->hot[slot - 1u];
    if (h.count != 0xFFFFFFFFu) ++h.count;
    // The leading keys decide almost always; the full record only on a complete tie of
    // inclination, stand-off distance, time and frame (then better() on the tail).
    if (incl_q > h.inclination_q) continue;
    PackedVoxel& r = b->records[slot - 1u];
    if (incl_q == h.inclination_q) {
      const int dn = std::abs(int{dist_q} - c.standoff_q);
      const int dr = std::abs(int{h.distance_q} - c.standoff_q);
      if (dn > dr) continue;
      if (dn == dr) {
        if (m.time_ns < r.time_ns || (m.time_ns == r.time_ns && m.frame_id < r.frame_id)) continue;
        if (m.time_ns == r.time_ns && m.frame_id == r.frame_id) {
          voxel_fraction(m, c.inv_s, f);
          PackedVoxel cand;
          encode(m, f, incl_q, dist_q, cand);
          if (!better(cand, r, c.standoff_q)) continue;
          cand.count = 0;
          cand.voxel = r.voxel;
          r = cand;
          ++cnt.best_replaced;
          continue;
        }
      }
    }
    // Strictly better on the leading keys: the record is overwritten without being read.
    voxel_fraction(m, c.inv_s, f);
    encode(m, f, incl_q, dist_q, r);
    r.count = 0;
    r.voxel = p[k].vi;
    h.inclination_q = incl_q;
    h.distance_q = dist_q;
    ++cnt.best_replaced;
  }
}

constexpr int kBlock = 32;
constexpr int kPrefetchAhead = 16;  // measurements (≈ 1.2 KB) ahead in the input

// Pending blocks of one worker: the brick of the previous measurement is cached (consecutive
// pixels mostly share a brick).
struct BlockRunner {
  BlockRunner(Shard* s, const InsertContext& ctx, LocalCounters& k) : shards(s), c(ctx), cnt(k) {}
  Shard* shards;
  const InsertContext& c;
  LocalCounters& cnt;
  Pending pend[kBlock];
  int np = 0;
  std::int64_t last_key = -1;
  Brick* last = nullptr;

  void add(const Measurement* m, std::int64_t key, std::uint64_t h, std::uint16_t vi,
           std::uint16_t incl_q, std::uint16_t dist_q) {
    if (key != last_key) {
      last_key = key;
      last = shards[shard_of(h)].get_or_create(key, h);
    }
    __builtin_prefetch(&last->slot[vi], 0);
    pend[np++] = {m, last, vi, incl_q, dist_q};
    if (np == kBlock) flush();
  }
  void flush() {
    update_block(pend, np, c, cnt);
    np = 0;
  }
};

// Filter + key of one measurement. Returns false (and counts the reason) when it is rejected.
// The reason order is: invalid (non-finite or out of the key range), inclination, distance.
[[gnu::always_inline]] inline bool classify(const Measurement& m, const InsertContext& c,
                                            LocalCounters& cnt, std::int64_t& key,
                                            std::uint16_t& vi) {
  const float incl = m.inclination_rad, dist = m.distance_m;
  const double x = m.point.x() * c.inv_s, y = m.point.y() * c.inv_s, z = m.point.z() * c.inv_s;
  // NaN fails every comparison and lands in the "invalid" branch.
  const bool in_range =
      std::abs(x) < kMaxVoxelCoord && std::abs(y) < kMaxVoxelCoord && std::abs(z) < kMaxVoxelCoord;
  if (incl <= c.max_incl && dist >= c.min_dist && dist <= c.max_dist && in_range) {
    // fast path: every filter passed (a NaN inclination or distance cannot get here)
  } else {
    if (!(in_range && std::isfinite(incl) && std::isfinite(dist))) {
      ++cnt.rejected_invalid;
    } else if (incl > c.max_incl) {
      ++cnt.rejected_inclination;
    } else {
      ++cnt.rejected_distance;
    }
    return false;
  }
  if (!(std::isfinite(m.normal.x()) && std::isfinite(m.normal.y()) && std::isfinite(m.normal.z()) &&
        std::isfinite(m.direction.x()) && std::isfinite(m.direction.y()) &&
        std::isfinite(m.direction.z()))) {
    ++cnt.rejected_invalid;
    return false;
  }
  const int vx = floor_int(x), vy = floor_int(y), vz = floor_int(z);
  key = (static_cast<std::int64_t>(vx >> kBrickLog2) + kCoordBias) |
        ((static_cast<std::int64_t>(vy >> kBrickLog2) + kCoordBias) << 21) |
        ((static_cast<std::int64_t>(vz >> kBrickLog2) + kCoordBias) << 42);
  vi = static_cast<std::uint16_t>((vx & (kBrickDim - 1)) | ((vy & (kBrickDim - 1)) << kBrickLog2) |
                                  ((vz & (kBrickDim - 1)) << (2 * kBrickLog2)));
  return true;
}

// One thread: everything in its own blocks.
void insert_single(Shard* shards, std::span<const Measurement> ms, const InsertContext& c,
                   LocalCounters& cnt) {
  BlockRunner run(shards, c, cnt);
  std::uint64_t h = 0;
  std::int64_t prev = -1;
  for (std::size_t i = 0; i < ms.size(); ++i) {
    const Measurement& m = ms[i];
    __builtin_prefetch(&m + kPrefetchAhead, 0);
    std::int64_t key;
    std::uint16_t vi;
    if (!classify(m, c, cnt, key, vi)) continue;
    if (key != prev) {
      prev = key;
      h = mix(key);
    }
    run.add(&m, key, h, vi, inclination_key(m), quantize_distance(m.distance_m));
  }
  run.flush();
}

// Worker `t` of `threads`. The input goes in rounds of `per_round` measurements, each cut into
// chunks of `chunk` consecutive measurements dealt round-robin: worker t takes chunks t,
// t + threads, … of the round. It filters them and updates the measurements whose brick it
// owns (shard % threads == t); the others go into a handoff buffer for their owner. After the
// round's barrier, every worker updates what the others handed to it in that round (while they
// already filter the next one; buffers alternate between rounds). Each brick has exactly one
// writer, no locks or atomics on the hot path, and every worker reads only its share of the
// input.
// Why interleaved chunks and not one contiguous slice per worker: the cost of an update depends
// on the order the measurements of a voxel arrive in (a scan approaching a surface delivers
// better and better views: in time order 1.31 M of the bench window's 3.41 M accepted
// measurements rewrite the record, fewer in any other order). With contiguous slices, worker 0
// (the first slice) received the later half's measurements after the barrier and rewrote records
// for them, worker 1 received the earlier half's and mostly counted: worker 0 spent ~40 % more
// CPU per round and the other waited at every barrier (2 threads: 1.39× by wall, 1.61× by CPU
// time). With chunks of ~4 k dealt
// round-robin, what each worker receives is as much earlier as later than what it kept.
constexpr std::size_t kHandoffPrefetchAhead = 32;  // handed-over entries
constexpr std::size_t kRound = 65536;  // measurements per worker and round
constexpr std::size_t kChunk = 4096;   // ≈ 1/6 of a 400 × 200 frame's pixels

struct RoundPlan {
  std::size_t per_round = 0;  // measurements per round (all workers)
  std::size_t chunk = 0;      // measurements per chunk
  std::size_t capacity = 0;   // most measurements one worker takes in a round
};

RoundPlan plan_rounds(std::size_t n, int threads) {
  const auto T = static_cast<std::size_t>(threads);
  RoundPlan p;
  p.per_round = std::min(n, kRound * T);
  p.chunk = std::max<std::size_t>(1, std::min(kChunk, (p.per_round + T - 1) / T));
  const std::size_t chunks = (p.per_round + p.chunk - 1) / p.chunk;
  p.capacity = (chunks + T - 1) / T * p.chunk;
  return p;
}

#ifdef CFRP_FUSION_PROFILE
// Build with -DCFRP_FUSION_PROFILE to print, per worker and insert() call, the thread CPU time
// spent filtering + own updates, waiting at the barrier and updating the handed-over
// measurements (docs/fusion-map.md "Threads").
inline double thread_cpu_s() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}
#endif

void insert_worker(Shard* shards, std::span<const Measurement> ms, const InsertContext& c, int t,
                   int threads, const RoundPlan& plan, std::vector<WorkerBuffers>& bufs,
                   std::barrier<>& barrier, LocalCounters& cnt) {
  BlockRunner run(shards, c, cnt);
  WorkerBuffers& mine = bufs[static_cast<std::size_t>(t)];
  const std::size_t rounds = (ms.size() + plan.per_round - 1) / plan.per_round;
  const auto T = static_cast<std::size_t>(threads);
  const auto consume = [&](std::size_t gen) {
    for (int s = 0; s < threads; ++s) {
      if (s == t) continue;
      WorkerBuffers& src = bufs[static_cast<std::size_t>(s)];
      const Handoff* e = src.to[gen][t].data();
      const std::size_t n = src.used[gen][t];
      std::int64_t prev = -1;
      std::uint64_t h = 0;
      for (std::size_t i = 0; i < n; ++i) {
        // The measurement was read by the other worker: fetch it from that core's cache (or
        // another CCX) well before its update needs it.
        if (i + kHandoffPrefetchAhead < n) __builtin_prefetch(e[i + kHandoffPrefetchAhead].m, 0);
        if (e[i].key != prev) {
          prev = e[i].key;
          h = mix(prev);
        }
        run.add(e[i].m, e[i].key, h, e[i].vi, e[i].incl_q, e[i].dist_q);
      }
    }
    run.flush();
  };
#ifdef CFRP_FUSION_PROFILE
  double t_fill = 0, t_wait = 0, t_consume = 0;
  std::size_t handed = 0;
#endif
  for (std::size_t r = 0; r < rounds; ++r) {
#ifdef CFRP_FUSION_PROFILE
    const double t0 = thread_cpu_s();
#endif
    const std::size_t gen = r & 1;
    const std::size_t round_lo = r * plan.per_round;
    const std::size_t round_hi = std::min(ms.size(), round_lo + plan.per_round);
    for (int u = 0; u < threads; ++u) {
      auto& v = mine.to[gen][u];
      if (u != t && v.size() < plan.capacity) v.resize(plan.capacity);
      mine.used[gen][u] = 0;
    }
    std::uint64_t h = 0;
    std::int64_t prev = -1;
    int owner = 0;
    for (std::size_t lo = round_lo + static_cast<std::size_t>(t) * plan.chunk; lo < round_hi;
         lo += T * plan.chunk) {
      const std::size_t hi = std::min(round_hi, lo + plan.chunk);
      for (std::size_t i = lo; i < hi; ++i) {
        const Measurement& m = ms[i];
        __builtin_prefetch(&m + kPrefetchAhead, 0);
        std::int64_t key;
        std::uint16_t vi;
        if (!classify(m, c, cnt, key, vi)) continue;
        if (key != prev) {
          prev = key;
          h = mix(key);
          owner = shard_of(h) % threads;
        }
        const std::uint16_t incl_q = inclination_key(m);
        const std::uint16_t dist_q = quantize_distance(m.distance_m);
        if (owner == t) {
          run.add(&m, key, h, vi, incl_q, dist_q);
        } else {
          auto u = static_cast<std::size_t>(owner);
          mine.to[gen][u][mine.used[gen][u]++] = {&m, key, vi, incl_q, dist_q};
        }
      }
    }
    run.flush();
#ifdef CFRP_FUSION_PROFILE
    const double t1 = thread_cpu_s();
    for (int u = 0; u < threads; ++u) handed += u == t ? 0 : mine.used[gen][u];
#endif
    barrier.arrive_and_wait();
#ifdef CFRP_FUSION_PROFILE
    const double t2 = thread_cpu_s();
#endif
    consume(gen);
#ifdef CFRP_FUSION_PROFILE
    const double t3 = thread_cpu_s();
    t_fill += t1 - t0;
    t_wait += t2 - t1;
    t_consume += t3 - t2;
#endif
  }
#ifdef CFRP_FUSION_PROFILE
  std::fprintf(stderr,
               "fusion worker %d: %zu rounds, CPU ms: filter + own updates %.2f, barrier %.2f, "
               "handed-over updates %.2f; handed %zu, voxels created %llu\n",
               t, rounds, t_fill * 1e3, t_wait * 1e3, t_consume * 1e3, handed,
               static_cast<unsigned long long>(cnt.voxels_created));
#endif
}

}  // namespace

void FusionMap::insert(std::span<const Measurement> ms, int threads) {
  threads = std::clamp(threads, 1, kMaxInsertThreads);
  InsertContext c;
  c.inv_s = 1.0 / config_.voxel_size_m;
  c.max_incl = static_cast<float>(config_.max_inclination_deg * std::numbers::pi / 180);
  c.min_dist = static_cast<float>(config_.min_distance_m);
  c.max_dist = static_cast<float>(config_.max_distance_m);
  c.standoff_q = quantize_distance(static_cast<float>(config_.standoff_m));
  counters_.offered += ms.size();
  if (ms.empty()) return;
  std::vector<LocalCounters> cnt(static_cast<std::size_t>(threads));
  if (threads == 1) {
    insert_single(impl_->shards, ms, c, cnt[0]);
  } else {
    const RoundPlan plan = plan_rounds(ms.size(), threads);
    auto& bufs = impl_->workers;
    if (bufs.size() < static_cast<std::size_t>(threads))
      bufs.resize(static_cast<std::size_t>(threads));
    std::barrier<> barrier(threads);
    std::vector<std::thread> workers;
    workers.reserve(static_cast<std::size_t>(threads - 1));
    for (int t = 1; t < threads; ++t)
      workers.emplace_back(insert_worker, impl_->shards, ms, std::cref(c), t, threads,
                           std::cref(plan), std::ref(bufs), std::ref(barrier),
                           std::ref(cnt[static_cast<std::size_t>(t)]));
    insert_worker(impl_->shards, ms, c, 0, threads, plan, bufs, barrier, cnt[0]);
    for (auto& w : workers) w.join();
  }
  for (const auto& k : cnt) k.add_to(counters_);
}

void FusionMap::insert_set(const RegisteredSet& set, const FibreMeasurements& fibres,
                           std::int64_t time_ns, int threads) {
  const std::size_t n = static_cast<std::size_t>(set.width) * static_cast<std::size_t>(set.height);
  auto& buf = impl_->scratch;
  buf.clear();
  if (fibres.width != set.width || fibres.height != set.height || set.point.size() < n ||
      set.normal.size() < n || set.triangle_id.size() < n || fibres.valid.size() < n ||
      fibres.direction.size() < n || fibres.angle_rad.size() < n || fibres.modulation.size() < n ||
      fibres.inclination_rad.size() < n || fibres.distance_m.size() < n) {
    counters_.offered += fibres.accepted;
    counters_.rejected_invalid += fibres.accepted;  // inconsistent input: dropped and counted
    return;
  }
  const bool with_no_fibre = fibres.no_fibre.size() >= n;
  for (std::size_t p = 0; p < n; ++p) {
    const bool fibre = fibres.valid[p] != 0;
    if (!fibre && !(with_no_fibre && fibres.no_fibre[p])) continue;
    Measurement& m = buf.emplace_back();
    m.fibre = fibre;
    m.time_ns = time_ns;
    m.point = set.point[p];
    m.normal = set.normal[p];
    m.inclination_rad = fibres.inclination_rad[p];
    m.distance_m = fibres.distance_m[p];
    m.triangle_id = set.triangle_id[p];
    m.frame_id = static_cast<std::uint32_t>(set.reference_frame_id);
    if (fibre) {  // "no fibre": direction, azimuth and confidence stay zero
      m.direction = fibres.direction[p];
      m.azimuth_rad = fibres.angle_rad[p];
      m.confidence = fibres.modulation[p];
    } else {
      m.direction = Eigen::Vector3f::Zero();
    }
  }
  insert(buf, threads);
}

std::size_t FusionMap::num_voxels() const {
  std::size_t n = 0;
  for (const auto& s : impl_->shards)
    for (const auto& b : s.bricks) n += b->records.size();
  return n;
}

std::size_t FusionMap::num_bricks() const {
  std::size_t n = 0;
  for (const auto& s : impl_->shards) n += s.bricks.size();
  return n;
}

std::size_t FusionMap::memory_bytes() const {
  std::size_t n = sizeof(Impl) + impl_->scratch.capacity() * sizeof(Measurement) +
                  impl_->workers.capacity() * sizeof(WorkerBuffers);
  for (const auto& w : impl_->workers)
    for (const auto& gen : w.to)
      for (const auto& v : gen) n += v.capacity() * sizeof(Handoff);
  for (const auto& s : impl_->shards) {
    n += s.table.capacity() * sizeof(Shard::Entry) +
         s.bricks.capacity() * sizeof(std::unique_ptr<Brick>);
    for (const auto& b : s.bricks)
      n += sizeof(Brick) + b->records.capacity() * sizeof(PackedVoxel) +
           b->hot.capacity() * sizeof(Hot);
  }
  return n;
}

Eigen::Vector3i FusionMap::voxel_of(const Eigen::Vector3f& p) const {
  const double inv_s = 1.0 / config_.voxel_size_m;
  return Eigen::Vector3i(static_cast<int>(std::floor(p.x() * inv_s)),
                         static_cast<int>(std::floor(p.y() * inv_s)),
                         static_cast<int>(std::floor(p.z() * inv_s)));
}

FusedVoxel FusionMap::decode(std::int64_t key, const PackedVoxel& v) const {
  FusedVoxel o;
  const Eigen::Vector3i b = brick_coords(key);
  const int vi = v.voxel;
  o.key = Eigen::Vector3i(b.x() * kBrickDim + (vi & (kBrickDim - 1)),
                          b.y() * kBrickDim + ((vi >> kBrickLog2) & (kBrickDim - 1)),
                          b.z() * kBrickDim + ((vi >> (2 * kBrickLog2)) & (kBrickDim - 1)));
  const double s = config_.voxel_size_m;
  for (int a = 0; a < 3; ++a)
    o.point[a] = static_cast<float>((o.key[a] + (v.point_q[a] + 0.5) / 65536.0) * s);
  o.fibre = v.inclination_q != kNoFibreInclinationQ;
  o.normal = oct_decode(v.normal_oct);
  o.direction = o.fibre ? oct_decode(v.direction_oct) : Eigen::Vector3f::Zero();
  o.azimuth_rad = static_cast<float>(v.azimuth_q * (std::numbers::pi / 65536.0));
  o.confidence = static_cast<float>(v.confidence_q / 65535.0);
  o.inclination_rad = static_cast<float>(v.inclination_q / kInclScale);
  o.distance_m = static_cast<float>(v.distance_q / kDistScale);
  o.time_ns = v.time_ns;
  o.frame_id = v.frame_id;
  o.triangle_id = v.triangle_id;
  o.count = v.count;
  return o;
}

bool FusionMap::occupied(const Eigen::Vector3i& key) const {
  const std::int64_t bk = brick_key(
      Eigen::Vector3i(key.x() >> kBrickLog2, key.y() >> kBrickLog2, key.z() >> kBrickLog2));
  const Brick* b = impl_->find(bk);
  if (b == nullptr) return false;
  const int vi = (key.x() & (kBrickDim - 1)) | ((key.y() & (kBrickDim - 1)) << kBrickLog2) |
                 ((key.z() & (kBrickDim - 1)) << (2 * kBrickLog2));
  return b->slot[vi] != 0;
}

bool FusionMap::find(const Eigen::Vector3i& key, FusedVoxel& out) const {
  const std::int64_t bk = brick_key(
      Eigen::Vector3i(key.x() >> kBrickLog2, key.y() >> kBrickLog2, key.z() >> kBrickLog2));
  const Brick* b = impl_->find(bk);
  if (b == nullptr) return false;
  const int vi = (key.x() & (kBrickDim - 1)) | ((key.y() & (kBrickDim - 1)) << kBrickLog2) |
                 ((key.z() & (kBrickDim - 1)) << (2 * kBrickLog2));
  if (b->slot[vi] == 0) return false;
  out = decode(bk, b->full(b->slot[vi] - 1u));
  return true;
}

namespace {
// Records of a brick in ascending voxel index.
void sorted_records(const Brick& b, std::vector<PackedVoxel>& out) {
  out.clear();
  for (int vi = 0; vi < kBrickVoxels; ++vi)
    if (b.slot[vi] != 0) out.push_back(b.full(b.slot[vi] - 1u));
}
}  // namespace

void FusionMap::for_each_brick(
    const std::function<void(std::int64_t, std::span<const PackedVoxel>)>& fn) const {
  std::vector<PackedVoxel> tmp;
  for (const Brick* b : impl_->sorted_bricks()) {
    if (b->records.empty()) continue;
    sorted_records(*b, tmp);
    fn(b->key, tmp);
  }
}

void FusionMap::for_each_voxel(const std::function<void(const FusedVoxel&)>& fn) const {
  for_each_brick([&](std::int64_t key, std::span<const PackedVoxel> vs) {
    for (const auto& v : vs) fn(decode(key, v));
  });
}

std::vector<FusedVoxel> FusionMap::query_radius(const Eigen::Vector3f& c, float r) const {
  std::vector<FusedVoxel> out;
  if (!(r >= 0) || !c.allFinite()) return out;
  const Eigen::Vector3i lo = voxel_of(c - Eigen::Vector3f::Constant(r));
  const Eigen::Vector3i hi = voxel_of(c + Eigen::Vector3f::Constant(r));
  std::vector<PackedVoxel> tmp;
  for (int bz = lo.z() >> kBrickLog2; bz <= (hi.z() >> kBrickLog2); ++bz)
    for (int by = lo.y() >> kBrickLog2; by <= (hi.y() >> kBrickLog2); ++by)
      for (int bx = lo.x() >> kBrickLog2; bx <= (hi.x() >> kBrickLog2); ++bx) {
        const std::int64_t key = brick_key(Eigen::Vector3i(bx, by, bz));
        const Brick* b = impl_->find(key);
        if (b == nullptr) continue;
        sorted_records(*b, tmp);
        for (const auto& v : tmp) {
          FusedVoxel f = decode(key, v);
          if ((f.point - c).squaredNorm() <= r * r) out.push_back(f);
        }
      }
  std::sort(out.begin(), out.end(), [](const FusedVoxel& a, const FusedVoxel& b) {
    return std::tie(a.key.z(), a.key.y(), a.key.x()) < std::tie(b.key.z(), b.key.y(), b.key.x());
  });
  return out;
}

std::vector<FaceStatistics> FusionMap::face_statistics(std::size_t num_faces) const {
  std::vector<FaceStatistics> out(num_faces);
  std::vector<Eigen::Matrix3d> dd(num_faces, Eigen::Matrix3d::Zero());
  for_each_voxel([&](const FusedVoxel& v) {
    if (!v.fibre) return;
    if (v.triangle_id < 0 || static_cast<std::size_t>(v.triangle_id) >= num_faces) return;
    auto& f = out[static_cast<std::size_t>(v.triangle_id)];
    ++f.voxels;
    f.measurements += v.count;
    f.mean_inclination_rad += v.inclination_rad;
    f.mean_confidence += v.confidence;
    const Eigen::Vector3d d = v.direction.cast<double>();
    dd[static_cast<std::size_t>(v.triangle_id)] += d * d.transpose();
  });
  for (std::size_t i = 0; i < num_faces; ++i) {
    auto& f = out[i];
    if (f.voxels == 0) continue;
    f.mean_inclination_rad /= f.voxels;
    f.mean_confidence /= f.voxels;
    f.mean_direction = principal_axis(dd[i]);
  }
  return out;
}

std::vector<LodCell> FusionMap::summarize(int level) const {
  if (level < 1 || level > 2) throw std::invalid_argument("summarize: level must be 1 or 2");
  // Brick summaries (cached).
  struct Acc {
    Eigen::Vector3i key;
    BrickSummary s;
  };
  std::vector<Acc> cells;
  for (const Brick* b : impl_->sorted_bricks()) {
    if (b->records.empty()) continue;
    if (b->summary_stale) {
      BrickSummary s;
      for (std::size_t i = 0; i < b->records.size(); ++i) {
        const FusedVoxel v = decode(b->key, b->full(i));
        if (!v.fibre) continue;  // a fibre summary: "no fibre" voxels have no axis
        s.sum_p += v.point.cast<double>();
        const Eigen::Vector3d d = v.direction.cast<double>();
        s.sum_dd += d * d.transpose();
        s.c2 += std::cos(2.0 * v.azimuth_rad);
        s.s2 += std::sin(2.0 * v.azimuth_rad);
        s.best_incl = s.voxels == 0 ? v.inclination_rad : std::min(s.best_incl, v.inclination_rad);
        ++s.voxels;
        s.measurements += v.count;
      }
      b->summary = s;
      b->summary_stale = false;
    }
    Eigen::Vector3i k = brick_coords(b->key);
    if (level == 2)
      k = Eigen::Vector3i(k.x() >> kBrickLog2, k.y() >> kBrickLog2, k.z() >> kBrickLog2);
    cells.push_back({k, b->summary});
  }
  std::sort(cells.begin(), cells.end(), [](const Acc& a, const Acc& b) {
    return std::tie(a.key.z(), a.key.y(), a.key.x()) < std::tie(b.key.z(), b.key.y(), b.key.x());
  });
  std::vector<LodCell> out;
  for (std::size_t i = 0; i < cells.size();) {
    BrickSummary s;
    std::size_t j = i;
    for (; j < cells.size() && cells[j].key == cells[i].key; ++j) s.add(cells[j].s);
    if (s.voxels == 0) {  // only "no fibre" voxels: no fibre summary
      i = j;
      continue;
    }
    LodCell c;
    c.key = cells[i].key;
    c.mean_point = (s.sum_p / s.voxels).cast<float>();
    c.mean_direction = principal_axis(s.sum_dd);
    double psi = 0.5 * std::atan2(s.s2, s.c2);
    if (psi < 0) psi += std::numbers::pi;
    c.mean_azimuth_rad = static_cast<float>(psi);
    c.best_inclination_rad = s.best_incl;
    c.voxels = s.voxels;
    c.measurements = s.measurements;
    out.push_back(c);
    i = j;
  }
  return out;
}

namespace {
std::vector<std::uint8_t> encode_brick_bytes(const Brick& b, float voxel_size) {
  std::vector<PackedVoxel> tmp;
  sorted_records(b, tmp);
  std::vector<std::uint8_t> out(kBrickHeaderBytes + kBrickEntryBytes * tmp.size());
  std::uint8_t* p = out.data();
  put<std::uint8_t>(p, kBrickEncodingVersion);
  put<std::uint8_t>(p, kBrickLog2);
  put<std::uint16_t>(p, static_cast<std::uint16_t>(tmp.size()));
  put<float>(p, voxel_size);
  for (const auto& v : tmp) {
    put(p, v.voxel);
    put(p, v.inclination_q);
    put(p, v.distance_q);
    put(p, v.frame_id);
    put(p, v.time_ns);
    for (int a = 0; a < 3; ++a) put(p, v.point_q[a]);
    for (int a = 0; a < 2; ++a) put(p, v.normal_oct[a]);
    for (int a = 0; a < 2; ++a) put(p, v.direction_oct[a]);
    put(p, v.azimuth_q);
    put(p, v.confidence_q);
    put(p, v.triangle_id);
    put(p, v.count);
  }
  return out;
}
}  // namespace

std::vector<BrickBlob> FusionMap::encode_dirty_bricks(bool clear) {
  std::vector<BrickBlob> out;
  const float s = static_cast<float>(config_.voxel_size_m);
  for (const Brick* cb : impl_->sorted_bricks()) {
    if (!cb->dirty) continue;
    out.push_back({cb->key, encode_brick_bytes(*cb, s)});
    if (clear) const_cast<Brick*>(cb)->dirty = false;
  }
  return out;
}

void FusionMap::clear_dirty() {
  for (auto& s : impl_->shards)
    for (auto& b : s.bricks) b->dirty = false;
}

std::size_t FusionMap::num_dirty_bricks() const {
  std::size_t n = 0;
  for (const auto& s : impl_->shards)
    for (const auto& b : s.bricks) n += b->dirty ? 1 : 0;
  return n;
}

std::vector<std::uint8_t> FusionMap::encode_brick(std::int64_t key) const {
  const Brick* b = impl_->find(key);
  if (b == nullptr) return {};
  return encode_brick_bytes(*b, static_cast<float>(config_.voxel_size_m));
}

std::vector<BrickBlob> FusionMap::encode_all_bricks() const {
  std::vector<BrickBlob> out;
  const float s = static_cast<float>(config_.voxel_size_m);
  for (const Brick* b : impl_->sorted_bricks())
    if (!b->records.empty()) out.push_back({b->key, encode_brick_bytes(*b, s)});
  return out;
}

void FusionMap::load_brick(std::int64_t key, std::span<const std::uint8_t> bytes) {
  const auto fail = [&](const std::string& what) {
    throw std::runtime_error("fusion brick " + std::to_string(key) + ": " + what);
  };
  if (key < 0) fail("invalid key");
  if (bytes.size() < kBrickHeaderBytes) fail("truncated header");
  const std::uint8_t* p = bytes.data();
  const auto version = get<std::uint8_t>(p);
  const auto dim = get<std::uint8_t>(p);
  const auto n = get<std::uint16_t>(p);
  const auto s = get<float>(p);
  if (version != kBrickEncodingVersion)
    fail("unknown encoding version " + std::to_string(version) + " (this build reads " +
         std::to_string(kBrickEncodingVersion) + ")");
  if (dim != kBrickLog2) fail("brick dimension log2 " + std::to_string(dim) + ", expected 3");
  if (s != static_cast<float>(config_.voxel_size_m))
    fail("voxel size " + std::to_string(s) + " m differs from the map's " +
         std::to_string(config_.voxel_size_m) + " m");
  if (n > kBrickVoxels) fail("more than 512 voxels");
  if (bytes.size() != kBrickHeaderBytes + kBrickEntryBytes * n)
    fail("size " + std::to_string(bytes.size()) + " bytes, expected " +
         std::to_string(kBrickHeaderBytes + kBrickEntryBytes * n) + " for " + std::to_string(n) +
         " voxels");
  std::vector<PackedVoxel> recs(n);
  int prev = -1;
  for (auto& v : recs) {
    v.voxel = get<std::uint16_t>(p);
    if (v.voxel >= kBrickVoxels || static_cast<int>(v.voxel) <= prev)
      fail("voxel index out of range or not ascending");
    prev = v.voxel;
    v.inclination_q = get<std::uint16_t>(p);
    v.distance_q = get<std::uint16_t>(p);
    v.frame_id = get<std::uint32_t>(p);
    v.time_ns = get<std::int64_t>(p);
    for (int a = 0; a < 3; ++a) v.point_q[a] = get<std::uint16_t>(p);
    for (int a = 0; a < 2; ++a) v.normal_oct[a] = get<std::int16_t>(p);
    for (int a = 0; a < 2; ++a) v.direction_oct[a] = get<std::int16_t>(p);
    v.azimuth_q = get<std::uint16_t>(p);
    v.confidence_q = get<std::uint16_t>(p);
    v.triangle_id = get<std::int32_t>(p);
    v.count = get<std::uint32_t>(p);
  }
  const std::uint64_t h = mix(key);
  Brick* b = impl_->shards[shard_of(h)].get_or_create(key, h);
  std::fill(std::begin(b->slot), std::end(b->slot), std::uint16_t{0});
  b->records = std::move(recs);
  b->hot.resize(b->records.size());
  for (std::size_t i = 0; i < b->records.size(); ++i) {
    auto& r = b->records[i];
    b->hot[i] = {r.count, r.inclination_q, r.distance_q};
    r.count = 0;
    b->slot[r.voxel] = static_cast<std::uint16_t>(i + 1);
  }
  b->dirty = false;
  b->summary_stale = true;
}

void FusionMap::clear() {
  impl_ = std::make_unique<Impl>();
  counters_ = {};
}

}  // namespace cfrp::mapping
