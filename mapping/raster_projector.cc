#include "mapping/raster_projector.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include <xmmintrin.h>

#include "mapping/internal/raster_common.h"
#include "geometry/validation.h"

namespace cfrp::mapping {

using internal::CamVertex;
using internal::RasterTriangle;

namespace {

constexpr std::size_t kInitialBatch = 1024;  // RasterTriangles of a frame (grows when needed)
// Bytes of z-buffer per band (4 planes): small enough to stay in L2 with the band's output rows.
constexpr std::size_t kBandBytes = 384 * 1024;

struct Cluster {
  float box_c[3], box_e[3];  // AABB centre and half extents (part frame)
  float axis[3];             // normal cone axis (unit)
  float cone_cos, cone_sin;  // every face normal n has n · axis ≥ cone_cos
  bool cone_valid;           // false when the cone is wider than a hemisphere
  float radius;              // bounding sphere about box_c
  std::uint32_t tri_begin, tri_end;    // into the cluster-ordered triangle arrays
  std::uint32_t vert_begin, vert_end;  // into the cluster vertex array
  std::uint32_t sub_begin;             // its first SubBox (one per kSubFaces faces)
};

// Bounding box of kSubFaces consecutive faces of a cluster (neighbours in Morton order): a
// frustum test per sub-box skips the faces of a partly visible cluster that lie outside the
// view before their back-face test and vertex transform.
struct SubBox {
  float c[3], e[3];
};
constexpr std::uint32_t kSubFaces = 16;

// Consecutive clusters (same normal bucket, neighbours in Morton order) under one box: a
// frustum test of the group skips all of them at once.
struct ClusterGroup {
  float box_c[3], box_e[3];
  std::uint32_t begin, end;  // clusters
};
constexpr std::size_t kClustersPerGroup = 16;
// Entries past the last cluster vertex that the SIMD transforms may read.
constexpr std::size_t kTransformPad = 8;

// Interleaves the low 10 bits of x, y, z.
std::uint32_t morton3(std::uint32_t x, std::uint32_t y, std::uint32_t z) {
  auto spread = [](std::uint32_t v) {
    v &= 0x3ff;
    v = (v | (v << 16)) & 0x030000ff;
    v = (v | (v << 8)) & 0x0300f00f;
    v = (v | (v << 4)) & 0x030c30c3;
    v = (v | (v << 2)) & 0x09249249;
    return v;
  };
  return spread(x) | (spread(y) << 1) | (spread(z) << 2);
}

}  // namespace

std::vector<std::string> RasterProjectorConfig::validate() const {
  std::vector<std::string> errors;
  if (!(std::isfinite(near_m) && near_m > 0)) {
    errors.push_back("near_m must be finite and > 0 (got " + std::to_string(near_m) + ")");
  }
  if (cluster_size < 16 || cluster_size > 4096) {
    errors.push_back("cluster_size must be in [16, 4096] (got " + std::to_string(cluster_size) +
                     ")");
  }
  if (backend == RasterBackend::kAvx2 && !internal::cpu_has_avx2_fma()) {
    errors.push_back("backend avx2 requested but this CPU lacks AVX2/FMA (use sse2 or auto)");
  }
  if (backend == RasterBackend::kAvx512 && !internal::cpu_has_avx512()) {
    errors.push_back("backend avx512 requested but this CPU lacks AVX-512 F/DQ (use auto)");
  }
  return errors;
}

struct RasterProjector::Impl {
  explicit Impl(const geometry::TriangleMesh& mesh, const RasterProjectorConfig& c)
      : config(c), tables(mesh) {}

  RasterProjectorConfig config;
  internal::Isa isa = internal::Isa::kSse2;
  internal::MeshTables tables;
  std::vector<Cluster> clusters;
  std::vector<ClusterGroup> groups;
  // Cluster-ordered triangles.
  std::vector<std::int32_t> tri_face;
  std::vector<std::array<std::uint16_t, 3>> tri_local;
  std::vector<double> tri_plane;  // 4 per triangle
  // Cluster vertices (part frame) as coordinate planes, padded by a SIMD group for the SIMD
  // transforms.
  std::vector<float> cluster_x, cluster_y, cluster_z;
  std::vector<SubBox> sub_boxes;
  std::size_t max_cluster_vertices = 0;
  double preprocessing_ms = 0;

