#include "daemon/service.h"

#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/sinks/systemd_sink.h>
#include <spdlog/spdlog.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <system_error>
#include <poll.h>

#include "calib/sensor_calibration.h"
#include "config/config_error.h"
#include "daemon/service_notify.h"
#include "drivers/aravis_camera.h"
#include "drivers/illumination_can.h"
#include "drivers/illumination_modbus.h"
#include "drivers/pose_udp.h"
#include "mapping/coverage.h"
#include "mapping/exporters.h"
#include "sim/parts.h"
#include "sim/sensor.h"

namespace cfrp::daemon {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::int64_t realtime_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::shared_ptr<spdlog::logger> make_logger(const std::string& level) {
  std::shared_ptr<spdlog::logger> logger;
  if (std::getenv("JOURNAL_STREAM") || std::getenv("INVOCATION_ID")) {
    // Under systemd: structured journal entries with priorities, no timestamps of our own.
    logger = std::make_shared<spdlog::logger>(
        "cfrp", std::make_shared<spdlog::sinks::systemd_sink_mt>("cfrp-inspectd"));
  } else {
    logger = std::make_shared<spdlog::logger>(
        "cfrp", std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
    logger->set_pattern("%Y-%m-%d %H:%M:%S.%e %^%l%$ %v");
  }
  logger->set_level(spdlog::level::from_str(level));
  logger->flush_on(spdlog::level::info);
  return logger;
}

// The store id of a scan named "scan-<id>" or "<id>"; 0 for any other name (a reference
// library "thermo-reference:<type>").
std::int64_t scan_number(const std::string& name) {
  return std::atoll(name.c_str() + (name.rfind("scan-", 0) == 0 ? 5 : 0));
}

}  // namespace

struct Service::Impl {
  DaemonConfig config;
  ServiceOptions options;
  std::shared_ptr<spdlog::logger> log;
  ServiceNotifier notifier;
  Heartbeats heartbeats;
  std::unique_ptr<store::ScanStore> store;
  std::unique_ptr<DdsDomain> dds;
  std::unique_ptr<DdsPublisher> publisher;
  std::unique_ptr<DdsCommandSource> commands;
  std::unique_ptr<drivers::Camera> camera;
  std::unique_ptr<drivers::UdpPoseSource> poses;
  std::unique_ptr<drivers::IlluminationController> illumination;
  std::unique_ptr<Pipeline> pipeline;

  // The running scan.
  struct Scan {
    std::int64_t id = 0;
    std::string name;  // "scan-<id>"
    const PartConfig* part = nullptr;
    std::shared_ptr<const geometry::TriangleMesh> mesh;
    Clock::time_point started;
    std::uint64_t paired_at_last_check = 0;
    Clock::time_point last_progress;
    bool any_paired = false;
  };
  std::optional<Scan> scan;
  std::map<std::string, std::shared_ptr<const geometry::TriangleMesh>> meshes;
  std::optional<DaemonConfig> pending;  // validated, waiting for a safe point
  std::string config_status = "applied";
  std::string last_message = "starting";
  // Command acknowledgement (docs/dds.md "Commands"): the newest handled id, the recent ids (a
  // repeat of one is not carried out again) and how many repeats were ignored.
  static constexpr std::size_t kRecentCommands = 256;
  std::uint64_t last_command_id = 0;
  std::deque<std::uint64_t> recent_command_ids;
  std::uint64_t command_repeats = 0;
  double last_fps = 0, last_sets_per_s = 0;  // of the last periodic status
  bool stop_requested = false;
  int scans_finished = 0;
  // PLC handshake ([plc]; daemon/plc_handshake.h): the server, why it is not listening, and
  // the views_completed count a PLC THERMO_IN_POSITION waits beyond.
  std::unique_ptr<PlcHandshake> plc;
  std::string plc_error;
  std::optional<std::uint64_t> plc_view_wait;
  Clock::time_point plc_last_beat;
  // Thermography mode ([thermo]; daemon/thermo_station.h). Declared last: stopped first.
  std::unique_ptr<ThermoStation> thermo;
  std::uint64_t thermo_events = 0;
  std::string thermo_part;  // the part of the thermography scan started last

  Impl(DaemonConfig c, ServiceOptions o) : config(std::move(c)), options(std::move(o)) {
    log = make_logger(config.log_level);
  }

