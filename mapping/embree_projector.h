// EmbreeProjector: the SurfaceProjector interface on Embree 3 ray casting — the reference the
// rasterizer is tested against, and a peer in the benchmark.
//
// One ray per pixel centre from the camera centre along r = ((u-cx)/fx, (v-cy)/fy, 1) rotated
// into the part frame, so the ray parameter t equals camera Z; t starts at near_m. Back-facing
// hits are rejected by an intersect filter (the Debian Embree is built without back-face
// culling), so the result is the closest front face, as for the rasterizer. kSingle casts
// rtcIntersect1 per pixel; kPacket casts rtcIntersect16 over 4×4 (or rtcIntersect8 over 4×2)
// packets inside 8×8 tiles with the coherent context flag.
//
// Units: metres. Threading: thread-compatible (one instance per thread; each owns its device).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "mapping/surface_projector.h"

namespace cfrp::mapping {

enum class EmbreeMode { kSingle, kPacket };

struct EmbreeProjectorConfig {
  EmbreeMode mode = EmbreeMode::kPacket;
  int packet_size = 0;            // kPacket: 8, 16, or 0 = 16 if the device has native 16-wide
  double near_m = kDefaultNearM;  // rays start at camera Z = near_m
  bool robust = false;            // RTC_SCENE_FLAG_ROBUST (watertight, slower)
  std::vector<std::string> validate() const;
};

class EmbreeProjector final : public SurfaceProjector {
 public:
  // Throws std::invalid_argument for an invalid config, std::runtime_error if Embree fails.
  explicit EmbreeProjector(const geometry::TriangleMesh& mesh,
                           const EmbreeProjectorConfig& config = {});
  ~EmbreeProjector() override;

  std::string name() const override;
  [[nodiscard]] ProjectionStatus project(const geometry::PinholeCamera& camera,
                                         const geometry::Pose3& T_part_camera,
                                         ProjectionMode mode, ProjectionBuffers& out) override;
  double preprocessing_ms() const override;
  int packet_size() const;  // rays per packet actually used (1 for kSingle)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::mapping