  // Per-frame scratch (allocated once).
  internal::CameraFrame frame;
  internal::ZBuffer zbuffer;
  // Camera-frame vertices of the cluster being drawn (planes of max_cluster_vertices + pad).
  std::vector<double> vc_x, vc_y, vc_z;
  std::vector<std::int64_t> vc_X, vc_Y;
  std::vector<std::uint32_t> vc_flags, vc_outcode;
  internal::CamVertexPlanes vcache;
  std::vector<std::uint8_t> vneed;    // per cluster vertex: used by a front-facing face
  std::vector<std::uint16_t> vlist;   // those vertices
  std::vector<double> tri_dcam;       // per face of the cluster: plane offset d_cam
  std::vector<std::uint16_t> tri_list;  // faces of the cluster still to draw (local indices)
  std::vector<RasterTriangle> batch;
  ProjectionStats stats;

  void build_clusters(const geometry::TriangleMesh& mesh);
};

void RasterProjector::Impl::build_clusters(const geometry::TriangleMesh& mesh) {
  const std::size_t nf = mesh.num_faces();
  const auto& box = mesh.bounds();
  const Eigen::Vector3d lo = box.min;
  const Eigen::Vector3d ext = (box.max - box.min).cwiseMax(Eigen::Vector3d::Constant(1e-9));
  // Sort key: dominant normal direction (6 buckets), then Morton code of the centroid.
  std::vector<std::pair<std::uint64_t, std::int32_t>> keys;
  keys.reserve(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    if (!tables.usable[f]) continue;
    const double* n = &tables.planes[4 * f];
    int axis = 0;
    for (int k = 1; k < 3; ++k) {
      if (std::abs(n[k]) > std::abs(n[axis])) axis = k;
    }
    const std::uint64_t bucket = static_cast<std::uint64_t>(2 * axis + (n[axis] < 0 ? 1 : 0));
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int k = 0; k < 3; ++k) c += mesh.vertex(static_cast<int>(f), k).cast<double>();
    c /= 3.0;
    std::uint32_t q[3];
    for (int k = 0; k < 3; ++k) {
      q[k] = static_cast<std::uint32_t>(std::clamp((c[k] - lo[k]) / ext[k] * 1023.0, 0.0, 1023.0));
    }
    keys.emplace_back((bucket << 32) | morton3(q[0], q[1], q[2]), static_cast<std::int32_t>(f));
  }
  std::sort(keys.begin(), keys.end());