  // --- subsystems ------------------------------------------------------------------------------
  void open_store() {
    std::filesystem::create_directories(config.store_path.parent_path().empty()
                                            ? std::filesystem::path(".")
                                            : config.store_path.parent_path());
    store::StoreConfig sc;
    sc.durability = config.durability;
    store = std::make_unique<store::ScanStore>(config.store_path, sc);
    for (std::int64_t id : store->open_report().interrupted_scans)
      log->warn("scan {} was running when the daemon stopped: marked interrupted (resume or close "
                "it with a command)",
                id);
  }

  void open_dds() {
    commands.reset();
    publisher.reset();
    dds.reset();
    dds = std::make_unique<DdsDomain>(config.dds);
    publisher = std::make_unique<DdsPublisher>(*dds);
    commands = std::make_unique<DdsCommandSource>(*dds, config.cell);
  }

  void open_devices() {
    pipeline.reset();
    illumination.reset();
    poses.reset();
    camera.reset();
    camera = std::make_unique<drivers::AravisCamera>(config.camera, [this](const std::string& e) {
      log->warn("camera: {}", e);
    });
    poses = std::make_unique<drivers::UdpPoseSource>(config.pose);
    log->info("pose stream: {} on {}:{} from {}", drivers::to_string(config.pose.protocol),
              config.pose.bind_address, poses->local_port(), config.pose.robot_address);
    if (config.illumination != IlluminationTransport::kNone) {
      illumination = open_illumination("illumination");
      if (!illumination->set_sequence(config.leds) &&
          !dynamic_cast<const drivers::UnavailableIllumination*>(illumination.get()))
        log->warn("illumination controller ({}) not reachable yet (retrying)", illumination_name());
    }
    PipelineConfig pc = config.pipeline;
    pc.pair_log = options.pair_log;
    pipeline = std::make_unique<Pipeline>(pc, config.sync, *camera, *poses, *publisher,
                                          store.get(), heartbeats);
    pipeline->start();
  }

  std::string illumination_name() const {
    return config.illumination == IlluminationTransport::kCan
               ? "CAN " + config.can_interface
               : "Modbus " + config.modbus.host + ":" + std::to_string(config.modbus.port);
  }

  // A connection to the [illumination] controller (the pipeline's LED sequencer and the
  // thermography station's flash each have their own). A CAN interface that cannot be opened
  // gives a controller whose every call fails, so the daemon runs on and says why.
  std::unique_ptr<drivers::IlluminationController> open_illumination(const char* user) {
    if (config.illumination == IlluminationTransport::kCan) {
      try {
        return drivers::open_can_illumination(config.can_interface, config.can);
      } catch (const std::system_error& e) {
        log->error("{}: {}: every LED and flash command will fail", user, e.what());
        return std::make_unique<drivers::UnavailableIllumination>(e.what());
      }
    }
    return std::make_unique<drivers::ModbusIllumination>(config.modbus);
  }

  // With [thermo.T_flange_camera]: the IR camera pose of a viewpoint from the robot's newest
  // pose, T_part_camera = T_base_part⁻¹ · T_base_flange · T_flange_camera (the thermography
  // part's T_base_part). False, with the reason in last_message, when there is no recent pose.
  bool robot_ir_pose(std::uint32_t viewpoint, std::optional<geometry::Pose3>& T_part_camera) {
    const std::string who = "thermography viewpoint " + std::to_string(viewpoint) + ": ";
    const PartConfig* part = config.find_part(thermo_part);
    const auto sample = pipeline ? pipeline->latest_pose() : std::nullopt;
    const double age_s =
        sample ? geometry::to_seconds(geometry::HostClock::now() - sample->host_receive_time) : 0;
    if (!part) {
      last_message = who + "no thermography part open for the robot pose";
    } else if (!sample) {
      last_message = who + "no robot pose received yet (the IR camera pose comes from the robot)";
    } else if (age_s > config.thermo->max_pose_age_s) {
      last_message = who + "the newest robot pose is " + std::to_string(age_s) + " s old (max " +
                     std::to_string(config.thermo->max_pose_age_s) + " s)";
    } else {
      T_part_camera =
          part->T_base_part.inverse() * sample->T_base_flange * *config.thermo->T_flange_camera;
      return true;
    }
    log->warn("{}", last_message);
    return false;
  }

