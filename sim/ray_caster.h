// Embree scene of one mesh, used by the simulator to render and plan. Deliberately independent of
// mapping/'s SurfaceProjector: the simulator must not share code paths with what it tests.
//
// Back-face culling is off in Debian's Embree build; hits are returned with the geometric normal
// so callers reject back faces themselves where they need to.
//
// Thread-safe after construction: intersect()/occluded() may run concurrently.
#pragma once

#include <Eigen/Core>
#include <memory>

#include "geometry/mesh.h"

namespace cfrp::sim {

struct RayHit {
  int face = -1;      // triangle id, -1: no hit
  float t = 0;        // distance along the (unit) direction, m
  float u = 0, v = 0; // barycentrics of vertices 1 and 2
};

class RayCaster {
 public:
  // `mesh` is borrowed and must outlive the caster.
  explicit RayCaster(const geometry::TriangleMesh& mesh);
  ~RayCaster();
  RayCaster(const RayCaster&) = delete;
  RayCaster& operator=(const RayCaster&) = delete;

  const geometry::TriangleMesh& mesh() const { return mesh_; }

  RayHit intersect(const Eigen::Vector3f& origin, const Eigen::Vector3f& direction,
                   float t_near = 0.0f, float t_far = 1e30f) const;
  // Eight rays from one origin (coherent primary rays); `valid[i]` false skips ray i.
  void intersect8(const Eigen::Vector3f& origin, const Eigen::Vector3f* directions,
                  const bool* valid, RayHit* hits) const;
  bool occluded(const Eigen::Vector3f& origin, const Eigen::Vector3f& direction, float t_near,
                float t_far) const;
  // Eight shadow rays as one packet (each with its own origin and segment [t_near, t_far]);
  // `valid[i]` false skips ray i, which is then reported as not occluded.
  void occluded8(const Eigen::Vector3f* origins, const Eigen::Vector3f* directions,
                 const float* t_near, const float* t_far, const bool* valid,
                 bool* occluded) const;

 private:
  struct Impl;
  const geometry::TriangleMesh& mesh_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::sim