  const std::size_t cs = static_cast<std::size_t>(config.cluster_size);
  tri_face.reserve(keys.size());
  tri_local.reserve(keys.size());
  tri_plane.reserve(4 * keys.size());
  std::vector<std::int32_t> remap(mesh.num_vertices(), -1);
  std::vector<std::int32_t> touched;
  std::size_t i = 0;
  while (i < keys.size()) {
    const std::uint64_t bucket = keys[i].first >> 32;
    std::size_t j = i;
    while (j < keys.size() && j - i < cs && (keys[j].first >> 32) == bucket) ++j;
    Cluster cl{};
    cl.tri_begin = static_cast<std::uint32_t>(tri_face.size());
    cl.vert_begin = static_cast<std::uint32_t>(cluster_x.size());
    Eigen::Vector3d bmin = Eigen::Vector3d::Constant(1e300), bmax = -bmin;
    Eigen::Vector3d nsum = Eigen::Vector3d::Zero();
    touched.clear();
    for (std::size_t k = i; k < j; ++k) {
      const std::int32_t f = keys[k].second;
      std::array<std::uint16_t, 3> loc{};
      for (int c = 0; c < 3; ++c) {
        const std::int32_t v = tables.faces[3 * f + c];
        if (remap[v] < 0) {
          remap[v] = static_cast<std::int32_t>(touched.size());
          touched.push_back(v);
          cluster_x.push_back(tables.vertices[3 * v]);
          cluster_y.push_back(tables.vertices[3 * v + 1]);
          cluster_z.push_back(tables.vertices[3 * v + 2]);
          const Eigen::Vector3d p = mesh.vertices()[v].cast<double>();
          bmin = bmin.cwiseMin(p);
          bmax = bmax.cwiseMax(p);
        }
        loc[c] = static_cast<std::uint16_t>(remap[v]);
      }
      tri_face.push_back(f);
      tri_local.push_back(loc);
      for (int a = 0; a < 4; ++a) tri_plane.push_back(tables.planes[4 * f + a]);
      nsum += Eigen::Vector3d(tables.planes[4 * f], tables.planes[4 * f + 1],
                              tables.planes[4 * f + 2]);
    }
    for (const std::int32_t v : touched) remap[v] = -1;
    cl.tri_end = static_cast<std::uint32_t>(tri_face.size());
    cl.sub_begin = static_cast<std::uint32_t>(sub_boxes.size());
    for (std::uint32_t s0 = cl.tri_begin; s0 < cl.tri_end; s0 += kSubFaces) {
      Eigen::Vector3d smin = Eigen::Vector3d::Constant(1e300), smax = -smin;
      for (std::uint32_t t = s0; t < std::min(cl.tri_end, s0 + kSubFaces); ++t) {
        for (int c = 0; c < 3; ++c) {
          const Eigen::Vector3d p = mesh.vertices()[tables.faces[3 * tri_face[t] + c]].cast<double>();
          smin = smin.cwiseMin(p);
          smax = smax.cwiseMax(p);
        }
      }
      const Eigen::Vector3d sc = 0.5 * (smin + smax), se = 0.5 * (smax - smin);
      SubBox sb{};
      for (int a = 0; a < 3; ++a) {
        // Rounded outwards like the cluster box.
        sb.c[a] = static_cast<float>(sc[a]);
        sb.e[a] = static_cast<float>(se[a] * (1 + 1e-6) + 1e-7);
      }
      sub_boxes.push_back(sb);
    }
    cl.vert_end = static_cast<std::uint32_t>(cluster_x.size());
    max_cluster_vertices = std::max<std::size_t>(max_cluster_vertices, touched.size());
    const Eigen::Vector3d c = 0.5 * (bmin + bmax), e = 0.5 * (bmax - bmin);
    for (int a = 0; a < 3; ++a) {
      // Rounded outwards so the float box still contains every vertex.
      cl.box_c[a] = static_cast<float>(c[a]);
      cl.box_e[a] = static_cast<float>(e[a] * (1 + 1e-6) + 1e-7);
    }
    cl.radius = static_cast<float>(e.norm() * (1 + 1e-6) + 2e-7);
    const double nn = nsum.norm();
    cl.cone_valid = false;
    if (nn > 0) {
      const Eigen::Vector3d axis = nsum / nn;
      double cmin = 1.0;
      for (std::uint32_t t = cl.tri_begin; t < cl.tri_end; ++t) {
        const double* n = &tri_plane[4 * t];
        cmin = std::min(cmin, axis.x() * n[0] + axis.y() * n[1] + axis.z() * n[2]);
      }
      cmin -= 1e-6;  // margin for the float copy
      if (cmin > 0) {
        cl.cone_valid = true;
        for (int a = 0; a < 3; ++a) cl.axis[a] = static_cast<float>(axis[a]);
        cl.cone_cos = static_cast<float>(cmin);
        cl.cone_sin = static_cast<float>(std::sqrt(std::max(0.0, 1.0 - cmin * cmin)));
      }
    }
    clusters.push_back(cl);
    i = j;
  }
  for (std::size_t g = 0; g < clusters.size(); g += kClustersPerGroup) {
    ClusterGroup grp{};
    grp.begin = static_cast<std::uint32_t>(g);
    grp.end = static_cast<std::uint32_t>(std::min(clusters.size(), g + kClustersPerGroup));
    float gmin[3] = {1e30f, 1e30f, 1e30f}, gmax[3] = {-1e30f, -1e30f, -1e30f};
    for (std::uint32_t c = grp.begin; c < grp.end; ++c) {
      for (int a = 0; a < 3; ++a) {
        gmin[a] = std::min(gmin[a], clusters[c].box_c[a] - clusters[c].box_e[a]);
        gmax[a] = std::max(gmax[a], clusters[c].box_c[a] + clusters[c].box_e[a]);
      }
    }
    for (int a = 0; a < 3; ++a) {
      grp.box_c[a] = 0.5f * (gmin[a] + gmax[a]);
      grp.box_e[a] = 0.5f * (gmax[a] - gmin[a]) * (1 + 1e-6f) + 1e-7f;
    }
    groups.push_back(grp);
  }
}