  // The thermography station: its own IR camera and flash controller connection.
  void open_thermo() {
    if (plc && plc_view_wait) {  // the station that had the view goes away
      plc->finish(PlcResult::kRejected, PlcReason::kRefused);
      plc_view_wait.reset();
    }
    thermo.reset();
    if (!config.thermo) return;
    auto ir = std::make_unique<drivers::AravisCamera>(
        config.thermo->camera, [this](const std::string& e) { log->warn("IR camera: {}", e); });
    auto flash = open_illumination("thermography flash");
    auto logger = log;
    ThermoModeConfig tc = *config.thermo;
    tc.report_dir = config.report_dir;  // <report_dir>/<scan id>/defects.json, defects_top.png
    thermo = std::make_unique<ThermoStation>(
        tc, std::move(ir), std::move(flash), *publisher, *store,
        [logger](bool error, const std::string& m) {
          if (error) {
            logger->warn("{}", m);
          } else {
            logger->info("{}", m);
          }
        });
  }

  // The PLC handshake's Modbus server. A port it cannot listen on is logged and shown in the
  // status; the daemon runs on without it.
  void open_plc() {
    plc.reset();
    plc_view_wait.reset();
    plc_error.clear();
    if (!config.plc.enabled) return;
    try {
      plc = std::make_unique<PlcHandshake>(config.plc);
      log->info("PLC handshake: Modbus TCP on {}:{}", config.plc.address, plc->port());
    } catch (const std::exception& e) {
      plc_error = e.what();
      log->error("PLC handshake not listening: {}", plc_error);
    }
  }

  // A request the PLC wrote: carried out like the DDS command it stands for. Returns its
  // outcome, or nothing while it is still being carried out (a THERMO_IN_POSITION).
  struct PlcOutcome {
    bool ready = false;  // false: still being carried out
    PlcResult result = PlcResult::kBusy;
    PlcReason reason = PlcReason::kNone;
  };
  PlcOutcome handle_plc(const PlcRequest& r) {
    Command c;
    c.cell = config.cell;
    const auto reject = [&](PlcReason why, const std::string& what) -> PlcOutcome {
      log->warn("PLC request {}: {}", r.request, what);
      return PlcOutcome{true, PlcResult::kRejected, why};
    };
    switch (static_cast<PlcCommand>(r.command)) {
      case PlcCommand::kStartScan:
        if (r.argument < 1 || r.argument > config.parts.size()) {
          return reject(PlcReason::kUnknownPart, "START_SCAN of part number " +
                                                     std::to_string(r.argument) + ": the config has " +
                                                     std::to_string(config.parts.size()) + " part(s)");
        }
        c.kind = CommandKind::kStartScan;
        c.part = config.parts[r.argument - 1].name;
        break;
      case PlcCommand::kStopScan: c.kind = CommandKind::kStopScan; break;
      case PlcCommand::kThermoInPosition:
        if (!thermo) return reject(PlcReason::kNoThermography, "THERMO_IN_POSITION: no [thermo]");
        c.kind = CommandKind::kThermoInPosition;
        c.viewpoint = r.argument;
        break;
      default:
        return reject(PlcReason::kUnknownCommand, "unknown command " + std::to_string(r.command));
    }
    static constexpr const char* kNames[] = {"START_SCAN", "STOP_SCAN", "RESUME_SCAN", "CLOSE_SCAN",
                                             "THERMO_IN_POSITION"};
    const std::string name = kNames[static_cast<int>(c.kind)];
    const std::uint64_t completed = thermo ? thermo->status().views_completed : 0;
    log->info("PLC request {}: {} {}", r.request, name, r.argument);
    if (!handle(c)) return reject(PlcReason::kRefused, name + " refused: " + last_message);
    if (c.kind == CommandKind::kThermoInPosition) {
      plc_view_wait = completed;  // done when the station has finished the view
      return {};
    }
    return PlcOutcome{true, PlcResult::kDone, PlcReason::kNone};
  }

  // The registers the PLC reads: state, faults, the last view's defects, and the outcome of its
  // requests — written after the state, so a PLC that reads "done" reads the new state too.
  void update_plc() {
    if (!plc) return;
    PlcOutcome outcome;
    while (auto r = plc->take_request()) outcome = handle_plc(*r);  // the newest counts
    const ThermoStationStatus ts = thermo ? thermo->status() : ThermoStationStatus{};
    if (plc_view_wait && ts.views_completed > *plc_view_wait) {
      outcome = {true, ts.last_view_accepted ? PlcResult::kDone : PlcResult::kRejected,
                 ts.last_view_accepted ? PlcReason::kNone : PlcReason::kViewRejected};
      plc_view_wait.reset();
    }
    PlcStatus st;
    if (scan) {
      st.state = PlcState::kScanning;
      st.scan_id = static_cast<std::uint32_t>(scan->id);
    } else if (thermo && thermo->active()) {  // from START_SCAN on (ts.active: once it has begun)
      st.state = plc_view_wait || ts.sequences > ts.views_completed ? PlcState::kThermoBusy
                                                                     : PlcState::kThermoScan;
      st.scan_id = static_cast<std::uint32_t>(scan_number(ts.scan_id));
    }
    st.faults = static_cast<std::uint16_t>((pipeline && !pipeline->camera_open() ? 1 : 0) |
                                           (thermo && !ts.camera_error.empty() ? 2 : 0) |
                                           (config_status != "applied" ? 4 : 0));
    st.defects = static_cast<std::uint16_t>(std::min<std::uint32_t>(ts.last_view_defects, 65535));
    st.area_mm2 = ts.last_view_area_mm2;
    st.views_accepted = static_cast<std::uint16_t>(ts.accepted);
    plc->set_status(st);
    if (outcome.ready) plc->finish(outcome.result, outcome.reason);
    if (Clock::now() - plc_last_beat >= std::chrono::seconds(1)) {
      plc->beat();
      plc_last_beat = Clock::now();
    }
  }

