// Thermography scan runner (issue 8, acceptance 5; docs/thermography.md "Daemon").
//
// Per viewpoint, when the PLC/robot reports "in position": fire the flash through the
// IlluminationController, record the IR sequence from a drivers::Camera, validate it, compute the
// PPT phase (streamed, nothing of the sequence is kept), segment the glue, compare with the
// reference library's view of a defect-free part, measure the defect regions on the mesh, publish
// them (Publisher::publish_defect → DDS cfrp/defects) and store them with the scan.
//
// Recording: frames already queued when the flash is fired are dropped; the flash frame is the
// first frame whose mean (every 8th pixel of every 8th row) rises by more than
// `flash_min_rise_counts` over the previous frame's; the PPT takes the N = ppt.num_frames frames
// after it. A sequence is rejected — with a reason, counted per kind, and nothing else stops —
// when:
//   kFlashFailed   the controller did not accept the flash command
//   kNoFlash       no flash frame within `max_frames_before_flash` frames
//   kWrongSize     a frame is not width × height Mono16 (or Mono12)
//   kDroppedFrame  the camera's frame id skips (a frame lost in the middle of the sequence)
//   kTooShort      no frame for `frame_timeout_s` before N frames after the flash were recorded
//   kNoReference   the reference library has no view for this part type and viewpoint
//   kProcessing    the pose or geometry was refused (projector status in the reason)
//
// Reference library: per part type and viewpoint, the defect-free phase image (CV_32FC1), its
// reflected-heat index and time-gate images, and the camera pose in the part frame, stored in the scan store as a scan of part_name
// "thermo-reference:<part type>" in state done, one brick per viewpoint (key = viewpoint; binary,
// versioned: see thermo_scan.cc). A new version of a part type's library is a new scan; the
// newest done one is read.
//
// Defect scans: begin() creates a store scan (state scanning); every viewpoint's result (defects
// or rejection) is one brick (key = viewpoint, JSON); finish() closes it done with a summary JSON
// (defects, views, rejections by reason).
//
// The daemon drives a runner through ThermoStation (daemon/thermo_station.h: its own thread,
// commands START_SCAN / THERMO_IN_POSITION / STOP_SCAN).
//
// Threading: thread-compatible; one control thread runs a scan. in_position blocks for the
// sequence (N frame periods plus the wait for the flash).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "daemon/publisher.h"
#include "drivers/camera.h"
#include "drivers/illumination.h"
#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "store/scan_store.h"
#include "thermo/defects.h"
#include "thermo/gated_comparison.h"
#include "thermo/heat_index.h"
#include "thermo/ppt.h"
#include "thermo/segmentation.h"