RasterProjector::RasterProjector(const geometry::TriangleMesh& mesh,
                                 const RasterProjectorConfig& config) {
  geometry::throw_if_invalid(config.validate(), "RasterProjectorConfig");
  const auto t0 = std::chrono::steady_clock::now();
  impl_ = std::make_unique<Impl>(mesh, config);
  switch (config.backend) {
    case RasterBackend::kAuto:
      impl_->isa = internal::cpu_has_avx512()     ? internal::Isa::kAvx512
                   : internal::cpu_has_avx2_fma() ? internal::Isa::kAvx2
                                                  : internal::Isa::kSse2;
      break;
    case RasterBackend::kSse2:
      impl_->isa = internal::Isa::kSse2;
      break;
    case RasterBackend::kAvx2:
      impl_->isa = internal::Isa::kAvx2;
      break;
    case RasterBackend::kAvx512:
      impl_->isa = internal::Isa::kAvx512;
      break;
  }
  impl_->build_clusters(mesh);
  {
    Impl& m = *impl_;
    for (auto* plane : {&m.cluster_x, &m.cluster_y, &m.cluster_z}) {
      plane->resize(plane->size() + kTransformPad, 0.0f);
    }
    const std::size_t n = m.max_cluster_vertices + kTransformPad;
    m.vc_x.resize(n), m.vc_y.resize(n), m.vc_z.resize(n);
    m.vc_X.resize(n), m.vc_Y.resize(n);
    m.vc_flags.resize(n), m.vc_outcode.resize(n);
    m.vcache = {m.vc_x.data(), m.vc_y.data(), m.vc_z.data(), m.vc_X.data(),
                m.vc_Y.data(), m.vc_flags.data(), m.vc_outcode.data()};
  }
  impl_->vneed.resize(impl_->max_cluster_vertices);
  impl_->vlist.resize(impl_->max_cluster_vertices);
  impl_->tri_dcam.resize(static_cast<std::size_t>(config.cluster_size));
  impl_->tri_list.resize(static_cast<std::size_t>(config.cluster_size));
  impl_->batch.resize(kInitialBatch);
  impl_->preprocessing_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

RasterProjector::~RasterProjector() = default;

std::string RasterProjector::name() const {
  switch (impl_->config.backend) {
    case RasterBackend::kAuto:
      return "raster";
    case RasterBackend::kSse2:
      return "raster-sse2";
    case RasterBackend::kAvx2:
      return "raster-avx2";
    case RasterBackend::kAvx512:
      return "raster-avx512";
  }
  return "raster";
}

ProjectionStats RasterProjector::last_stats() const { return impl_->stats; }
double RasterProjector::preprocessing_ms() const { return impl_->preprocessing_ms; }
const char* RasterProjector::kernel_isa() const {
  switch (impl_->isa) {
    case internal::Isa::kAvx512:
      return "avx512";
    case internal::Isa::kAvx2:
      return "avx2";
    case internal::Isa::kSse2:
      return "sse2";
  }
  return "sse2";
}
std::size_t RasterProjector::num_clusters() const { return impl_->clusters.size(); }

ProjectionStatus RasterProjector::project(const geometry::PinholeCamera& camera,
                                          const geometry::Pose3& T_part_camera,
                                          ProjectionMode mode, ProjectionBuffers& out) {
  Impl& m = *impl_;
  m.stats = ProjectionStats{};
  const ProjectionStatus status =
      internal::begin_frame(camera, T_part_camera, mode, m.config.near_m, out, m.frame);
  if (status != ProjectionStatus::kOk) return status;
  const internal::CameraFrame& f = m.frame;
  m.zbuffer.prepare(f.width, f.height, internal::ZBuffer::rows_for_bytes(f.width, kBandBytes));

  // Frustum planes n · p ≥ k in the part frame (camera-frame planes through the centre, one
  // pixel of margin, and the near plane), from n_cam · p_cam ≥ k_cam.
  const double margin = 1.0;
  const double cam_planes[5][4] = {
      {f.fx, 0, f.cx + 0.5 + margin, 0},
      {-f.fx, 0, f.width - 0.5 + margin - f.cx, 0},
      {0, f.fy, f.cy + 0.5 + margin, 0},
      {0, -f.fy, f.height - 0.5 + margin - f.cy, 0},
      {0, 0, 1, f.near},
  };
  double planes[5][4];
  for (int p = 0; p < 5; ++p) {
    double n[3];
    for (int i = 0; i < 3; ++i) {
      n[i] = f.R[i][0] * cam_planes[p][0] + f.R[i][1] * cam_planes[p][1] +
             f.R[i][2] * cam_planes[p][2];
    }
    const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    for (int i = 0; i < 3; ++i) planes[p][i] = n[i] / len;
    planes[p][3] = (cam_planes[p][3] + n[0] * f.t[0] + n[1] * f.t[1] + n[2] * f.t[2]) / len;
  }

  std::size_t nbatch = 0;
  // An AABB (centre c, half extents e) is outside when max over the box of n · p < k. Tested in
  // float, the four side planes in one SSE vector: the planes carry a pixel of margin, far more
  // than float rounding (kCullSlack absorbs it), so no box with a sample in view is culled.
  constexpr float kCullSlack = 1e-5f;  // m
  alignas(16) float pn[3][4], pa[3][4], pk[4];
  for (int p = 0; p < 4; ++p) {
    for (int i = 0; i < 3; ++i) {
      pn[i][p] = static_cast<float>(planes[p][i]);
      pa[i][p] = std::abs(pn[i][p]);
    }
    pk[p] = static_cast<float>(planes[p][3]) - kCullSlack;
  }
  const __m128 nx = _mm_load_ps(pn[0]), ny = _mm_load_ps(pn[1]), nz = _mm_load_ps(pn[2]);
  const __m128 ax = _mm_load_ps(pa[0]), ay = _mm_load_ps(pa[1]), az = _mm_load_ps(pa[2]);
  const __m128 kk = _mm_load_ps(pk);
  const float near_n[3] = {static_cast<float>(planes[4][0]), static_cast<float>(planes[4][1]),
                           static_cast<float>(planes[4][2])};
  const float near_k = static_cast<float>(planes[4][3]) - kCullSlack;
  auto box_outside = [&](const float* c, const float* e) {
    const __m128 cx = _mm_set1_ps(c[0]), cy = _mm_set1_ps(c[1]), cz = _mm_set1_ps(c[2]);
    const __m128 ex = _mm_set1_ps(e[0]), ey = _mm_set1_ps(e[1]), ez = _mm_set1_ps(e[2]);
    const __m128 reach = _mm_add_ps(
        _mm_add_ps(_mm_add_ps(_mm_mul_ps(nx, cx), _mm_mul_ps(ny, cy)), _mm_mul_ps(nz, cz)),
        _mm_add_ps(_mm_add_ps(_mm_mul_ps(ax, ex), _mm_mul_ps(ay, ey)), _mm_mul_ps(az, ez)));
    if (_mm_movemask_ps(_mm_cmplt_ps(reach, kk)) != 0) return true;
    const float near_reach = near_n[0] * c[0] + near_n[1] * c[1] + near_n[2] * c[2] +
                             std::abs(near_n[0]) * e[0] + std::abs(near_n[1]) * e[1] +
                             std::abs(near_n[2]) * e[2];
    return near_reach < near_k;
  };
  for (const ClusterGroup& grp : m.groups) {
  if (box_outside(grp.box_c, grp.box_e)) continue;
  for (std::uint32_t ci = grp.begin; ci < grp.end; ++ci) {
    const Cluster& cl = m.clusters[ci];
    ++m.stats.clusters_tested;
    if (box_outside(cl.box_c, cl.box_e)) continue;
    if (cl.cone_valid) {
      // Back-facing cluster: every normal n and every point p satisfy n · (p - camera) > 0,
      // which holds when angle(axis, c - camera) < 90° - cone angle - asin(r / |c - camera|).
      const double v[3] = {cl.box_c[0] - f.t[0], cl.box_c[1] - f.t[1], cl.box_c[2] - f.t[2]};
      const double dist = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
      if (dist > cl.radius) {
        const double sb = cl.radius / dist, cb = std::sqrt(1 - sb * sb);
        const double cos_sum = cl.cone_cos * cb - cl.cone_sin * sb;
        const double sin_sum = cl.cone_sin * cb + cl.cone_cos * sb;
        const double cos_axis = (cl.axis[0] * v[0] + cl.axis[1] * v[1] + cl.axis[2] * v[2]) / dist;
        if (cos_sum > 0 && cos_axis > sin_sum + 1e-6) continue;
      }
    }
    ++m.stats.clusters_drawn;
    const std::uint32_t nv = cl.vert_end - cl.vert_begin;
    // Back-face test first (it needs no transformed vertex). The SIMD paths then transform all
    // the cluster's vertices (cheaper in groups than picking); the SSE2 path transforms only
    // the vertices of front-facing faces.
    const bool pick = m.isa == internal::Isa::kSse2;
    std::uint8_t* const need = m.vneed.data();
    if (pick) std::fill_n(need, nv, std::uint8_t{0});
    double* const dcam = m.tri_dcam.data();
    std::uint16_t* const flist = m.tri_list.data();
    // Branch-free: the front-facing faces (d_cam < 0) are listed, so the loops below do not
    // mispredict on faces of both orientations interleaved in a cluster.
    std::uint32_t nfront = 0;
    const SubBox* sub = m.sub_boxes.data() + cl.sub_begin;
    for (std::uint32_t s0 = cl.tri_begin; s0 < cl.tri_end; s0 += kSubFaces, ++sub) {
      if (box_outside(sub->c, sub->e)) continue;
      const std::uint32_t s1 = std::min(cl.tri_end, s0 + kSubFaces);
      for (std::uint32_t t = s0; t < s1; ++t) {
        const double d_cam = f.plane_offset(&m.tri_plane[4 * static_cast<std::size_t>(t)]);
        dcam[t - cl.tri_begin] = d_cam;
        const std::uint8_t front = d_cam < 0 ? 1 : 0;
        flist[nfront] = static_cast<std::uint16_t>(t - cl.tri_begin);
        nfront += front;
      }
      if (pick) {
        for (std::uint32_t t = s0; t < s1; ++t) {
          const std::uint8_t front = dcam[t - cl.tri_begin] < 0 ? 1 : 0;
          const auto& loc = m.tri_local[t];
          need[loc[0]] |= front;
          need[loc[1]] |= front;
          need[loc[2]] |= front;
        }
      }
    }
    if (nfront == 0) continue;
    if (pick) {
      std::uint32_t nneed = 0;
      for (std::uint32_t v = 0; v < nv; ++v) {
        m.vlist[nneed] = static_cast<std::uint16_t>(v);
        nneed += need[v];
      }
      for (std::uint32_t k = 0; k < nneed; ++k) {
        const std::size_t j = cl.vert_begin + m.vlist[k];
        const float p[3] = {m.cluster_x[j], m.cluster_y[j], m.cluster_z[j]};
        CamVertex v;
        f.transform(p, v);
        m.vcache.set(m.vlist[k], v);
      }
    } else {
      internal::transform_vertices(m.isa, m.cluster_x.data() + cl.vert_begin,
                                   m.cluster_y.data() + cl.vert_begin,
                                   m.cluster_z.data() + cl.vert_begin, nv, f, m.vcache);
    }
    // Faces with all three vertices beyond the same side of the sample grid have no sample;
    // the others are listed (again branch-free) and set up.
    const internal::CamVertexPlanes& vc = m.vcache;
    std::uint32_t nvis = 0;
    for (std::uint32_t k = 0; k < nfront; ++k) {
      const std::uint16_t i = flist[k];
      const auto& loc = m.tri_local[cl.tri_begin + i];
      flist[nvis] = i;
      nvis += (vc.outcode[loc[0]] & vc.outcode[loc[1]] & vc.outcode[loc[2]]) == 0 ? 1 : 0;
    }
    for (std::uint32_t k = 0; k < nvis; ++k) {
      const std::uint32_t t = cl.tri_begin + flist[k];
      const auto& loc = m.tri_local[t];
      const double* plane = &m.tri_plane[4 * static_cast<std::size_t>(t)];
      ++m.stats.triangles_setup;
      const int n = internal::setup_face(f, vc.get(loc[0]), vc.get(loc[1]), vc.get(loc[2]), plane,
                                         dcam[flist[k]], m.tri_face[t], m.batch.data() + nbatch);
      nbatch += static_cast<std::size_t>(n);
      m.stats.triangles_rasterized += static_cast<std::size_t>(n);
      if (nbatch + internal::kMaxClipTriangles > m.batch.size()) m.batch.resize(2 * m.batch.size());
    }
  }
  }
  // Band by band: draw the triangles that reach the band, then resolve it while it is in cache.
  const int band = m.zbuffer.band_rows();
  for (int y0 = 0; y0 < f.height; y0 += band) {
    m.zbuffer.set_band(y0, std::min(band, f.height - y0));
    internal::rasterize_batch(m.isa, m.batch.data(), nbatch, m.zbuffer.target());
    internal::resolve_band(m.isa, m.zbuffer, f, m.tables, out);
  }
  out.valid = true;
  return ProjectionStatus::kOk;
}

}  // namespace cfrp::mapping