  // START_SCAN while thermography is configured: thermography parts go to the station, and
  // nothing else starts while its scan is open. True when the command was handled here.
  bool start_thermo_scan(const std::string& part_name) {
    const PartConfig* part = config.find_part(part_name);
    if (thermo && thermo->active()) {
      last_message = "start scan " + part_name + ": a thermography scan is open (STOP_SCAN first)";
      log->warn("{}", last_message);
      return true;
    }
    if (!part || part->thermo_part_type.empty() || !thermo) return false;
    if (scan) {
      last_message = "start scan " + part_name + ": scan " + scan->name + " is still running";
      log->warn("{}", last_message);
      return true;
    }
    try {
      store::ScanInfo info;
      info.part_name = part->name;
      info.mesh_hash = part->mesh.empty() ? "procedural:" + part->procedural
                                          : store::mesh_file_hash(part->mesh);
      info.config_text = config.text;
      std::string why;
      if (!thermo->start(part->name, part->thermo_part_type, part->thermo_reference,
                         mesh_of(*part), info, &why)) {
        last_message = "start scan " + part_name + ": " + why;
        log->warn("{}", last_message);
      } else {
        thermo_part = part->name;
      }
    } catch (const std::exception& e) {
      last_message = "start scan " + part_name + " failed: " + e.what();
      log->error("{}", last_message);
    }
    return true;
  }

  // --- scans -----------------------------------------------------------------------------------
  std::shared_ptr<const geometry::TriangleMesh> mesh_of(const PartConfig& p) {
    const std::string key = p.procedural.empty() ? p.mesh.string() + "@" + std::to_string(p.unit_scale)
                                                 : "procedural:" + p.procedural;
    auto it = meshes.find(key);
    if (it != meshes.end()) return it->second;
    std::shared_ptr<const geometry::TriangleMesh> mesh;
    if (!p.procedural.empty()) {
      auto m = sim::make_named_part(p.procedural);
      if (!m) throw std::runtime_error("unknown procedural part " + p.procedural);
      mesh = std::make_shared<geometry::TriangleMesh>(std::move(*m));
    } else {
      geometry::MeshLoadOptions o;
      o.unit_m = p.unit_scale;
      mesh = std::make_shared<geometry::TriangleMesh>(geometry::load_mesh(p.mesh, o).mesh);
    }
    meshes[key] = mesh;
    return mesh;
  }

  ScanSetup make_setup(const PartConfig& part, std::shared_ptr<const geometry::TriangleMesh> mesh,
                       const std::string& name, std::int64_t id) {
    if (config.sensor_file.empty())
      throw std::runtime_error("no sensor model: set [sensor] file (sensor.toml format)");
    const sim::SensorNominal nominal = sim::load_sensor_nominal(config.sensor_file);
    if (nominal.ring.count != config.leds.led_count)
      throw std::runtime_error("the sensor file has " + std::to_string(nominal.ring.count) +
                               " LEDs but [illumination] led_count is " +
                               std::to_string(config.leds.led_count));
    if (nominal.camera.width != config.camera.width ||
        nominal.camera.height != config.camera.height)
      throw std::runtime_error("the sensor model's camera is " +
                               std::to_string(nominal.camera.width) + "×" +
                               std::to_string(nominal.camera.height) + " but [camera] streams " +
                               std::to_string(config.camera.width) + "×" +
                               std::to_string(config.camera.height));
    ScanSetup s;
    s.scan_id = name;
    s.store_scan_id = id;
    s.mesh = std::move(mesh);
    s.T_base_part = part.T_base_part;
    s.T_flange_camera = config.T_flange_camera;
    // [sensor] cell_calibration's [camera] when given, else the sensor file's.
    s.camera = config.camera_intrinsics ? *config.camera_intrinsics : nominal.camera;
    s.registration = registration_for_scan(config, nominal.standoff_m, s.camera.fx);
    s.estimation = config.estimation;
    s.estimation.led_positions_camera = nominal.led_positions_camera;
    s.estimation.emission_exponent = nominal.ring.emission_exponent;
    s.estimation.standoff_m = nominal.standoff_m;
    s.estimation.saturation_dn = std::pow(2.0, nominal.bit_depth) - 1;
    if (!config.sensor_calibration.empty()) {
      const calib::SensorCalibration cal = calib::load_sensor_calibration(config.sensor_calibration);
      calib::apply_calibration(cal, s.estimation);
      s.lut = cal.angle_lut;
    }
    s.filter = config.filter;
    s.fusion = config.fusion;
    return s;
  }

