// cfrp-inspect eval calib: the automatic two-phase hand-eye procedure (calib/auto_procedure.h)
// against the simulated cell (sim/pattern_cell.h) for several pattern placements and random
// start poses; errors against the hidden truth for phase 1, the phase-2 closed form and the
// phase-2 refinement. With --robot loopback --camera aravis the procedure reaches the simulated
// robot and camera through the product's drivers over 127.0.0.1 (robot motion protocol, GigE
// Vision), exactly as `calib auto` does in a cell. cfrp-inspect calib auto: the same procedure
// on a real (or simulated) robot motion server and GigE camera.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

#include "calib/auto_procedure.h"
#include "calib/calibration_file.h"
#include "calib/pattern.h"
#include "drivers/aravis_camera.h"
#include "sim/pattern_cell.h"
#include "sim/pattern_cell_camera.h"
#include "sim/recording.h"
#include "sim/robot_motion_server.h"
#include "sim/sensor.h"
#include "tools/calib_commands.h"
#include "tools/commands.h"

namespace cfrp::tools {
namespace {

using Eigen::Vector3d;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

// The simulated camera as the procedure sees it: renders (or projects) at the robot's true
// pose, then detects with the product's detector.
class SimPatternCamera final : public calib::PatternCamera {
 public:
  SimPatternCamera(sim::PatternCell& cell, std::function<Pose3()> true_pose,
                   const calib::PatternSpec& spec, bool render, double corner_noise_px,
                   std::uint64_t seed)
      : cell_(cell),
        true_pose_(std::move(true_pose)),
        spec_(spec),
        render_(render),
        noise_(corner_noise_px),
        rng_(seed) {}
  std::optional<std::vector<Eigen::Vector2d>> capture() override {
    ++captures_;
    if (!render_) return cell_.corners(true_pose_());
    auto c = calib::detect_pattern(cell_.image(true_pose_()), spec_);
    if (!c) return c;
    std::normal_distribution<double> g(0.0, 1.0);
    for (auto& p : *c) p += noise_ * Eigen::Vector2d(g(rng_), g(rng_));
    return c;
  }
  int captures() const { return captures_; }

