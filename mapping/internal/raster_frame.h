// Private to mapping/: per-frame camera constants and the per-triangle setup (back-face test
// is the caller's; this does near-plane / guard-band clipping, snapping to fixed point,
// orientation and the inverse-depth plane). Shared by RasterProjector and the baselines.
// Double precision throughout; deterministic, so a vertex shared by two triangles snaps to the
// same fixed-point position and a clipped shared edge yields the same clip vertex.
#pragma once

#include <cstddef>
#include <cstdint>

#include "geometry/camera.h"
#include "geometry/pose.h"
#include "mapping/internal/raster_setup.h"

namespace cfrp::mapping::internal {

struct CameraFrame {
  double R[3][3];  // R_part_camera (columns = camera axes in the part frame)
  double t[3];     // camera centre in the part frame
  double fx, fy, cx, cy;
  double inv_fx, inv_fy;  // 1 / fx, 1 / fy (per-face setup multiplies instead of dividing)
  int width, height;
  double near;
  ResolveFrame resolve;
  VertexTransform vt;  // the same constants for the SIMD vertex transforms

  void init(const geometry::CameraIntrinsics& k, const geometry::Pose3& T_part_camera,
            double near_m);

  // Part-frame point → camera frame, projected and snapped.
  void transform(const float* p_part, CamVertex& out) const {
    const double d0 = p_part[0] - t[0], d1 = p_part[1] - t[1], d2 = p_part[2] - t[2];
    out.p[0] = R[0][0] * d0 + R[1][0] * d1 + R[2][0] * d2;
    out.p[1] = R[0][1] * d0 + R[1][1] * d1 + R[2][1] * d2;
    out.p[2] = R[0][2] * d0 + R[1][2] * d1 + R[2][2] * d2;
    snap(out);
  }
  void snap(CamVertex& v) const;

  // d_cam of a part-frame plane n · p = d: the plane is n_cam · p_cam = d_cam; the face is
  // front-facing (camera on its outer side) iff d_cam < 0.
  double plane_offset(const double* plane) const {
    return plane[3] - (plane[0] * t[0] + plane[1] * t[1] + plane[2] * t[2]);
  }
};

// The reference pixel of a face's screen triangle `t` (its first vertex, rounded and clamped
// into the image): the inverse-depth plane and the barycentric constants are written around it.
void reference_pixel(const CameraFrame& f, const RasterTriangle& t, double& uc, double& vc);

// Sets up a front-facing triangle (d_cam < 0) with camera-space vertices a, b, c (mesh order)
// and part-frame plane `plane` = (n, d); writes 0..kMaxClipTriangles triangles to `out` and
// returns how many.
int setup_triangle(const CameraFrame& f, const CamVertex& a, const CamVertex& b,
                   const CamVertex& c, const double* plane, double d_cam, std::int32_t id,
                   RasterTriangle* out);

}  // namespace cfrp::mapping::internal