  void start_scan(const std::string& part_name) {
    if (scan) {
      last_message = "start scan " + part_name + ": scan " + scan->name + " is still running";
      log->warn("{}", last_message);
      return;
    }
    const PartConfig* part = config.find_part(part_name);
    if (!part) {
      last_message = "start scan: unknown part '" + part_name + "'";
      log->error("{}", last_message);
      return;
    }
    try {
      auto mesh = mesh_of(*part);
      store::ScanInfo info;
      info.part_name = part->name;
      info.mesh_hash = part->mesh.empty() ? "procedural:" + part->procedural
                                          : store::mesh_file_hash(part->mesh);
      info.calibration = config.sensor_calibration.string();
      info.config_text = config.text;
      const std::int64_t id = store->create_scan(info);
      const std::string name = "scan-" + std::to_string(id);
      ScanSetup setup = make_setup(*part, mesh, name, id);
      store->set_state(id, store::ScanState::kScanning);
      pipeline->begin_scan(std::move(setup), mapping::FusionMap(config.fusion));
      scan = Scan{id, name, part, mesh, Clock::now(), pipeline->counters().frames_paired,
                  Clock::now(), false};
      last_message = "scanning " + part->name + " (" + name + ")";
      log->info("{}", last_message);
    } catch (const std::exception& e) {
      last_message = "start scan " + part_name + " failed: " + e.what();
      log->error("{}", last_message);
    }
  }

  void resume_scan(std::int64_t id) {
    if (scan) return;
    try {
      const auto rec = store->scan(id);
      if (!rec) throw std::runtime_error("no scan " + std::to_string(id));
      const PartConfig* part = config.find_part(rec->info.part_name);
      if (!part) throw std::runtime_error("its part '" + rec->info.part_name + "' is not configured");
      auto mesh = mesh_of(*part);
      mapping::FusionMap map(config.fusion);
      store->resume_scan(id);
      store->for_each_brick(id, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
        map.load_brick(key, bytes);
      });
      const std::string name = "scan-" + std::to_string(id);
      const std::size_t loaded = map.num_voxels();
      pipeline->begin_scan(make_setup(*part, mesh, name, id), std::move(map));
      scan = Scan{id, name, part, mesh, Clock::now(), pipeline->counters().frames_paired,
                  Clock::now(), false};
      last_message = "resumed " + name;
      log->info("{} ({} voxels from the store)", last_message, loaded);
    } catch (const std::exception& e) {
      last_message = "resume scan " + std::to_string(id) + " failed: " + e.what();
      log->error("{}", last_message);
    }
  }

