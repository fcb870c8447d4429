#include "mapping/embree_projector.h"

#include <embree3/rtcore.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "mapping/internal/raster_common.h"
#include "geometry/validation.h"

namespace cfrp::mapping {
namespace {

// Rejects hits on back faces: the ray runs along the outward geometric normal
// Ng = (v1 - v0) × (v2 - v0) of a face seen from inside.
void backface_filter(const RTCFilterFunctionNArguments* args) {
  int* valid = args->valid;
  for (unsigned i = 0; i < args->N; ++i) {
    if (valid[i] != -1) continue;
    const float dx = RTCRayN_dir_x(args->ray, args->N, i);
    const float dy = RTCRayN_dir_y(args->ray, args->N, i);
    const float dz = RTCRayN_dir_z(args->ray, args->N, i);
    const float nx = RTCHitN_Ng_x(args->hit, args->N, i);
    const float ny = RTCHitN_Ng_y(args->hit, args->N, i);
    const float nz = RTCHitN_Ng_z(args->hit, args->N, i);
    if (!(dx * nx + dy * ny + dz * nz < 0.0f)) valid[i] = 0;
  }
}

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();
constexpr float kInf = std::numeric_limits<float>::infinity();

}  // namespace

std::vector<std::string> EmbreeProjectorConfig::validate() const {
  std::vector<std::string> errors;
  if (!(std::isfinite(near_m) && near_m > 0)) {
    errors.push_back("near_m must be finite and > 0 (got " + std::to_string(near_m) + ")");
  }
  if (packet_size != 0 && packet_size != 8 && packet_size != 16) {
    errors.push_back("packet_size must be 0 (auto), 8 or 16 (got " + std::to_string(packet_size) +
                     ")");
  }
  return errors;
}

struct EmbreeProjector::Impl {
  EmbreeProjectorConfig config;
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  int packet = 1;
  double preprocessing_ms = 0;
  std::vector<float> vertex_normals;  // 9 per face
  internal::CameraFrame frame;
  alignas(64) RTCRayHit16 rh16;
  alignas(64) RTCRayHit8 rh8;

  ~Impl() {
    if (scene) rtcReleaseScene(scene);
    if (device) rtcReleaseDevice(device);
  }

  // Writes pixel i from a finished ray (t = tfar, primID, u, v).
  void write(ProjectionBuffers& out, std::size_t i, bool hit, unsigned prim, float t, float u,
             float v, const double* org, const double* dir) const {
    if (!hit) {
      out.triangle_id[i] = -1;
      out.depth_m[i] = kInf;
      if (out.mode != ProjectionMode::kDepthOnly) {
        out.point_x[i] = out.point_y[i] = out.point_z[i] = kNan;
        out.bary1[i] = out.bary2[i] = kNan;
      }
      if (out.mode == ProjectionMode::kSurfaceWithNormals) {
        out.normal_x[i] = out.normal_y[i] = out.normal_z[i] = kNan;
      }
      return;
    }
    out.triangle_id[i] = static_cast<std::int32_t>(prim);
    out.depth_m[i] = t;  // |dir_camera.z| = 1: t is camera Z
    if (out.mode == ProjectionMode::kDepthOnly) return;
    out.point_x[i] = static_cast<float>(org[0] + t * dir[0]);
    out.point_y[i] = static_cast<float>(org[1] + t * dir[1]);
    out.point_z[i] = static_cast<float>(org[2] + t * dir[2]);
    out.bary1[i] = u;
    out.bary2[i] = v;
    if (out.mode == ProjectionMode::kSurfaceWithNormals) {
      const float* n = &vertex_normals[9 * static_cast<std::size_t>(prim)];
      const float b0 = 1.0f - u - v;
      float r[3];
      for (int k = 0; k < 3; ++k) r[k] = b0 * n[k] + u * n[3 + k] + v * n[6 + k];
      const float len = std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
      out.normal_x[i] = r[0] / len;
      out.normal_y[i] = r[1] / len;
      out.normal_z[i] = r[2] / len;
    }
  }

  void ray_dir(int px, int py, double* dir) const {
    const double x = (px - frame.cx) / frame.fx, y = (py - frame.cy) / frame.fy;
    for (int k = 0; k < 3; ++k) dir[k] = frame.R[k][0] * x + frame.R[k][1] * y + frame.R[k][2];
  }

