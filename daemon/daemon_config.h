// The daemon's configuration: one TOML file (docs/config.md is the full reference), read into
// the config structs of every module it drives. Strict like every file of the project
// (docs/config-format.md): unknown keys, wrong types, out-of-range values and inconsistent
// settings are all reported at once in one config::ConfigError with file:line:col.
//
// Reload (SIGHUP): the daemon parses and validates the new file completely off the real-time
// path; on any error it keeps the old config. changed_sections() names the top-level tables that
// differ, so only those subsystems restart.
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "daemon/dds_bus.h"
#include "daemon/pipeline.h"
#include "daemon/plc_handshake.h"
#include "daemon/synchronizer.h"
#include "daemon/thermo_station.h"
#include "drivers/camera.h"
#include "drivers/illumination.h"
#include "drivers/illumination_can.h"
#include "drivers/illumination_modbus.h"
#include "drivers/pose_udp.h"
#include "geometry/camera.h"
#include "geometry/pose.h"
#include "mapping/fibre_mapping.h"
#include "mapping/fusion_map.h"
#include "mapping/registration.h"
#include "store/scan_store.h"

namespace cfrp::daemon {

// A part the cell scans: mesh (file, or a procedural part of the simulator) and its pose.
struct PartConfig {
  std::string name;
  std::filesystem::path mesh;          // STL/PLY/OBJ
  std::string procedural;              // "three_hills" | "spherical_bump" | "complex_part"
  double unit_scale = 0.001;           // mesh units → m ("mm" default)
  geometry::Pose3 T_base_part = geometry::Pose3::Identity();
  std::filesystem::path nominal_field; // optional, for deviation reports
  // Thermography (docs/thermography.md): START_SCAN of this part runs a thermography scan of
  // this part type ("" = a fibre scan); thermo_reference: records its reference library instead.
  std::string thermo_part_type;
  bool thermo_reference = false;
};

enum class IlluminationTransport { kNone, kModbus, kCan };

struct DaemonConfig {
  // [service]
  std::string cell = "cell";
  std::string log_level = "info";  // trace | debug | info | warn | error
  std::filesystem::path store_path = "/var/lib/cfrp-inspect/scans.db";
  std::filesystem::path report_dir = "/var/lib/cfrp-inspect/reports";
  store::Durability durability = store::Durability::kProcessCrash;
  double status_period_s = 1.0;

  // [sensor]
  std::filesystem::path sensor_file;         // nominal camera + LED ring (sensor.toml format)
  std::filesystem::path sensor_calibration;  // optional (calib/sensor_calibration.h)
  geometry::Pose3 T_flange_camera = geometry::Pose3::Identity();
  // Optional cell calibration file (calib/calibration_file.h, written by `cfrp-inspect calib
  // hand-eye|auto`): loaded and validated with the config; its [T_flange_camera] (required in it)
  // is T_flange_camera above, its [camera] (if present) replaces the sensor file's intrinsics.
  std::filesystem::path cell_calibration;
  std::optional<geometry::CameraIntrinsics> camera_intrinsics;  // from cell_calibration

  // [[part]]
  std::vector<PartConfig> parts;

  // [camera]. The receive threads run SCHED_FIFO 10 by default: Aravis stamps a frame's arrival
  // in user space, so scheduling delay on a busy cell PC would otherwise shift every exposure
  // time the synchronizer infers (its clock model takes the smallest delay seen as transport).
  drivers::CameraConfig camera = [] {
    drivers::CameraConfig c;
    c.stream_thread_priority = 10;
    return c;
  }();
  drivers::UdpPoseSourceConfig pose;        // [pose]
  IlluminationTransport illumination = IlluminationTransport::kNone;  // [illumination]
  drivers::ModbusConfig modbus;
  std::string can_interface = "can0";       // transport = "can": the SocketCAN interface
  drivers::CanConfig can;
  drivers::LedSequence leds;
  SynchronizerConfig sync;                  // [sync]
  mapping::RegistrationConfig registration; // [registration]
  // [registration] grid_step_px: 1…4, or 0 (the default): the coarsest step the fusion voxel
  // allows at the sensor's stand-off (mapping::grid_step_for_voxel), resolved with the sensor
  // model when a scan starts (registration_for_scan()).
  int grid_step_px = 0;
  mapping::FibreEstimationConfig estimation;// [estimation]
  mapping::SurfaceFilterConfig filter;      // [filters]
  mapping::FusionMapConfig fusion;          // [fusion]
  PipelineConfig pipeline;                  // [pipeline]
  DdsConfig dds;                            // [dds]
  PlcConfig plc;                            // [plc] (Modbus TCP handshake; daemon/plc_handshake.h)
  std::optional<ThermoModeConfig> thermo;   // [thermo] (thermography mode; daemon/thermo_station.h)

  std::string text;  // the file as read (stored with every scan)
  const PartConfig* find_part(std::string_view name) const;
};

// Throws config::ConfigError listing every problem.
DaemonConfig load_daemon_config(const std::filesystem::path& path);
// From text; relative paths stay relative (load_daemon_config resolves them against the file's
// directory).
DaemonConfig parse_daemon_config(std::string_view toml, std::string name = "<string>");

// Top-level tables whose content differs between two config texts ("camera", "dds", …).
std::vector<std::string> changed_sections(const DaemonConfig& a, const DaemonConfig& b);

// The registration of a scan: c.registration with its grid step resolved (c.grid_step_px, or
// for 0 the coarsest step c.fusion's voxel allows for a camera of focal length fx_px at the
// sensor's stand-off).
mapping::RegistrationConfig registration_for_scan(const DaemonConfig& c, double standoff_m, double fx_px);

}  // namespace cfrp::daemon