  void finish_scan(store::ScanState final_state) {
    if (!scan) return;
    const Scan s = *scan;
    // The store is thread-compatible (one connection per thread): end_scan() first, which joins
    // the pipeline's store thread, so its last checkpoint and this thread never share the
    // connection ("cannot start a transaction within a transaction" seen on SIGTERM mid-commit).
    mapping::FusionMap map = pipeline->end_scan();
    store->set_state(s.id, store::ScanState::kFinalizing);
    scan.reset();
    const PipelineCounters c = pipeline->counters();
    json summary;
    summary["voxels"] = map.num_voxels();
    summary["seconds"] = std::chrono::duration<double>(Clock::now() - s.started).count();
    summary["frames_in"] = c.frames_in;
    summary["frames_paired"] = c.frames_paired;
    summary["sets_registered"] = c.sets_registered;
    summary["sets_refined"] = c.sets_refined;
    summary["sets_fused"] = c.sets_fused;
    summary["measurements_fused"] = c.measurements_fused;
    summary["latency_ms"] = {{"p50", c.latency_p50_ms}, {"p99", c.latency_p99_ms}};
    json dropped = json::object();
    for (const auto& d : c.dropped()) dropped[d.reason] = d.count;
    summary["dropped"] = dropped;
    const auto cam = pipeline->camera_stats();
    summary["camera"] = {{"completed", cam.completed}, {"incomplete", cam.incomplete},
                         {"reconnects", cam.reconnects}};
    try {
      const mapping::CoverageReport cov = mapping::compute_coverage(*s.mesh, map);
      summary["coverage"] = cov.fraction;
      summary["covered_area_m2"] = cov.covered_area_m2;
      const std::filesystem::path dir = config.report_dir / s.name;
      std::filesystem::create_directories(dir);
      const auto points = mapping::points_from_map(map);
      mapping::write_fused_ply(dir / "fused.ply", points);
      mapping::PictureInput in;
      in.mesh = s.mesh.get();
      in.points = points;
      in.face_coverage = cov.face_fraction;
      const mapping::PictureLayer layers[] = {mapping::PictureLayer::kAzimuth,
                                              mapping::PictureLayer::kCoverage};
      const auto views = mapping::default_views();
      mapping::PictureConfig pc;
      pc.title = s.part->name;
      mapping::write_pictures(dir, in, layers, std::span(views).first(1), pc);
      std::ofstream(dir / "report.json") << summary.dump(2) << "\n";
      summary["report_dir"] = dir.string();
    } catch (const std::exception& e) {
      log->error("{}: report not written: {}", s.name, e.what());
      summary["report_error"] = e.what();
    }
    store->set_summary(s.id, summary.dump());
    store->set_state(s.id, final_state);
    last_message = s.name + " " + store::to_string(final_state) + ": " +
                   std::to_string(map.num_voxels()) + " voxels";
    log->info("{}", last_message);
    ++scans_finished;
  }

  // Carries out a command unless it repeats a recent id; true when it has an id to acknowledge.
  bool receive(const Command& c) {
    if (c.command_id == 0) {
      handle(c);
      return false;
    }
    last_command_id = c.command_id;
    if (std::find(recent_command_ids.begin(), recent_command_ids.end(), c.command_id) !=
        recent_command_ids.end()) {
      ++command_repeats;
      log->info("command {} repeated (resent before the acknowledgement arrived): not carried "
                "out again",
                c.command_id);
      return true;
    }
    recent_command_ids.push_back(c.command_id);
    if (recent_command_ids.size() > kRecentCommands) recent_command_ids.pop_front();
    handle(c);
    return true;
  }

  // Carries out a command; true when it did what was asked (a scan started, a viewpoint
  // queued, ...), false when it was refused (the reason is in the log and last_message).
  bool handle(const Command& c) {
    if (thermo && thermo->active() &&
        (c.kind == CommandKind::kResumeScan || c.kind == CommandKind::kCloseScan)) {
      last_message = "resume/close scan " + c.scan_id + ": refused while a thermography scan is open";
      log->warn("{}", last_message);
      return false;
    }
    const auto open = [&] { return scan.has_value() || (thermo && thermo->active()); };
    switch (c.kind) {
      case CommandKind::kStartScan: {
        const bool was_open = open();
        if (!start_thermo_scan(c.part)) start_scan(c.part);
        return !was_open && open();
      }
      case CommandKind::kStopScan:
        if (thermo && thermo->active()) {
          thermo->stop();
        } else {
          finish_scan(store::ScanState::kDone);
        }
        return true;
      case CommandKind::kResumeScan:
        resume_scan(scan_number(c.scan_id));
        return scan.has_value();
      case CommandKind::kCloseScan:
        try {
          const std::int64_t id = scan_number(c.scan_id);
          store->close_scan(id, store::ScanState::kDone, "");
          log->info("closed scan {}", id);
          return true;
        } catch (const std::exception& e) {
          last_message = "close scan " + c.scan_id + ": " + e.what();
          log->error("{}", last_message);
          return false;
        }
      case CommandKind::kThermoInPosition:
        if (!thermo) {
          last_message = "thermography viewpoint " + std::to_string(c.viewpoint) +
                         ": no thermography mode configured ([thermo])";
          log->warn("{}", last_message);
          return false;
        }
        std::optional<geometry::Pose3> T_part_camera;
        if (config.thermo->T_flange_camera && !robot_ir_pose(c.viewpoint, T_part_camera)) {
          return false;
        }
        if (!thermo->in_position(c.viewpoint, T_part_camera)) {
          last_message = "thermography viewpoint " + std::to_string(c.viewpoint) +
                         ": no thermography scan open (START_SCAN a thermography part first)";
          log->warn("{}", last_message);
          return false;
        }
        return true;
    }
    return false;
  }