  template <int N, class RH>
  void cast_packets(RH& rh, int tw, int th, void (*intersect)(const int*, RTCScene,
                                                              RTCIntersectContext*, RH*),
                    ProjectionBuffers& out) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    const int W = frame.width, H = frame.height;
    const double org[3] = {static_cast<float>(frame.t[0]), static_cast<float>(frame.t[1]),
                           static_cast<float>(frame.t[2])};
    alignas(64) int valid[N];  // Embree requires N×4-byte alignment of the mask
    double dirs[N][3];
    int pxs[N], pys[N];
    for (int ty = 0; ty < H; ty += 8) {
      for (int tx = 0; tx < W; tx += 8) {
        for (int sy = 0; sy < 8; sy += th) {
          for (int sx = 0; sx < 8; sx += tw) {
            bool any = false;
            for (int j = 0; j < N; ++j) {
              const int px = tx + sx + j % tw, py = ty + sy + j / tw;
              pxs[j] = px;
              pys[j] = py;
              const bool in = px < W && py < H;
              valid[j] = in ? -1 : 0;
              any |= in;
              ray_dir(px, py, dirs[j]);
              rh.ray.org_x[j] = static_cast<float>(org[0]);
              rh.ray.org_y[j] = static_cast<float>(org[1]);
              rh.ray.org_z[j] = static_cast<float>(org[2]);
              rh.ray.dir_x[j] = static_cast<float>(dirs[j][0]);
              rh.ray.dir_y[j] = static_cast<float>(dirs[j][1]);
              rh.ray.dir_z[j] = static_cast<float>(dirs[j][2]);
              rh.ray.tnear[j] = static_cast<float>(frame.near);
              rh.ray.tfar[j] = kInf;
              rh.ray.time[j] = 0;
              rh.ray.mask[j] = 0xFFFFFFFFu;
              rh.ray.id[j] = static_cast<unsigned>(j);
              rh.ray.flags[j] = 0;
              rh.hit.geomID[j] = RTC_INVALID_GEOMETRY_ID;
              rh.hit.primID[j] = RTC_INVALID_GEOMETRY_ID;
              rh.hit.instID[0][j] = RTC_INVALID_GEOMETRY_ID;
            }
            if (!any) continue;
            intersect(valid, scene, &ctx, &rh);
            for (int j = 0; j < N; ++j) {
              if (!valid[j]) continue;
              const double dir[3] = {rh.ray.dir_x[j], rh.ray.dir_y[j], rh.ray.dir_z[j]};
              write(out, static_cast<std::size_t>(pys[j]) * W + pxs[j],
                    rh.hit.geomID[j] != RTC_INVALID_GEOMETRY_ID, rh.hit.primID[j],
                    rh.ray.tfar[j], rh.hit.u[j], rh.hit.v[j], org, dir);
            }
          }
        }
      }
    }
  }

  void cast_single(ProjectionBuffers& out) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    const int W = frame.width, H = frame.height;
    const double org[3] = {static_cast<float>(frame.t[0]), static_cast<float>(frame.t[1]),
                           static_cast<float>(frame.t[2])};
    RTCRayHit rh;
    for (int py = 0; py < H; ++py) {
      for (int px = 0; px < W; ++px) {
        double d[3];
        ray_dir(px, py, d);
        rh.ray.org_x = static_cast<float>(org[0]);
        rh.ray.org_y = static_cast<float>(org[1]);
        rh.ray.org_z = static_cast<float>(org[2]);
        rh.ray.dir_x = static_cast<float>(d[0]);
        rh.ray.dir_y = static_cast<float>(d[1]);
        rh.ray.dir_z = static_cast<float>(d[2]);
        rh.ray.tnear = static_cast<float>(frame.near);
        rh.ray.tfar = kInf;
        rh.ray.time = 0;
        rh.ray.mask = 0xFFFFFFFFu;
        rh.ray.id = 0;
        rh.ray.flags = 0;
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        rtcIntersect1(scene, &ctx, &rh);
        const double dir[3] = {rh.ray.dir_x, rh.ray.dir_y, rh.ray.dir_z};
        write(out, static_cast<std::size_t>(py) * W + px, rh.hit.geomID != RTC_INVALID_GEOMETRY_ID,
              rh.hit.primID, rh.ray.tfar, rh.hit.u, rh.hit.v, org, dir);
      }
    }
  }
};