 private:
  sim::PatternCell& cell_;
  std::function<Pose3()> true_pose_;
  calib::PatternSpec spec_;
  bool render_;
  double noise_;
  std::mt19937_64 rng_;
  int captures_ = 0;
};

struct EvalCalibArgs {
  int starts = 3;
  std::string placements = "vertical,horizontal,inclined";
  double corner_noise_px = 0.2, robot_noise_mm = 0.05, robot_noise_deg = 0.01;
  std::uint64_t seed = 1;
  std::string json, detector = "render", robot = "inprocess", camera = "inprocess", method = "park",
                    out, truth = "random";
  int cols = 8, rows = 5;
  double spacing_mm = 15;
  int phase2_grid = 1;
};

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  std::string x;
  while (std::getline(ss, x, ','))
    if (!x.empty()) v.push_back(x);
  return v;
}

nlohmann::json errors(const Pose3& X, const Pose3& Y, const Pose3& Xt, const Pose3& Yt) {
  return {{"hand_eye_dt_mm", geometry::translation_distance(X, Xt) * 1e3},
          {"hand_eye_dq_deg", geometry::rotation_angle_between(X, Xt) / kDeg},
          {"pattern_dt_mm", geometry::translation_distance(Y, Yt) * 1e3},
          {"pattern_dq_deg", geometry::rotation_angle_between(Y, Yt) / kDeg}};
}

// The cell calibration file's content from a finished procedure.
calib::CellCalibration cell_calibration_of(const calib::AutoResult& r,
                                           const geometry::CameraIntrinsics& K,
                                           const std::string& method) {
  calib::CellCalibration c;
  c.camera = K;
  c.T_flange_camera = r.refined.T_flange_camera;
  c.T_base_pattern = r.refined.T_base_pattern;
  c.method = "auto two-phase, " + method + " + joint refinement";
  c.samples = r.samples;
  c.rms_px = r.refined.rms_px;
  c.sigma_rotation_deg = r.refined.sigma_flange_camera.rotation_deg;
  c.sigma_translation_mm = r.refined.sigma_flange_camera.translation_mm;
  return c;
}

// The camera driver settings for a pattern camera at the intrinsics' size (Mono8, software
// trigger: one frame per station, exposed after the robot arrived).
drivers::CameraConfig pattern_camera_config(const std::string& id,
                                            const geometry::CameraIntrinsics& K,
                                            bool software_trigger) {
  drivers::CameraConfig cc;
  cc.id = id;
  cc.width = K.width;
  cc.height = K.height;
  cc.format = drivers::PixelFormat::kMono8;
  cc.trigger = software_trigger ? drivers::TriggerMode::kSoftware : drivers::TriggerMode::kFreeRun;
  cc.stream_buffers = 4;
  cc.pool_buffers = 4;
  cc.queue_capacity = 2;
  return cc;
}

calib::AutoCalibrationConfig procedure_config(const geometry::CameraIntrinsics& K,
                                              const calib::PatternSpec& spec,
                                              const std::string& method) {
  calib::AutoCalibrationConfig c;
  c.intrinsics = K;
  c.hand_eye.pattern = spec;
  c.hand_eye.method = calib::parse_hand_eye_method(method);
  c.hand_eye.convention = calib::PoseConvention::kAsGiven;
  return c;
}

void run_eval_calib(const EvalCalibArgs& a) {
  if (a.detector != "render" && a.detector != "project")
    throw UsageError("--detector: '" + a.detector + "' (valid: render, project)");
  if (a.robot != "inprocess" && a.robot != "loopback")
    throw UsageError("--robot: '" + a.robot + "' (valid: inprocess, loopback)");
  if (a.camera != "inprocess" && a.camera != "aravis")
    throw UsageError("--camera: '" + a.camera + "' (valid: inprocess, aravis)");
  if (a.starts < 1) throw UsageError("--starts must be ≥ 1");
  if (a.truth != "random" && a.truth != "sim-cell")
    throw UsageError("--hand-eye-truth: '" + a.truth + "' (valid: random, sim-cell)");
  if (!a.out.empty() && (a.starts != 1 || split(a.placements).size() != 1))
    throw UsageError("--out writes the calibration of one run: give --starts 1 and one placement");
  const auto K = sim::SensorConfig{}.camera;  // the simulator's default sensor camera
  calib::PatternSpec spec{calib::PatternKind::kChessboard, a.cols, a.rows, a.spacing_mm * 1e-3};
  if (auto e = spec.validate(); !e.empty()) throw UsageError(e.front());
  sim::PatternTarget target;
  target.cols = a.cols;
  target.rows = a.rows;
  target.spacing_m = spec.spacing_m;
  std::mt19937_64 rng(a.seed);
  nlohmann::json runs = nlohmann::json::array();
  const char* kStages[] = {"phase1", "phase2_closed", "phase2_refined"};
  const char* kKeys[] = {"hand_eye_dt_mm", "hand_eye_dq_deg", "pattern_dt_mm", "pattern_dq_deg"};
  std::map<std::string, std::map<std::string, std::vector<double>>> acc;
  for (const auto& placement : split(a.placements)) {
    for (int s = 0; s < a.starts; ++s) {
      std::uniform_real_distribution<double> u(-1, 1);
      // Hidden truth: camera ~10 cm in front of the flange, a few degrees off its axis.
      sim::PatternCellConfig cell;
      cell.camera = K;
      cell.target = target;
      cell.corner_noise_px = a.corner_noise_px;
      cell.seed = rng();
      const Vector3d w = geometry::deg_to_rad(8) * Vector3d(u(rng), u(rng), u(rng));
      cell.T_flange_camera = geometry::from_translation_quaternion(
          Vector3d(0.04 * u(rng), 0.04 * u(rng), 0.10 + 0.03 * u(rng)),
          Eigen::Quaterniond(Eigen::AngleAxisd(w.norm(), w.normalized())));
      if (a.truth == "sim-cell") cell.T_flange_camera = sim::CellConfig::default_T_flange_camera();
      cell.T_base_pattern = sim::pattern_placement(
          placement, Vector3d(0.9 + 0.05 * u(rng), 0.05 * u(rng), 0.3 + 0.05 * u(rng)), target);
      const Pose3 start = sim::random_start_pose(cell, rng);
      sim::PatternCell pcell(cell);
      const auto t0 = std::chrono::steady_clock::now();
      calib::AutoResult r;
      int captures = 0, camera_retries = 0;
      auto config = procedure_config(K, spec, a.method);
      config.phase2_grid = a.phase2_grid;
      // Detections are checked by their own PnP fit; the added corner noise must pass it.
      config.max_view_rms_px = std::max(config.max_view_rms_px, 5 * a.corner_noise_px);
      auto progress = [&](const calib::AutoState& st) {
        if (st.stations % 20 == 0)
          std::fprintf(stderr, "\r%s start %d: %s, %d stations", placement.c_str(), s + 1,
                       calib::to_string(st.phase), st.stations);
      };
      // The camera: in-process (SimPatternCamera) or the cell camera as a GigE Vision device on
      // 127.0.0.1 read through the real Aravis driver (rendered images, the driver's frames
      // detected as in a cell; no corner noise added).
      auto run_with = [&](drivers::RobotMotion& robot, std::function<Pose3()> true_pose) {
        if (a.camera == "inprocess") {
          SimPatternCamera cam(pcell, std::move(true_pose), spec, a.detector == "render",
                               a.corner_noise_px, rng());
          calib::AutoCalibration proc(config, robot, cam);
          r = proc.run(progress);
          captures = cam.captures();
          return;
        }
        sim::PatternGvCamera device({}, pcell, std::move(true_pose));
        device.start();
        drivers::AravisCamera camera(pattern_camera_config(device.address(), K, true));
        camera.start();
        calib::DriverPatternCamera cam(camera, spec, true, std::chrono::seconds(2));
        calib::AutoCalibration proc(config, robot, cam);
        r = proc.run(progress);
        camera_retries = cam.retries();
        camera.stop();
        device.stop();
        captures = static_cast<int>(device.frames_served());
        if (device.format_errors() > 0)
          throw std::runtime_error("pattern camera: the driver asked for another size or format");
      };
      if (a.robot == "inprocess") {
        sim::SimulatedRobot robot(start, a.robot_noise_mm * 1e-3, a.robot_noise_deg, rng());
        run_with(robot, [&] { return robot.true_pose(); });
      } else {
        // The real robot motion client against the simulated server over 127.0.0.1 (its noise is
        // repeatability: it reports the pose it reached).
        sim::RobotMotionServerConfig sc;
        sc.time_scale = 0;
        sc.noise_m = a.robot_noise_mm * 1e-3;
        sc.noise_deg = a.robot_noise_deg;
        sc.seed = rng();
        sc.T_base_flange_initial = start;
        sim::RobotMotionServer server(sc);
        server.start();
        drivers::RobotMotionClient client("127.0.0.1", server.port());
        run_with(client, [&] { return server.pose(); });
        server.stop();
      }
      const double seconds =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::fprintf(stderr, "\n");
      const Pose3 &Xt = cell.T_flange_camera, &Yt = cell.T_base_pattern;
      nlohmann::json run = {
          {"placement", placement},
          {"start", s + 1},
          {"stations", r.stations},
          {"samples", r.samples},
          {"phase1_samples", r.phase1_samples},
          {"not_seen", r.not_seen},
          {"bad_detections", r.bad_detections},
          {"captures", captures},
          {"camera_retries", camera_retries},
          {"time_s", seconds},
          {"rms_px", r.refined.rms_px},
          {"truth",
           {{"T_flange_camera", geometry::to_xyz_wxyz(Xt)},
            {"T_base_pattern", geometry::to_xyz_wxyz(Yt)}}},
          {"phase1", errors(r.phase1_T_flange_camera, r.phase1_T_base_pattern, Xt, Yt)},
          {"phase2_closed", errors(r.closed_T_flange_camera, r.closed_T_base_pattern, Xt, Yt)},
          {"phase2_refined", errors(r.refined.T_flange_camera, r.refined.T_base_pattern, Xt, Yt)}};
      // The worst samples of the refinement (a wrong detection or a stale image shows here).
      std::vector<calib::SampleResidual> worst = r.refined.residuals;
      std::sort(worst.begin(), worst.end(),
                [](const auto& x, const auto& y) { return x.rms_px > y.rms_px; });
      worst.resize(std::min<std::size_t>(worst.size(), 3));
      for (const auto& ws : worst)
        run["worst_samples"].push_back(
            {{"id", ws.id}, {"rms_px", ws.rms_px}, {"max_px", ws.max_px}, {"flipped", ws.flipped}});
      run["flipped_samples"] = r.refined.flipped_samples;
      for (const char* st : kStages)
        for (const char* k : kKeys) acc[st][k].push_back(run[st][k].get<double>());
      std::printf(
          "%-10s start %d: %3d stations (%3d samples) %5.1f s | phase 1 %7.2f mm %6.3f° | "
          "closed %6.3f mm %6.4f° | refined %6.3f mm %6.4f°, pattern %6.3f mm | RMS %.3f px\n",
          placement.c_str(), s + 1, r.stations, r.samples, seconds,
          run["phase1"]["hand_eye_dt_mm"].get<double>(),
          run["phase1"]["hand_eye_dq_deg"].get<double>(),
          run["phase2_closed"]["hand_eye_dt_mm"].get<double>(),
          run["phase2_closed"]["hand_eye_dq_deg"].get<double>(),
          run["phase2_refined"]["hand_eye_dt_mm"].get<double>(),
          run["phase2_refined"]["hand_eye_dq_deg"].get<double>(),
          run["phase2_refined"]["pattern_dt_mm"].get<double>(), r.refined.rms_px);
      std::fflush(stdout);
      runs.push_back(run);
      if (!a.out.empty()) {
        calib::write_cell_calibration(cell_calibration_of(r, K, a.method), a.out);
        std::printf("wrote %s\n", a.out.c_str());
      }
    }
  }
  nlohmann::json summary;
  for (const char* st : kStages) {
    for (const char* k : kKeys) {
      const auto& v = acc[st][k];
      double mean = 0, mx = 0;
      for (double x : v) {
        mean += x;
        mx = std::max(mx, x);
      }
      mean /= static_cast<double>(std::max<std::size_t>(1, v.size()));
      summary[st][k] = {{"mean", mean}, {"max", mx}};
    }
  }
  for (const char* st : kStages) {
    std::printf(
        "%-15s hand-eye Δt mean %.3f max %.3f mm, Δq mean %.4f max %.4f°; pattern Δt "
        "mean %.3f max %.3f mm, Δq max %.4f°\n",
        st, summary[st]["hand_eye_dt_mm"]["mean"].get<double>(),
        summary[st]["hand_eye_dt_mm"]["max"].get<double>(),
        summary[st]["hand_eye_dq_deg"]["mean"].get<double>(),
        summary[st]["hand_eye_dq_deg"]["max"].get<double>(),
        summary[st]["pattern_dt_mm"]["mean"].get<double>(),
        summary[st]["pattern_dt_mm"]["max"].get<double>(),
        summary[st]["pattern_dq_deg"]["max"].get<double>());
  }
  const nlohmann::json out = {{"config",
                               {{"starts", a.starts},
                                {"placements", a.placements},
                                {"corner_noise_px", a.corner_noise_px},
                                {"robot_noise_mm", a.robot_noise_mm},
                                {"robot_noise_deg", a.robot_noise_deg},
                                {"seed", a.seed},
                                {"detector", a.detector},
                                {"robot", a.robot},
                                {"camera", a.camera},
                                {"method", a.method}}},
                              {"runs", runs},
                              {"summary", summary}};
  if (!a.json.empty()) {
    std::ofstream f(a.json);
    if (!f) throw std::runtime_error("cannot write " + a.json);
    f << out.dump(2) << "\n";
  }
}

// calib auto on a robot motion server and a GigE Vision camera.
struct AutoArgs {
  std::string robot, camera_id, intrinsics, out, method = "park";
  int cols = 9, rows = 6;
  double spacing_mm = 20;
  std::string pattern = "chessboard";
  std::vector<double> planes_m{0.40, 0.45, 0.50};
  double step_mm = 20, tilt_deg = 20;
  int phase2_grid = 1;
  bool software_trigger = true;
};

void run_calib_auto(const AutoArgs& a) {
  const auto colon = a.robot.rfind(':');
  if (colon == std::string::npos) throw UsageError("--robot: expected HOST:PORT");
  const std::string host = a.robot.substr(0, colon);
  const int port = std::stoi(a.robot.substr(colon + 1));
  calib::PatternSpec spec;
  try {
    spec.kind = calib::parse_pattern_kind(a.pattern);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  spec.cols = a.cols;
  spec.rows = a.rows;
  spec.spacing_m = a.spacing_mm * 1e-3;
  geometry::CameraIntrinsics K;
  {
    std::ifstream f(a.intrinsics);
    if (!f) throw UsageError("--intrinsics: cannot read " + a.intrinsics);
    std::stringstream ss;
    ss << f.rdbuf();
    if (ss.str().find("cfrp-cell-calibration") != std::string::npos) {
      auto c = calib::load_cell_calibration(a.intrinsics);
      if (!c.camera) throw UsageError(a.intrinsics + ": no [camera]");
      K = *c.camera;
    } else {
      K = sim::load_sensor_nominal(a.intrinsics).camera;
    }
  }
  auto config = procedure_config(K, spec, a.method);
  config.plane_distances_m = a.planes_m;
  config.phase1_step_m = a.step_mm * 1e-3;
  config.phase2_tilt_deg = a.tilt_deg;
  config.phase2_grid = a.phase2_grid;
  drivers::RobotMotionClient robot(host, port);
  drivers::AravisCamera camera(pattern_camera_config(a.camera_id, K, a.software_trigger));
  camera.start();
  calib::DriverPatternCamera pcam(camera, spec, a.software_trigger, std::chrono::seconds(2));
  calib::AutoCalibration proc(config, robot, pcam);
  const auto r = proc.run([](const calib::AutoState& st) {
    std::fprintf(stderr, "\r%-45s stations %4d, samples %4zu, not seen %3d",
                 calib::to_string(st.phase), st.stations, st.samples.size(), st.not_seen);
  });
  std::fprintf(stderr, "\n");
  camera.stop();
  std::printf("%d stations, %d samples, refined RMS %.3f px\n", r.stations, r.samples,
              r.refined.rms_px);
  const calib::CellCalibration c = cell_calibration_of(r, K, a.method);
  if (!a.out.empty()) {
    calib::write_cell_calibration(c, a.out);
    std::printf("wrote %s\n", a.out.c_str());
  } else {
    std::printf("%s", calib::format_cell_calibration(c).c_str());
  }
}

}  // namespace

void add_calib_auto_command(CLI::App& calib) {
  auto* c = calib.add_subcommand(
      "auto", "automatic two-phase hand-eye calibration (robot motion server + GigE camera)");
  auto a = std::make_shared<AutoArgs>();
  c->add_option("--robot", a->robot, "robot motion server HOST:PORT (docs/protocols.md)")
      ->required();
  c->add_option("--camera", a->camera_id, "camera id / serial / IP (\"\": first)");
  c->add_option("--intrinsics", a->intrinsics, "sensor.toml or cell calibration with [camera]")
      ->required();
  c->add_option("--pattern", a->pattern, "chessboard | circles")->capture_default_str();
  c->add_option("--cols", a->cols, "inner corners per row")->capture_default_str();
  c->add_option("--rows", a->rows, "inner corner rows")->capture_default_str();
  c->add_option("--spacing-mm", a->spacing_mm, "square size")->capture_default_str();
  c->add_option("--planes-m", a->planes_m, "phase-2 plane distances")->capture_default_str();
  c->add_option("--step-mm", a->step_mm, "phase-1 step")->capture_default_str();
  c->add_option("--tilt-deg", a->tilt_deg, "phase-2 tilt")->capture_default_str();
  c->add_option("--phase2-grid", a->phase2_grid, "phase-2 positions −n…n per axis")
      ->capture_default_str();
  c->add_option("--method", a->method, "closed form")->capture_default_str();
  c->add_option("--out", a->out, "cell calibration file to write");
  c->callback([a] { run_calib_auto(*a); });
}

void add_eval_calib_command(CLI::App& eval) {
  auto* c = eval.add_subcommand("calib",
                                "automatic hand-eye procedure against the simulator's "
                                "ground truth");
  auto a = std::make_shared<EvalCalibArgs>();
  c->add_option("--starts", a->starts, "random start poses per placement")->capture_default_str();
  c->add_option("--placements", a->placements, "vertical,horizontal,inclined")
      ->capture_default_str();
  c->add_option("--corner-noise-px", a->corner_noise_px, "Gaussian corner noise")
      ->capture_default_str();
  c->add_option("--robot-noise-mm", a->robot_noise_mm, "reported-pose noise")
      ->capture_default_str();
  c->add_option("--robot-noise-deg", a->robot_noise_deg, "reported-pose noise")
      ->capture_default_str();
  c->add_option("--seed", a->seed, "seed")->capture_default_str();
  c->add_option("--detector", a->detector,
                "render (images rendered + detected, plus the corner noise) | project (true "
                "corners + noise)")
      ->capture_default_str();
  c->add_option("--robot", a->robot,
                "inprocess (reported pose noisy) | loopback (RobotMotionClient ↔ simulated "
                "server on 127.0.0.1)")
      ->capture_default_str();
  c->add_option("--camera", a->camera,
                "inprocess | aravis (the cell camera as a GigE Vision device on 127.0.0.1, read "
                "through the Aravis driver; images rendered and detected)")
      ->capture_default_str();
  c->add_option("--method", a->method, "closed form seeding the refinement")->capture_default_str();
  c->add_option("--phase2-grid", a->phase2_grid,
                "phase-2 positions −n…n per axis on each plane and orientation")
      ->capture_default_str();
  c->add_option("--hand-eye-truth", a->truth,
                "random (≈ 0.1 m, 8° per run) | sim-cell (the hand-eye of `sim cell`, so that "
                "--out calibrates the simulated scanning cell)")
      ->capture_default_str();
  c->add_option("--out", a->out, "cell calibration file to write (one run only)");
  c->add_option("--json", a->json, "result file");
  c->callback([a] { run_eval_calib(*a); });
}

}  // namespace cfrp::tools