  // --- reload ------------------------------------------------------------------------------------
  void reload() {
    notifier.reloading("reloading " + options.config_path.string());
    try {
      DaemonConfig next = load_daemon_config(options.config_path);
      const auto changed = changed_sections(config, next);
      log->info("reload: {} section(s) changed", changed.size());
      pending = std::move(next);
      apply_pending();
    } catch (const config::ConfigError& e) {
      config_status = std::string("reload rejected, old config kept: ") + e.what();
      log->error("{}", config_status);
    } catch (const std::exception& e) {
      config_status = std::string("reload rejected, old config kept: ") + e.what();
      log->error("{}", config_status);
    }
    notifier.ready(status_line());
  }

  // Applies a validated config at a safe point (now when idle, after the scan otherwise).
  void apply_pending() {
    if (!pending) return;
    const auto changed = changed_sections(config, *pending);
    auto has = [&](const char* s) {
      return std::find(changed.begin(), changed.end(), s) != changed.end();
    };
    log->set_level(spdlog::level::from_str(pending->log_level));
    if (scan) {
      config_status = "new config validated; applied when the scan ends";
      return;
    }
    if (thermo && thermo->active()) {
      config_status = "new config validated; applied when the thermography scan ends";
      return;
    }
    DaemonConfig old = std::move(config);
    config = std::move(*pending);
    pending.reset();
    thermo.reset();  // holds the store, DDS and the flash settings: reopened below
    try {
      if (has("service") && old.store_path != config.store_path) {
        pipeline.reset();
        open_store();
      }
      if (has("dds")) {
        pipeline.reset();
        open_dds();
      }
      if (!pipeline || has("camera") || has("pose") || has("illumination") || has("sync") ||
          has("pipeline")) {
        open_devices();
      }
      open_thermo();
      if (has("plc")) open_plc();
      config_status = "applied";
    } catch (const std::exception& e) {
      config_status = std::string("applying the new config failed: ") + e.what();
      log->error("{}", config_status);
    }
  }

  // --- status ------------------------------------------------------------------------------------
  std::string status_line() const {
    std::string s = scan ? "scanning " + scan->name : "idle";
    if (pipeline && !pipeline->camera_open()) s += "; camera not connected: " + pipeline->camera_error();
    if (thermo) {
      const ThermoStationStatus ts = thermo->status();
      if (ts.active) s += "; thermography " + ts.scan_id;
      if (!ts.camera_error.empty()) s += "; IR camera not connected: " + ts.camera_error;
    }
    if (const auto* u = dynamic_cast<const drivers::UnavailableIllumination*>(illumination.get()))
      s += "; illumination not available: " + u->reason();
    if (!plc_error.empty()) s += "; PLC handshake not listening: " + plc_error;
    if (config_status != "applied") s += "; " + config_status;
    return s;
  }

  void publish_status(double fps, double sets_per_s) {
    last_fps = fps;
    last_sets_per_s = sets_per_s;
    const PipelineCounters c = pipeline->counters();
    StatusReport r;
    r.cell = config.cell;
    r.scan_id = scan ? scan->name : "";
    r.state = scan ? store::ScanState::kScanning : store::ScanState::kIdle;
    r.message = last_message;
    r.frames_in = c.frames_in;
    r.pairs = c.frames_paired;
    r.sets = c.sets_fused;
    r.fps_in = fps;
    r.sets_per_s = sets_per_s;
    r.dropped = c.dropped();
    r.coverage = pipeline->coverage();
    r.latency_p50_ms = c.latency_p50_ms;
    r.latency_p99_ms = c.latency_p99_ms;
    r.stamp_ns = realtime_ns();
    r.last_command_id = last_command_id;
    if (command_repeats > 0) r.dropped.push_back({"command_repeat", command_repeats});
    if (thermo) {  // thermography: its scan, last event and rejected sequences by reason
      const ThermoStationStatus ts = thermo->status();
      for (const auto& [reason, n] : ts.rejected) r.dropped.push_back({"thermo_" + reason, n});
      if (ts.active) {
        r.scan_id = ts.scan_id;
        r.state = store::ScanState::kScanning;
      }
      if (ts.events != thermo_events) {
        thermo_events = ts.events;
        last_message = ts.message;
      }
      r.message = last_message;
    }
    publisher->publish_status(r);
    HealthReport h;
    h.cell = config.cell;
    h.camera_ok = pipeline->camera_open() && pipeline->camera_stats().connected;
    const auto ps = pipeline->pose_stats();
    h.pose_ok = ps.accepted > 0;
    h.illumination_ok = !illumination || illumination->stats().connected;
    h.store_ok = store != nullptr;
    h.camera_reconnects = pipeline->camera_stats().reconnects;
    h.config_status = config_status;
    h.stamp_ns = r.stamp_ns;
    publisher->publish_health(h);
  }