EmbreeProjector::EmbreeProjector(const geometry::TriangleMesh& mesh,
                                 const EmbreeProjectorConfig& config)
    : impl_(std::make_unique<Impl>()) {
  geometry::throw_if_invalid(config.validate(), "EmbreeProjectorConfig");
  const auto t0 = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  m.config = config;
  m.device = rtcNewDevice("threads=1");
  if (!m.device) throw std::runtime_error("Embree: rtcNewDevice failed");
  m.scene = rtcNewScene(m.device);
  rtcSetSceneFlags(m.scene, config.robust ? RTC_SCENE_FLAG_ROBUST : RTC_SCENE_FLAG_NONE);
  rtcSetSceneBuildQuality(m.scene, RTC_BUILD_QUALITY_HIGH);
  RTCGeometry geom = rtcNewGeometry(m.device, RTC_GEOMETRY_TYPE_TRIANGLE);
  // Embree reads vertex buffers 16 bytes at a time: one spare vertex at the end.
  float* vb = static_cast<float*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float),
      mesh.num_vertices() + 1));
  unsigned* ib = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.num_faces()));
  if (!vb || !ib) {
    rtcReleaseGeometry(geom);
    throw std::runtime_error("Embree: cannot allocate geometry buffers");
  }
  for (std::size_t i = 0; i < mesh.num_vertices(); ++i) {
    for (int k = 0; k < 3; ++k) vb[3 * i + k] = mesh.vertices()[i][k];
  }
  vb[3 * mesh.num_vertices()] = vb[3 * mesh.num_vertices() + 1] =
      vb[3 * mesh.num_vertices() + 2] = 0;
  m.vertex_normals.resize(9 * mesh.num_faces());
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    for (int c = 0; c < 3; ++c) {
      const int v = mesh.faces()[f][c];
      ib[3 * f + c] = static_cast<unsigned>(v);
      for (int k = 0; k < 3; ++k) m.vertex_normals[9 * f + 3 * c + k] = mesh.corner_normals()[3 * f + c][k];
    }
  }
  rtcSetGeometryIntersectFilterFunction(geom, backface_filter);
  rtcCommitGeometry(geom);
  rtcAttachGeometry(m.scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(m.scene);
  if (rtcGetDeviceError(m.device) != RTC_ERROR_NONE) {
    throw std::runtime_error("Embree: scene build failed");
  }
  if (config.mode == EmbreeMode::kSingle) {
    m.packet = 1;
  } else if (config.packet_size != 0) {
    m.packet = config.packet_size;
  } else {
    m.packet = rtcGetDeviceProperty(m.device, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) ? 16 : 8;
  }
  m.preprocessing_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

EmbreeProjector::~EmbreeProjector() = default;

std::string EmbreeProjector::name() const {
  return impl_->config.mode == EmbreeMode::kSingle ? "embree-1" : "embree-packet";
}
double EmbreeProjector::preprocessing_ms() const { return impl_->preprocessing_ms; }
int EmbreeProjector::packet_size() const { return impl_->packet; }

ProjectionStatus EmbreeProjector::project(const geometry::PinholeCamera& camera,
                                          const geometry::Pose3& T_part_camera,
                                          ProjectionMode mode, ProjectionBuffers& out) {
  Impl& m = *impl_;
  const ProjectionStatus status =
      internal::begin_frame(camera, T_part_camera, mode, m.config.near_m, out, m.frame);
  if (status != ProjectionStatus::kOk) return status;
  if (m.packet == 16) {
    m.cast_packets<16>(m.rh16, 4, 4, rtcIntersect16, out);
  } else if (m.packet == 8) {
    m.cast_packets<8>(m.rh8, 4, 2, rtcIntersect8, out);
  } else {
    m.cast_single(out);
  }
  out.valid = true;
  return ProjectionStatus::kOk;
}

}  // namespace cfrp::mapping