namespace cfrp::daemon {

struct ThermoScanConfig {
  int width = 640, height = 512;  // expected IR frames
  thermo::PptConfig ppt;          // N, Δt, frequency (first_frame is ignored: the flash decides)
  double flash_duration_s = 0.003;
  double flash_min_rise_counts = 100;
  int max_frames_before_flash = 300;
  double frame_timeout_s = 0.5;
  thermo::PhaseImageConfig phase;
  thermo::GlueSegmentationConfig segmentation;
  thermo::ComparisonConfig comparison;
  // Which comparison runs (thermo/gated_comparison.h): the gated one compares the gates that end
  // within the N frames and needs the reference's images of the same gates; a view whose
  // reference has other gates or none (a library recorded before them) runs the phase
  // comparison (ThermoViewResult::comparison and the view's brick say which ran).
  thermo::ComparisonMethod method = thermo::ComparisonMethod::kGated;
  thermo::GateSpec gates;
  thermo::GatedComparisonConfig gated;
  std::string projector = "raster";  // SurfaceProjector backend of the view geometry
  std::vector<std::string> validate() const;
};

enum class ThermoReject {
  kNone,
  kFlashFailed,
  kNoFlash,
  kWrongSize,
  kDroppedFrame,
  kTooShort,
  kNoReference,
  kProcessing
};
const char* to_string(ThermoReject reason);  // "flash_failed", "no_flash", ...

struct ThermoReference {
  geometry::Pose3 T_part_camera = geometry::Pose3::Identity();
  cv::Mat phase;       // CV_32FC1, rad
  cv::Mat heat_index;  // CV_32FC1 (thermo/heat_index.h); empty in a library recorded before it
                       // (version-1 bricks): the comparison then skips the heat test
  // The time gates (HeatIndexAccumulator::set_gates) and their images (CV_32FC1); empty in a
  // library recorded before them (bricks of version < 3): its views run the phase comparison.
  std::vector<thermo::TimeGate> gate_frames;
  std::vector<cv::Mat> gates;
};
using ThermoReferenceViews = std::map<std::uint32_t, ThermoReference>;

// Writes a new version of the library of `part_type`; returns its scan id. Throws
// store::StoreError (and std::invalid_argument for an empty phase image).
std::int64_t save_reference_library(store::ScanStore& store, const std::string& part_type,
                                    const ThermoReferenceViews& views);
// The newest done version, or nullopt. Throws store::StoreError for a brick it cannot decode.
std::optional<ThermoReferenceViews> load_reference_library(const store::ScanStore& store,
                                                           const std::string& part_type);

struct ThermoViewResult {
  std::uint32_t viewpoint = 0;
  ThermoReject reject = ThermoReject::kNone;
  std::string reason;  // human-readable, "" when accepted
  int frames_recorded = 0;
  std::vector<thermo::DefectRegion> regions;
  std::vector<std::string> kinds;  // per region: thermo::to_string(DefectKind)
  cv::Mat phase;                   // the view's phase image (accepted sequences)
  cv::Mat heat_index;              //   and its reflected-heat index (thermo/heat_index.h)
  std::vector<cv::Mat> gates;      //   and its gate images (ThermoScanConfig::gates; those that
                                   //   end within the N frames)
  std::string comparison;          // the comparison that ran: "phase" or "gated"
  bool heat_tested = false;        // the comparison ran the heat test (the reference has an index)
  int sign_rejected = 0, heat_rejected = 0;  // regions dropped by the sign and heat tests
  double processing_ms = 0;        // segmentation + comparison + areas
  bool accepted() const { return reject == ThermoReject::kNone; }
};

class ThermoScanRunner {
 public:
  // All references are borrowed and must outlive the runner. `ir_camera`: the IR camera's model
  // (phase images in its undistorted image). Throws std::invalid_argument for a bad config.
  ThermoScanRunner(const ThermoScanConfig& config, drivers::Camera& camera,
                   drivers::IlluminationController& illumination,
                   const geometry::TriangleMesh& mesh, const geometry::PinholeCamera& ir_camera,
                   Publisher& publisher, store::ScanStore& store);
  ~ThermoScanRunner();

  // Starts a defect scan of a part of `part_type` (loads its reference library, creates the
  // store scan) and returns the store scan id; `scan_id` names the scan on DDS ("" = "scan-<store
  // id>"). Throws store::StoreError.
  std::int64_t begin(const std::string& scan_id, const std::string& part_type,
                     const store::ScanInfo& info);
  // One viewpoint: flash, record, validate, process, publish, store. Never throws.
  ThermoViewResult in_position(std::uint32_t viewpoint,
                               std::optional<geometry::Pose3> T_part_camera = std::nullopt);
  // Ends the scan (store: done, summary JSON). Returns the summary.
  std::string finish();

  // Reference mode: records viewpoint `viewpoint` of a defect-free part (flash, record,
  // validate, PPT) and keeps its phase with `T_part_camera`; save_references() writes them as a
  // new library version of `part_type`.
  ThermoViewResult record_reference(std::uint32_t viewpoint, const geometry::Pose3& T_part_camera);
  std::int64_t save_references(const std::string& part_type);

  // Rejected sequences by reason (since construction).
  std::map<std::string, std::uint64_t> rejections() const;
  std::uint64_t defects_published() const;
  std::uint64_t publish_failures() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::daemon