  int run() {
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, SIGHUP);
    sigaddset(&set, SIGTERM);
    sigaddset(&set, SIGINT);
    pthread_sigmask(SIG_BLOCK, &set, nullptr);
    const int sfd = signalfd(-1, &set, SFD_CLOEXEC | SFD_NONBLOCK);
    if (sfd < 0) throw std::runtime_error("signalfd failed");

    open_store();
    open_dds();
    open_devices();
    open_thermo();
    open_plc();
    const int control_hb = heartbeats.add("control");
    if (!options.scan_on_start.empty()) start_scan(options.scan_on_start);
    notifier.ready(status_line());
    log->info("cfrp-inspectd ready (cell {}, {} part(s))", config.cell, config.parts.size());

    const auto watchdog = notifier.watchdog_interval();
    auto last_ping = Clock::now(), last_status = Clock::now();
    std::uint64_t frames_at_status = 0, sets_at_status = 0;
    while (!stop_requested) {
      heartbeats.beat(control_hb);
      pollfd p{sfd, POLLIN, 0};
      poll(&p, 1, 50);
      signalfd_siginfo si{};
      while (read(sfd, &si, sizeof si) == sizeof si) {
        if (si.ssi_signo == SIGHUP) {
          reload();
        } else {
          stop_requested = true;
        }
      }
      bool acknowledge = false;
      while (auto c = commands->poll()) acknowledge = receive(*c) || acknowledge;
      update_plc();
      // At once, not at the next period: the sender is waiting for it (and resending).
      if (acknowledge) publish_status(last_fps, last_sets_per_s);
      if (scan && options.auto_stop_idle_s > 0) {
        const auto paired = pipeline->counters().frames_paired;
        // Before the scan's first paired frame (camera still connecting, clocks not yet
        // estimated) the limit is at least 10 s: a slow start is not the end of a scan.
        const double limit = scan->any_paired ? options.auto_stop_idle_s
                                              : std::max(10.0, options.auto_stop_idle_s);
        if (paired != scan->paired_at_last_check) {
          scan->paired_at_last_check = paired;
          scan->last_progress = Clock::now();
          scan->any_paired = true;
        } else if (std::chrono::duration<double>(Clock::now() - scan->last_progress).count() >
                   limit) {
          log->info("{}: no paired frame for {} s, finishing", scan->name, options.auto_stop_idle_s);
          finish_scan(store::ScanState::kDone);
        }
      }
      if (!scan && pending) apply_pending();
      if (options.exit_after_scan && scans_finished > 0) stop_requested = true;
      const auto now = Clock::now();
      if (watchdog && now - last_ping >= *watchdog / 2) {
        const auto stale = heartbeats.stale(std::chrono::seconds(2));
        if (stale.empty()) {
          notifier.watchdog();
        } else {
          log->error("watchdog withheld: thread(s) not responding: {}", stale.front());
        }
        last_ping = now;
      }
      const double period = config.status_period_s;
      if (std::chrono::duration<double>(now - last_status).count() >= period) {
        const auto c = pipeline->counters();
        const double fps = static_cast<double>(c.frames_in - frames_at_status) /
                           std::chrono::duration<double>(now - last_status).count();
        const double sets_per_s = static_cast<double>(c.sets_fused - sets_at_status) /
                                  std::chrono::duration<double>(now - last_status).count();
        frames_at_status = c.frames_in;
        sets_at_status = c.sets_fused;
        publish_status(fps, sets_per_s);
        notifier.status(status_line());
        last_status = now;
      }
    }
    notifier.stopping("stopping");
    log->info("stopping");
    if (scan) finish_scan(store::ScanState::kDone);
    thermo.reset();  // an open thermography scan is closed done
    pipeline.reset();
    close(sfd);
    return 0;
  }
};

Service::Service(DaemonConfig config, ServiceOptions options)
    : impl_(std::make_unique<Impl>(std::move(config), std::move(options))) {}
Service::~Service() = default;
int Service::run() { return impl_->run(); }

}  // namespace cfrp::daemon
