#include "daemon/daemon_config.h"

#include <arpa/inet.h>

#include <fstream>
#include <sstream>

#include "calib/calibration_file.h"
#include "config/config_error.h"
#include "config/document.h"
#include "config/pose_keys.h"
#include "config/table.h"
#include "geometry/mesh.h"

namespace cfrp::daemon {
namespace {

using config::Range;
using config::Table;

void read_service(const Table& t, DaemonConfig& c) {
  t.get("cell", c.cell);
  t.check(!c.cell.empty(), "cell", "must not be empty");
  enum class Level { kTrace, kDebug, kInfo, kWarn, kError };
  Level level = Level::kInfo;
  t.get_enum("log_level", level,
             {{"trace", Level::kTrace}, {"debug", Level::kDebug}, {"info", Level::kInfo},
              {"warn", Level::kWarn}, {"error", Level::kError}});
  constexpr const char* kLevels[] = {"trace", "debug", "info", "warn", "error"};
  c.log_level = kLevels[static_cast<int>(level)];
  t.get_path("store", c.store_path);
  t.get_path("report_dir", c.report_dir);
  t.get_enum("durability", c.durability,
             {{"process-crash", store::Durability::kProcessCrash},
              {"power-loss", store::Durability::kPowerLoss}});
  t.get("status_period_s", c.status_period_s, Range::between(0.1, 10));
}

void read_sensor(const Table& t, DaemonConfig& c) {
  t.get_path("file", c.sensor_file);
  t.get_path("calibration", c.sensor_calibration);
  config::read_pose(t.table("T_flange_camera"), c.T_flange_camera);
  t.get_path("cell_calibration", c.cell_calibration);
  if (c.cell_calibration.empty()) return;
  t.check(!t.has("T_flange_camera"), "T_flange_camera",
          "give either [sensor.T_flange_camera] or cell_calibration (which supplies it), not both");
  const std::string file = c.cell_calibration.string();
  try {
    const calib::CellCalibration cal = calib::load_cell_calibration(c.cell_calibration);
    if (cal.T_flange_camera) {
      c.T_flange_camera = *cal.T_flange_camera;
    } else {
      t.report("cell_calibration", file + " has no [T_flange_camera] table (run `cfrp-inspect "
                                          "calib hand-eye` or `calib auto` first)");
    }
    c.camera_intrinsics = cal.camera;
  } catch (const std::exception& e) {
    t.report("cell_calibration", "cannot load " + file + ": " + e.what());
  }
}

void read_parts(const Table& root, DaemonConfig& c) {
  for (const Table& t : root.tables("part")) {
    PartConfig p;
    t.require("name");
    t.get("name", p.name);
    t.get_path("mesh", p.mesh);
    enum class Procedural { kNone, kThreeHills, kSphericalBump, kComplexPart };
    Procedural proc = Procedural::kNone;
    t.get_enum("procedural", proc,
               {{"three_hills", Procedural::kThreeHills},
                {"spherical_bump", Procedural::kSphericalBump},
                {"complex_part", Procedural::kComplexPart}});
    constexpr const char* kParts[] = {"", "three_hills", "spherical_bump", "complex_part"};
    p.procedural = kParts[static_cast<int>(proc)];
    t.check(p.mesh.empty() != p.procedural.empty(), "",
            "give exactly one of 'mesh' (a file) and 'procedural' (a simulator part)");
    enum class Units { kMm, kM };
    Units units = Units::kMm;
    t.get_enum("units", units, {{"mm", Units::kMm}, {"m", Units::kM}});
    p.unit_scale = units == Units::kMm ? 0.001 : 1.0;
    config::read_pose(t.table("T_base_part"), p.T_base_part);
    t.get_path("nominal_field", p.nominal_field);
    t.get("thermography", p.thermo_part_type);
    t.get("thermo_reference", p.thermo_reference);
    t.check(!p.thermo_reference || !p.thermo_part_type.empty(), "thermo_reference",
            "needs 'thermography' (the part type whose reference library it records)");
    for (const auto& q : c.parts) t.check(q.name != p.name, "name", "duplicate part name");
    c.parts.push_back(std::move(p));
  }
}

void read_camera(const Table& t, drivers::CameraConfig& c) {
  t.get("id", c.id);
  t.get("roi_x", c.roi_x, Range::at_least(0));
  t.get("roi_y", c.roi_y, Range::at_least(0));
  t.get("width", c.width, Range::between(16, 16384));
  t.get("height", c.height, Range::between(16, 16384));
  t.get_enum("pixel_format", c.format,
             {{"Mono8", drivers::PixelFormat::kMono8}, {"Mono12", drivers::PixelFormat::kMono12},
              {"Mono16", drivers::PixelFormat::kMono16}});
  double exposure_us = c.exposure_s * 1e6;
  t.get("exposure_us", exposure_us, Range::above(0));
  c.exposure_s = exposure_us * 1e-6;
  t.get_frequency("frame_rate_hz", c.frame_rate_hz, Range::above(0));
  t.get_enum("trigger", c.trigger,
             {{"free-run", drivers::TriggerMode::kFreeRun},
              {"software", drivers::TriggerMode::kSoftware},
              {"hardware", drivers::TriggerMode::kHardware}});
  t.get("hardware_trigger_line", c.hardware_trigger_line);
  t.get("stream_buffers", c.stream_buffers, Range::between(2, 1024));
  t.get("pool_buffers", c.pool_buffers, Range::between(2, 4096));
  t.get("queue_capacity", c.queue_capacity, Range::between(1, 4096));
  t.get("packet_size", c.packet_size, Range::between(0, 16384));
  t.get("packet_resend", c.packet_resend);
  t.get("stall_timeout_s", c.stall_timeout_s, Range::above(0));
  t.get("stream_thread_priority", c.stream_thread_priority, Range::between(0, 99));
  for (const auto& p : c.validate()) t.report("", p);
}

void read_pose_source(const Table& t, drivers::UdpPoseSourceConfig& c) {
  t.get_enum("protocol", c.protocol,
             {{"binary", drivers::PoseProtocol::kBinary}, {"rsi", drivers::PoseProtocol::kRsi},
              {"egm", drivers::PoseProtocol::kEgm}});
  t.get("bind_address", c.bind_address);
  t.get("port", c.bind_port, Range::between(0, 65535));
  t.get("robot_address", c.robot_address);
  t.get("robot_port", c.robot_port, Range::between(0, 65535));
  t.get("batch_size", c.batch_size, Range::between(1, 1024));
  t.get("receive_buffer_bytes", c.receive_buffer_bytes, Range::between(4096, 1 << 28));
  t.get("rsi_sen_type", c.rsi_sen_type);
  t.get("rsi_cycle_ms", c.rsi_cycle_ms, Range::between(1, 100));
  for (const auto& p : c.validate()) t.report("", p);
}

void read_illumination(const Table& t, DaemonConfig& c) {
  t.get_enum("transport", c.illumination,
             {{"none", IlluminationTransport::kNone},
              {"modbus", IlluminationTransport::kModbus},
              {"can", IlluminationTransport::kCan}});
  t.get("host", c.modbus.host);
  t.get("port", c.modbus.port, Range::between(1, 65535));
  t.get("unit_id", c.modbus.unit_id, Range::between(0, 247));
  t.get("response_timeout_s", c.modbus.response_timeout_s, Range::between(0.001, 10));
  c.can.response_timeout_s = c.modbus.response_timeout_s;
  t.get("can_interface", c.can_interface);
  t.check(!c.can_interface.empty() && c.can_interface.size() < 16, "can_interface",
          "must be a network interface name (1–15 characters, e.g. \"can0\")");
  int base = static_cast<int>(c.can.base_id);
  t.get("can_base_id", base, Range::between(0, 0x7FF - 0x81));
  c.can.base_id = static_cast<std::uint32_t>(base);
  t.get("led_count", c.leds.led_count, Range::between(1, 16));
  t.get("order", c.leds.order, Range::between(0, 15));
  double strobe_us = c.leds.strobe_s * 1e6, delay_us = c.leds.strobe_delay_s * 1e6;
  t.get("strobe_us", strobe_us, Range::above(0));
  t.get("strobe_delay_us", delay_us, Range::at_least(0));
  c.leds.strobe_s = strobe_us * 1e-6;
  c.leds.strobe_delay_s = delay_us * 1e-6;
  t.get("led_offset", c.pipeline.led_offset, Range::between(0, 15));
  t.get_enum("led_index", c.pipeline.led_index,
             {{"frame-id", PipelineConfig::LedIndex::kFrameId},
              {"device-time", PipelineConfig::LedIndex::kDeviceTime}});
  for (const auto& p : c.leds.validate()) t.report("", p);
}

void read_sync(const Table& t, SynchronizerConfig& c) {
  t.get("pose_capacity", c.pose_capacity, Range::between(16, 1 << 20));
  t.get("max_pending", c.max_pending, Range::between(1, 4096));
  t.get_duration("max_pose_gap_ms", c.max_pose_gap, Range::above(0));
  t.get_duration("max_wait_ms", c.max_wait, Range::above(0));
  t.get_duration("pose_latency_us", c.pose_clock.fixed_latency, Range::at_least(0));
  t.get_duration("camera_latency_us", c.camera_clock.fixed_latency, Range::at_least(0));
  geometry::Duration window = c.pose_clock.window;
  t.get_duration("clock_window_s", window, Range::above(0));
  c.pose_clock.window = c.camera_clock.window = window;
  t.get("pose_clock_min_samples", c.pose_clock.min_samples, Range::between(2, 100000));
  t.get("camera_clock_min_samples", c.camera_clock.min_samples, Range::between(2, 100000));
  for (const auto& p : c.validate()) t.report("", p);
}

void read_registration(const Table& t, DaemonConfig& d) {
  mapping::RegistrationConfig& c = d.registration;
  t.get("grid_step_px", d.grid_step_px, Range::between(0, 4));  // 0: from the voxel, per scan
  t.get_length("occlusion_tolerance_mm", c.occlusion_tolerance_m, Range::above(0));
  t.get("projector", c.projector);
  t.get("border_px", c.border_px, Range::between(0, 64));
  t.get("pose_smoothing_degree", c.pose_smoothing_degree, Range::between(-1, 4));
  t.get("pose_smoothing_window", c.pose_smoothing_window, Range::between(0, 64));
  t.get_length("pose_noise_mm", c.pose_noise_m, Range::between(0.0001, 10));
  t.get_angle("pose_noise_deg", c.pose_noise_rad, Range::between(0.00001, 5));
}

}  // namespace

mapping::RegistrationConfig registration_for_scan(const DaemonConfig& c, double standoff_m, double fx_px) {
  mapping::RegistrationConfig r = c.registration;
  r.grid_step_px = c.grid_step_px > 0 ? c.grid_step_px
                                      : mapping::grid_step_for_voxel(c.fusion.voxel_size_m, standoff_m, fx_px);
  return r;
}

namespace {

void read_estimation(const Table& t, mapping::FibreEstimationConfig& c) {
  t.get_enum("estimator", c.kind,
             {{"motion", mapping::FibreEstimatorKind::kMotion},
              {"static", mapping::FibreEstimatorKind::kStatic}});
  t.get_enum("model", c.model,
             {{"cone", mapping::FibreModel::kCone},
              {"half-vector", mapping::FibreModel::kHalfVector},
              {"harmonic", mapping::FibreModel::kHarmonic}});
  t.get_enum("solver", c.cone.solver,
             {{"grid-gauss-newton", mapping::ConeSolver::kGridGaussNewton},
              {"gauss-newton", mapping::ConeSolver::kGaussNewton},
              {"grid", mapping::ConeSolver::kGridSearch}});
  t.get("gauss_newton_iterations", c.cone.gauss_newton_iterations, Range::between(1, 10));
  t.get("grid_psi_nodes", c.cone.grid_psi_nodes, Range::between(6, 48));
  t.get_angle("max_tilt_deg", c.cone.max_tilt_rad, Range::between(0, 28));
  t.get("min_modulation", c.min_modulation, Range::between(0, 1));
  t.get("max_residual", c.max_residual, Range::above(0));
  t.get("min_mean_dn", c.min_mean_dn, Range::at_least(0));
  t.get("smoothing_radius_px", c.smoothing_radius_px, Range::between(0, 8));
  t.get("smoothing_gate_deg", c.smoothing_gate_deg, Range::between(1, 180));
  t.get("smoothing_max_radius_px", c.smoothing_max_radius_px, Range::between(0, 8));
  t.get("smoothing_target_sigma_deg", c.smoothing_target_sigma_deg, Range::between(0.01, 10));
  t.get("residual_weighting", c.residual_weighting);
  t.get("refine_iterations", c.refinement.iterations, Range::between(0, 20));
  t.get("refine_stride_px", c.refinement.stride_px, Range::between(1, 64));
  t.get("refine_target_pixels", c.refinement.target_pixels, Range::between(100, 10000000));
  t.get("refine_sigma_px", c.refinement.smoothing_sigma_px, Range::between(0.1, 8));
  t.get("refine_prior_px", c.refinement.prior_sigma_px, Range::between(0.01, 100));
  t.get("refine_max_shift_px", c.refinement.max_shift_px, Range::between(0.01, 50));
}

void read_filters(const Table& t, mapping::SurfaceFilterConfig& c) {
  t.get("max_inclination_deg", c.max_inclination_deg, Range::between(0, 90));
  t.get_length("min_distance_mm", c.min_distance_m, Range::above(0));
  t.get_length("max_distance_mm", c.max_distance_m, Range::above(0));
  t.check(c.min_distance_m < c.max_distance_m, "max_distance_mm",
          "must be greater than min_distance_mm");
}

void read_fusion(const Table& t, DaemonConfig& c) {
  t.get_length("voxel_mm", c.fusion.voxel_size_m, Range::between(0.01, 100));
  t.get_length("standoff_mm", c.fusion.standoff_m, Range::above(0));
}

void read_pipeline(const Table& t, PipelineConfig& c) {
  t.get("workers", c.workers, Range::between(1, 16));
  t.get("frame_queue", c.frame_queue, Range::between(4, 1 << 16));
  t.get("pose_queue", c.pose_queue, Range::between(16, 1 << 20));
  t.get("frame_slots", c.frame_slots, Range::between(8, 4096));
  t.get("worker_queue", c.worker_queue, Range::between(2, 4096));
  t.get("results_per_worker", c.results_per_worker, Range::between(1, 64));
  t.get_duration("live_update_ms", c.live_update_period, Range::above(0));
  t.get_duration("snapshot_s", c.snapshot_period, Range::above(0));
  t.get_duration("checkpoint_ms", c.checkpoint_period, Range::between(1, 1000));
  t.get_duration("max_frame_age_ms", c.max_frame_age, Range::between(0, 60000));
  for (const auto& p : c.validate()) t.report("", p);
}

void read_dds(const Table& t, DdsConfig& c) {
  t.get("domain_id", c.domain_id, Range::between(0, 230));
  t.get("partition", c.partition);
  t.get("interface_address", c.interface_address);
  t.get("multicast", c.multicast);
  t.get("peers", c.peers);
  t.get("discovery_tag", c.discovery_tag);
  t.get("socket_receive_buffer_bytes", c.socket_receive_buffer_bytes,
        Range::between(65536, 1 << 30));
  t.get("max_message_size_bytes", c.max_message_size_bytes, Range::between(1400, 65000));
  for (const auto& p : c.validate()) t.report("", p);
}

void read_plc(const Table& t, PlcConfig& c) {
  t.get("enabled", c.enabled);
  t.get("address", c.address);
  t.get("port", c.port, Range::between(0, 65535));
  in_addr a{};
  t.check(inet_pton(AF_INET, c.address.c_str(), &a) == 1, "address", "must be an IPv4 address");
}

DaemonConfig read(const config::Document& doc) {
  DaemonConfig c;
  const Table root = doc.root();
  read_service(doc.table("service"), c);
  read_sensor(doc.table("sensor"), c);
  read_parts(root, c);
  read_camera(doc.table("camera"), c.camera);
  read_pose_source(doc.table("pose"), c.pose);
  read_illumination(doc.table("illumination"), c);
  read_sync(doc.table("sync"), c.sync);
  read_registration(doc.table("registration"), c);
  read_estimation(doc.table("estimation"), c.estimation);
  read_filters(doc.table("filters"), c.filter);
  read_fusion(doc.table("fusion"), c);
  read_pipeline(doc.table("pipeline"), c.pipeline);
  read_dds(doc.table("dds"), c.dds);
  read_plc(doc.table("plc"), c.plc);
  if (root.has("thermo")) {  // thermography mode (daemon/thermo_station.h)
    ThermoModeConfig thermo;
    read_camera(doc.table("thermo").table("camera"), thermo.camera);
    read_thermo_config(doc.table("thermo"), thermo);
    root.check(c.illumination != IlluminationTransport::kNone, "thermo",
               "thermography fires the flash through [illumination] (transport = \"modbus\" or "
               "\"can\")");
    c.thermo = std::move(thermo);
  }
  for (const auto& p : c.parts) {
    root.check(p.thermo_part_type.empty() || c.thermo.has_value(), "part",
               "part '" + p.name + "' is a thermography part but there is no [thermo] section");
  }
  // Derived and cross-checked settings.
  c.registration.set_size = c.leds.led_count;
  c.pipeline.led_order = c.leds.order;
  c.pipeline.exposure = geometry::from_seconds(c.camera.exposure_s);
  c.pipeline.frame_rate_hz = c.camera.frame_rate_hz;
  c.fusion.max_inclination_deg = c.filter.max_inclination_deg;
  c.fusion.min_distance_m = c.filter.min_distance_m;
  c.fusion.max_distance_m = c.filter.max_distance_m;
  if (c.camera_intrinsics && (c.camera_intrinsics->width != c.camera.width ||
                              c.camera_intrinsics->height != c.camera.height)) {
    root.report("sensor.cell_calibration",
                "its camera is " + std::to_string(c.camera_intrinsics->width) + "×" +
                    std::to_string(c.camera_intrinsics->height) + " but [camera] streams " +
                    std::to_string(c.camera.width) + "×" + std::to_string(c.camera.height));
  }
  for (const auto& p : c.registration.validate()) root.report("registration", p);
  for (const auto& p : c.fusion.validate()) root.report("fusion", p);
  doc.finish();
  return c;
}

}  // namespace

const PartConfig* DaemonConfig::find_part(std::string_view name) const {
  for (const auto& p : parts) {
    if (p.name == name) return &p;
  }
  return nullptr;
}

DaemonConfig load_daemon_config(const std::filesystem::path& path) {
  const config::Document doc = config::Document::from_file(path);
  DaemonConfig c = read(doc);
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  c.text = text.str();
  return c;
}

DaemonConfig parse_daemon_config(std::string_view toml, std::string name) {
  const config::Document doc = config::Document::from_string(toml, std::move(name));
  DaemonConfig c = read(doc);
  c.text = std::string(toml);
  return c;
}

std::vector<std::string> changed_sections(const DaemonConfig& a, const DaemonConfig& b) {
  return config::changed_tables(config::Document::from_string(a.text, "old"),
                                config::Document::from_string(b.text, "new"));
}

}  // namespace cfrp::daemon
