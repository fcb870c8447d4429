// The daemon's thermography mode (issue 8, acceptance 5; docs/thermography.md "Through the
// daemon"): the [thermo] section of the config and ThermoStation, which runs a ThermoScanRunner
// (daemon/thermo_scan.h) on a thread of its own for the service's commands:
//
//   START_SCAN part   (a [[part]] with `thermography = "<part type>"`) → a defect scan of that
//                     part type: its reference library is loaded, a store scan opened;
//                     with `thermo_reference = true` on the part: a reference recording instead
//   THERMO_IN_POSITION viewpoint → flash, IR sequence, validation, PPT, segmentation, comparison,
//                     defects (mm² on the mesh) published on cfrp/defects and stored; in
//                     reference mode the view's phase is kept with the viewpoint's pose
//   STOP_SCAN         → the scan is closed done with its summary and its report (the last
//                     accepted result of each viewpoint: defects.json and a top-view picture
//                     with the defects on the mesh, in report_dir/<scan id>/); in reference
//                     mode the views
//                     recorded are written as a new version of the part type's library
//
// Poses: T_part_camera of a viewpoint comes from [[thermo.viewpoint]] (the robot program's
// static viewpoints); without one a defect scan uses the reference's pose, and a reference
// cannot be recorded (rejected: no pose).
//
// A sequence that is rejected (too short, wrong size, a dropped frame, no flash, ...) is
// counted by reason (status topic: dropped "thermo_<reason>"), logged with its reason and
// stored as the viewpoint's result; the scan and the daemon go on.
//
// Threading: the control thread calls start/in_position/stop/status (never blocking: commands
// are queued; a sequence takes N frame periods); one station thread runs them in order. While
// active() the station is the only user of the store (the service refuses other scans and
// store commands), its own IR camera and its own flash controller connection.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "daemon/publisher.h"
#include "daemon/thermo_scan.h"
#include "drivers/camera.h"
#include "drivers/illumination.h"
#include "geometry/camera.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "store/scan_store.h"

namespace cfrp::config {
class Table;
}

namespace cfrp::daemon {

// The IR camera's defaults: 640 × 512 Mono16 at 60 Hz (the simulated IR cell's).
drivers::CameraConfig default_ir_camera_config();

// [thermo] (docs/config.md "[thermo]").
struct ThermoModeConfig {
  // [thermo.camera]: the IR camera (same keys as [camera]).
  drivers::CameraConfig camera = default_ir_camera_config();
  geometry::CameraIntrinsics intrinsics;  // [thermo.intrinsics] fx_px … (size: the camera's)
  ThermoScanConfig scan;                  // sequence, PPT, [thermo.phase|segmentation|comparison]
  std::map<std::uint32_t, geometry::Pose3> viewpoints;  // [[thermo.viewpoint]] T_part_camera
  // [thermo.T_flange_camera], the IR camera's hand-eye: when set, the daemon takes each
  // viewpoint's IR camera pose from the robot's pose stream at "in position",
  // T_part_camera = T_base_part⁻¹ · T_base_flange · T_flange_camera, instead of the configured
  // viewpoints; a robot pose older than max_pose_age_s refuses the command.
  std::optional<geometry::Pose3> T_flange_camera;
  double max_pose_age_s = 0.5;
  // Where a defect scan's report goes (<report_dir>/<scan id>/defects.json, defects_top.png;
  // thermo/defect_report.h): [service] report_dir. Empty: none.
  std::filesystem::path report_dir;
};

// Reads [thermo] except its [thermo.camera] (read like [camera] by the caller, first); records
// every problem in `t` (cross-checks with the camera included).
void read_thermo_config(const config::Table& t, ThermoModeConfig& c);

struct ThermoStationStatus {
  bool active = false;     // a scan or reference recording is open
  bool reference = false;  // reference mode
  std::string scan_id;     // "scan-<id>" (defect scan) or "thermo-reference:<type>"
  std::string part;
  // sequences: THERMO_IN_POSITION carried out since the station started (messages say
  // "(sequence k)"); accepted: of them, accepted.
  std::uint64_t sequences = 0, accepted = 0, defects = 0, publish_failures = 0;
  std::map<std::string, std::uint64_t> rejected;  // since the station started, by reason
  // Viewpoints whose processing has ended (accepted or not), and the outcome of the last one.
  std::uint64_t views_completed = 0;
  bool last_view_accepted = false;
  std::uint32_t last_view_defects = 0;
  double last_view_area_mm2 = 0;
  std::string message;                            // the last event (with the reason of a rejection)
  std::uint64_t events = 0;                       // +1 per message
  bool camera_connected = false;                  // the IR camera is open and streaming
  std::string camera_error;  // why it is not open (last attempt), "" when it is
};

class ThermoStation {
 public:
  using LogFn = std::function<void(bool error, const std::string& message)>;
  // Takes the IR camera and the flash controller (started here); publisher and store are
  // borrowed and must outlive the station. Throws std::invalid_argument for a bad config.
  ThermoStation(const ThermoModeConfig& config, std::unique_ptr<drivers::Camera> camera,
                std::unique_ptr<drivers::IlluminationController> flash, Publisher& publisher,
                store::ScanStore& store, LogFn log = {});
  ~ThermoStation();  // ends an open scan (done) and joins the thread
  ThermoStation(const ThermoStation&) = delete;
  ThermoStation& operator=(const ThermoStation&) = delete;

  // True from start() until the queued stop() has been carried out.
  bool active() const;
  // Queues a scan of `part_name` (mesh borrowed through the shared_ptr). False (with the reason
  // in *why) when one is open already.
  bool start(const std::string& part_name, const std::string& part_type, bool reference,
             std::shared_ptr<const geometry::TriangleMesh> mesh, const store::ScanInfo& info,
             std::string* why = nullptr);
  // Queues one viewpoint; false when no scan is open. `T_part_camera`: the IR camera pose of
  // this view (from the robot); none: the configured viewpoint's (or the reference's).
  bool in_position(std::uint32_t viewpoint,
                   std::optional<geometry::Pose3> T_part_camera = std::nullopt);
  // Queues the end of the scan; false when none is open.
  bool stop();
  ThermoStationStatus status() const;
  // Blocks until every queued command has been carried out (tests, shutdown).
  void drain();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::daemon
