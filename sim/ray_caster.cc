#include "sim/ray_caster.h"

#include <embree3/rtcore.h>

#include <stdexcept>
#include <string>

namespace cfrp::sim {

struct RayCaster::Impl {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  ~Impl() {
    if (scene) rtcReleaseScene(scene);
    if (device) rtcReleaseDevice(device);
  }
};

RayCaster::RayCaster(const geometry::TriangleMesh& mesh) : mesh_(mesh), impl_(new Impl) {
  impl_->device = rtcNewDevice("threads=1");
  if (!impl_->device) throw std::runtime_error("Embree: cannot create device");
  impl_->scene = rtcNewScene(impl_->device);
  rtcSetSceneBuildQuality(impl_->scene, RTC_BUILD_QUALITY_HIGH);
  RTCGeometry geom = rtcNewGeometry(impl_->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0,
                                                        RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                        mesh.num_vertices()));
  auto* f = static_cast<unsigned*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0,
                                                           RTC_FORMAT_UINT3, 3 * sizeof(unsigned),
                                                           mesh.num_faces()));
  if (!v || !f) throw std::runtime_error("Embree: cannot allocate geometry buffers");
  for (std::size_t i = 0; i < mesh.num_vertices(); ++i) {
    for (int k = 0; k < 3; ++k) v[3 * i + k] = mesh.vertices()[i][k];
  }
  for (std::size_t i = 0; i < mesh.num_faces(); ++i) {
    for (int k = 0; k < 3; ++k) f[3 * i + k] = static_cast<unsigned>(mesh.faces()[i][k]);
  }
  rtcCommitGeometry(geom);
  rtcAttachGeometry(impl_->scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(impl_->scene);
  if (rtcGetDeviceError(impl_->device) != RTC_ERROR_NONE) {
    throw std::runtime_error("Embree: scene build failed");
  }
}

RayCaster::~RayCaster() = default;

RayHit RayCaster::intersect(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float t_near,
                            float t_far) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  rh.ray.org_x = o.x();
  rh.ray.org_y = o.y();
  rh.ray.org_z = o.z();
  rh.ray.dir_x = d.x();
  rh.ray.dir_y = d.y();
  rh.ray.dir_z = d.z();
  rh.ray.tnear = t_near;
  rh.ray.tfar = t_far;
  rh.ray.mask = 0xFFFFFFFFu;
  rh.ray.time = 0;
  rh.ray.flags = 0;
  rh.ray.id = 0;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(impl_->scene, &ctx, &rh);
  RayHit hit;
  if (rh.hit.geomID != RTC_INVALID_GEOMETRY_ID) {
    hit.face = static_cast<int>(rh.hit.primID);
    hit.t = rh.ray.tfar;
    hit.u = rh.hit.u;
    hit.v = rh.hit.v;
  }
  return hit;
}

void RayCaster::intersect8(const Eigen::Vector3f& o, const Eigen::Vector3f* dirs,
                           const bool* valid, RayHit* hits) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
  alignas(32) RTCRayHit8 rh;
  alignas(32) int valid8[8];
  for (int i = 0; i < 8; ++i) {
    valid8[i] = valid[i] ? -1 : 0;
    rh.ray.org_x[i] = o.x();
    rh.ray.org_y[i] = o.y();
    rh.ray.org_z[i] = o.z();
    rh.ray.dir_x[i] = dirs[i].x();
    rh.ray.dir_y[i] = dirs[i].y();
    rh.ray.dir_z[i] = dirs[i].z();
    rh.ray.tnear[i] = 0.0f;
    rh.ray.tfar[i] = 1e30f;
    rh.ray.mask[i] = 0xFFFFFFFFu;
    rh.ray.time[i] = 0;
    rh.ray.flags[i] = 0;
    rh.ray.id[i] = static_cast<unsigned>(i);
    rh.hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
    rh.hit.primID[i] = RTC_INVALID_GEOMETRY_ID;
  }
  rtcIntersect8(valid8, impl_->scene, &ctx, &rh);
  for (int i = 0; i < 8; ++i) {
    hits[i] = RayHit{};
    if (valid[i] && rh.hit.geomID[i] != RTC_INVALID_GEOMETRY_ID) {
      hits[i].face = static_cast<int>(rh.hit.primID[i]);
      hits[i].t = rh.ray.tfar[i];
      hits[i].u = rh.hit.u[i];
      hits[i].v = rh.hit.v[i];
    }
  }
}

bool RayCaster::occluded(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float t_near,
                         float t_far) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRay ray;
  ray.org_x = o.x();
  ray.org_y = o.y();
  ray.org_z = o.z();
  ray.dir_x = d.x();
  ray.dir_y = d.y();
  ray.dir_z = d.z();
  ray.tnear = t_near;
  ray.tfar = t_far;
  ray.mask = 0xFFFFFFFFu;
  ray.time = 0;
  ray.flags = 0;
  ray.id = 0;
  rtcOccluded1(impl_->scene, &ctx, &ray);
  return ray.tfar < 0.0f;  // Embree sets tfar = -inf on occlusion
}

void RayCaster::occluded8(const Eigen::Vector3f* origins, const Eigen::Vector3f* dirs,
                          const float* t_near, const float* t_far, const bool* valid,
                          bool* occluded) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  alignas(32) RTCRay8 ray;
  alignas(32) int valid8[8];
  bool any = false;
  for (int i = 0; i < 8; ++i) {
    valid8[i] = valid[i] ? -1 : 0;
    any = any || valid[i];
    ray.org_x[i] = origins[i].x();
    ray.org_y[i] = origins[i].y();
    ray.org_z[i] = origins[i].z();
    ray.dir_x[i] = dirs[i].x();
    ray.dir_y[i] = dirs[i].y();
    ray.dir_z[i] = dirs[i].z();
    ray.tnear[i] = t_near[i];
    ray.tfar[i] = t_far[i];
    ray.mask[i] = 0xFFFFFFFFu;
    ray.time[i] = 0;
    ray.flags[i] = 0;
    ray.id[i] = static_cast<unsigned>(i);
  }
  if (any) rtcOccluded8(valid8, impl_->scene, &ctx, &ray);
  for (int i = 0; i < 8; ++i) occluded[i] = any && valid[i] && ray.tfar[i] < 0.0f;
}

}  // namespace cfrp::sim
