// `cfrp-inspect eval fibre`: renders sets with the simulator, runs registration → estimation →
// mapping on the *reported* poses (true + noise), and scores against the hidden ground truth.
// Evaluation code: the only place besides the simulator that reads the truth.
#include <unistd.h>

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "calib/sensor_calibration.h"
#include "mapping/angle_lut.h"
#include "mapping/coverage.h"
#include "mapping/deviation.h"
#include "mapping/fibre_estimator.h"
#include "mapping/fibre_mapping.h"
#include "mapping/fusion_map.h"
#include "mapping/registration.h"
#include "mapping/structure_tensor.h"
#include "sim/parts.h"
#include "sim/fibre_field.h"
#include "sim/recording.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/seen_surface.h"
#include "sim/sim_config.h"
#include "store/scan_store.h"
#include "tools/commands.h"
#include "tools/part_args.h"

namespace cfrp::tools {
namespace {

using geometry::Pose3;

struct Stats {
  std::vector<double> v;
  void add(double x) { v.push_back(x); }
  nlohmann::json json() {
    if (v.empty()) return {{"mean", nullptr}, {"p95", nullptr}, {"n", 0}};
    double sum = 0;
    for (double x : v) sum += x;
    std::vector<double> s = v;
    const std::size_t k = std::min(s.size() - 1, static_cast<std::size_t>(0.95 * s.size()));
    std::nth_element(s.begin(), s.begin() + static_cast<long>(k), s.end());
    return {{"mean", sum / v.size()}, {"p95", s[k]}, {"n", v.size()}};
  }
};

// Cramér–Rao bound of the fibre angle at one surface point (reads the truth): the variance of ψ
// (rad²) that an unbiased estimator of (ψ, θ, A, C) reaches from the set's N samples of the
// point, with the renderer's own pixel model (Renderer::expected_electrons) and noise (shot +
// read + quantisation). ψ turns the fibre about the normal, θ tilts it towards the normal, A
// scales the fibre term (texture), C is an additive offset: the cone fit's unknowns. Misregis-
// tration, model bias and the spread of the footprint are not in it. NaN where the information
// is singular (e.g. every sample dark).
double fibre_angle_crb_rad2(const sim::Renderer& renderer, const sim::Sensor& sensor,
                            const std::vector<Pose3>& poses, const std::vector<int>& leds,
                            const Eigen::Vector3d& X, const Eigen::Vector3d& n,
                            const sim::FibreSample& fs) {
  const double e_per_dn = sensor.truth.full_well_e / (std::pow(2.0, sensor.nominal.bit_depth) - 1.0);
  const double quant_var_e2 = e_per_dn * e_per_dn / 12.0;
  const double read_var_e2 = sensor.truth.read_noise_e * sensor.truth.read_noise_e;
  Eigen::Vector3d t = n.cross(fs.direction);
  if (t.norm() < 1e-9) return NAN;
  t.normalize();
  constexpr double h = 1e-4;
  const auto with = [&](double dpsi, double dtheta, double dscale) {
    sim::FibreSample q = fs;
    q.direction = (fs.direction + dpsi * t + dtheta * n).normalized();
    q.texture = fs.texture * (1.0 + dscale);
    return q;
  };
  const sim::FibreSample samples[6] = {with(h, 0, 0), with(-h, 0, 0), with(0, h, 0),
                                       with(0, -h, 0), with(0, 0, h),  with(0, 0, -h)};
  Eigen::Matrix4d F = Eigen::Matrix4d::Zero();
  for (std::size_t i = 0; i < poses.size(); ++i) {
    const double mu = renderer.expected_electrons(poses[i], leds[i], X, n, fs);
    double d[6];
    for (int k = 0; k < 6; ++k) d[k] = renderer.expected_electrons(poses[i], leds[i], X, n, samples[k]);
    const Eigen::Vector4d J((d[0] - d[1]) / (2 * h), (d[2] - d[3]) / (2 * h), (d[4] - d[5]) / (2 * h), 1.0);
    F += J * J.transpose() / (read_var_e2 + std::max(0.0, mu) + quant_var_e2);
  }
  const Eigen::FullPivLU<Eigen::Matrix4d> lu(F);
  if (lu.rank() < 4) return NAN;
  return lu.inverse()(0, 0);
}

struct EvalFibreArgs {
  std::string part = "three_hills", units = "mm", field = "ud30", path = "coverage";
  std::string camera;  // sensor.toml-style file: [camera] and [leds]
  std::string config;  // sim.toml
  double speed_mps = 0.1, pose_noise_mm = 0.05, pose_noise_deg = 0.01;
  std::optional<double> path_blend_mm;  // unset: the config's [path] blend_mm (default 0)
  int pose_window = mapping::RegistrationConfig{}.pose_smoothing_window;
  int pose_degree = mapping::RegistrationConfig{}.pose_smoothing_degree;
  int grid_step = 0;  // 0: the coarsest the default fusion voxel allows
  std::optional<double> lobe_sigma_rad;
  std::string estimator = "motion", registration = "6dof", model = "cone";
  std::string solver = "grid-gauss-newton";  // cone model solver (fibre_estimator.h)
  std::string calibration = "sim";  // sim: technician procedure in the simulator; oracle; none;
                                    // or a calibration file (docs/calibration.md)
  std::string save_calibration;     // write the calibration used (sim or file) here
  bool angle_lut = true;            // apply the calibration's angle LUT, if it has one
  double rotation_deg_s = sim::ScanPathConfig{}.rotation_rate_deg_s;  // --path rotate
  double st_sigma_px = mapping::StructureTensorConfig{}.window_sigma_px;
  double smoothing_gate_deg = mapping::FibreEstimationConfig{}.smoothing_gate_deg;
  int sets = 16, smoothing_radius = 1;
  std::optional<int> smoothing_max_radius;  // default: FibreEstimationConfig's, at least the radius
  double smoothing_target_sigma_deg = mapping::FibreEstimationConfig{}.smoothing_target_sigma_deg;
  double max_residual = mapping::FibreEstimationConfig{}.max_residual;
  int refine_iterations = mapping::ShiftRefinementConfig{}.iterations;   // 0: off
  double refine_sigma_px = mapping::ShiftRefinementConfig{}.smoothing_sigma_px;
  double refine_prior_px = mapping::ShiftRefinementConfig{}.prior_sigma_px;
  int refine_stride_px = mapping::ShiftRefinementConfig{}.stride_px;
  double refine_min_step_px = mapping::ShiftRefinementConfig{}.min_step_px;
  bool residual_weighting = mapping::FibreEstimationConfig{}.residual_weighting;
  std::uint64_t seed = 1;
  std::string json;
  std::optional<double> texture_contrast;  // diagnostics: override the field preset's
  std::optional<double> gap_width_mm;      //   striation contrast, gap width
  std::optional<double> crimp_deg;         //   and weave crimp amplitude
  std::optional<double> waviness_deg;      //   and in-plane waviness (std)
  std::optional<double> patch_deg;         //   and the misalignment patch's angle
  std::optional<double> patch_radius_mm;   //   and radius (adds a patch at the origin)
  // full scan, regional deviation rule (mapping/deviation.h)
  double deviation_radius_mm = mapping::RegionalDeviationConfig{}.smoothing_radius_m * 1e3;
  double deviation_min_area_mm2 = mapping::RegionalDeviationConfig{}.min_region_area_m2 * 1e6;
  double max_tilt_deg = mapping::ConeModel{}.max_tilt_rad * 180.0 / 3.14159265358979323846;
  bool camera_noise = true;                // diagnostics: false renders noise-free images
  std::string dump;     // diagnostic CSV of scored pixels
  int dump_every = 97;  // every k-th scored pixel
  // --full-scan: every frame of the whole path, a set registered every set_stride frames, fused
  // into a FusionMap; coverage against the simulator's seen surface (sim/seen_surface.h).
  bool full_scan = false;
  int set_stride = 4;
  int score_step = 4;            // full scan: score every k-th valid pixel of a set
  double voxel_mm = mapping::FusionMapConfig{}.voxel_size_m * 1e3;
  double seen_spacing_mm = sim::SeenSurfaceConfig{}.sample_spacing_m * 1e3;
  std::string store;             // full scan: write the fused map as a scan into this store
  std::string coverage_faces;    // full scan: CSV per face (area, fused and seen fractions)
  std::string sets_csv;          // full scan: CSV per set (time, reference position, fractions)
  int max_frames = 0;            // full scan: stop after this many frames (0: the whole path)
  std::vector<int> debug_faces;  // full scan: per set, seen / registered / accepted on these faces
};

void run_eval_fibre(const EvalFibreArgs& a) {
  if (a.sets < 0 || (a.sets == 0 && a.save_calibration.empty())) {
    throw UsageError("--sets must be >= 1 (0 only with --save-calibration: calibrate and stop)");
  }
  if (a.estimator != "motion" && a.estimator != "static" && a.estimator != "structure-tensor") {
    throw UsageError("--estimator must be motion, static or structure-tensor (got '" + a.estimator +
                     "')");
  }
  if (a.registration != "6dof" && a.registration != "planar") {
    throw UsageError("--registration must be 6dof or planar (got '" + a.registration + "')");
  }
  sim::SimConfig cfg;
  if (!a.config.empty()) cfg = sim::load_sim_config(a.config, cfg);
  if (!a.camera.empty()) {
    sim::set_nominal(cfg.sensor, sim::load_sensor_nominal(a.camera));
  }
  try {
    cfg.path.kind = sim::parse_path_kind(a.path);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--path: ") + e.what());
  }
  cfg.path.speed_mps = a.speed_mps;
  if (a.path_blend_mm) cfg.path.blend_m = *a.path_blend_mm * 1e-3;
  cfg.path.rotation_rate_deg_s = a.rotation_deg_s;
  cfg.path.standoff_m = cfg.sensor.standoff_m;
  if (a.lobe_sigma_rad) cfg.sensor.lobe_sigma_rad = *a.lobe_sigma_rad;
  cfg.sensor.seed = a.seed;
  cfg.cell.pose_noise_m = a.pose_noise_mm * 1e-3;
  cfg.cell.pose_noise_deg = a.pose_noise_deg;

  PartArg part = load_part(a.part, a.units);
  // A preset field (with the diagnostic overrides) keeps its config: the full scan's deviation
  // check derives the nominal field from it.
  std::unique_ptr<sim::FibreField> field;
  std::optional<sim::FibreFieldConfig> field_cfg;
  if (!std::filesystem::is_regular_file(a.field)) {
    try {
      field_cfg = sim::fibre_field_preset(a.field);
    } catch (const std::invalid_argument&) {
    }
  }
  if (field_cfg) {
    if (a.texture_contrast) field_cfg->texture_contrast = *a.texture_contrast;
    if (a.gap_width_mm) field_cfg->gap_width_mm = *a.gap_width_mm;
    if (a.crimp_deg) field_cfg->crimp_deg = *a.crimp_deg;
    if (a.waviness_deg) field_cfg->waviness_std_deg = *a.waviness_deg;
    if (a.patch_radius_mm) field_cfg->patch.radius_mm = *a.patch_radius_mm;
    if (a.patch_deg) field_cfg->patch.delta_deg = *a.patch_deg;
    if (const auto problems = field_cfg->validate(); !problems.empty()) {
      throw UsageError("--field " + a.field + " with the overrides: " + problems.front());
    }
    field = sim::make_fibre_field(*field_cfg);
  } else {
    if (a.texture_contrast || a.gap_width_mm || a.crimp_deg || a.waviness_deg || a.patch_deg ||
        a.patch_radius_mm) {
      throw UsageError("--texture-contrast / --gap-width-mm / --crimp-deg / --waviness-deg / "
                       "--patch-deg / --patch-radius-mm need a preset --field");
    }
    field = load_field(a.field, part.mesh);
  }
  const sim::Sensor sensor = sim::make_sensor(cfg.sensor);
  const sim::Trajectory traj = sim::plan_path(part.mesh, sensor.nominal.camera, cfg.path);
  const sim::RayCaster caster(part.mesh);
  const sim::Renderer renderer(caster, *field, sensor);
  const geometry::PinholeCamera camera(sensor.nominal.camera);
  const geometry::PinholeCamera pinhole = camera.undistorted();

  mapping::RegistrationConfig rc;
  rc.set_size = sensor.nominal.ring.count;
  rc.pose_smoothing_window = a.pose_window;
  rc.pose_smoothing_degree = a.pose_degree;
  // The structure tensor needs the full pixel grid (image gradients).
  rc.grid_step_px = a.grid_step > 0              ? a.grid_step
                    : a.estimator == "structure-tensor" ? 1
                    : mapping::grid_step_for_voxel(a.voxel_mm * 1e-3, sensor.nominal.standoff_m,
                                                   sensor.nominal.camera.fx);
  if (const auto problems = rc.validate(); !problems.empty()) {
    std::string msg = "registration (--pose-window, --pose-degree, the sensor's LED count):";
    for (const auto& p : problems) msg += " " + p + ";";
    throw UsageError(msg);
  }
  mapping::Registration reg(part.mesh, camera, rc);
  mapping::FibreEstimationConfig ec;
  ec.kind = a.estimator == "static" ? mapping::FibreEstimatorKind::kStatic
                                    : mapping::FibreEstimatorKind::kMotion;
  ec.led_positions_camera = sensor.nominal.led_positions_camera;  // nominal: the datasheet
  ec.saturation_dn = std::pow(2.0, sensor.nominal.bit_depth) - 1;
  ec.smoothing_radius_px = a.smoothing_radius;
  ec.smoothing_gate_deg = a.smoothing_gate_deg;
  if (a.smoothing_max_radius) ec.smoothing_max_radius_px = *a.smoothing_max_radius;
  ec.smoothing_target_sigma_deg = a.smoothing_target_sigma_deg;
  ec.max_residual = a.max_residual;
  ec.refinement.iterations = a.refine_iterations;
  ec.refinement.smoothing_sigma_px = a.refine_sigma_px;
  ec.refinement.prior_sigma_px = a.refine_prior_px;
  ec.refinement.stride_px = a.refine_stride_px;
  ec.refinement.min_step_px = a.refine_min_step_px;
  ec.residual_weighting = a.residual_weighting;
  if (const auto errors = ec.refinement.validate(); !errors.empty()) {
    throw UsageError("--refine-iterations / --refine-sigma-px: " + errors.front());
  }
  if (a.smoothing_radius < 0 || a.smoothing_radius > 8 ||
      !(a.smoothing_gate_deg > 0 && a.smoothing_gate_deg <= 180)) {
    throw UsageError("--smoothing-radius must be in [0, 8] and --smoothing-gate-deg in (0, 180]");
  }
  if (ec.smoothing_max_radius_px < 0 || ec.smoothing_max_radius_px > 8 ||
      !(ec.smoothing_target_sigma_deg > 0 && ec.smoothing_target_sigma_deg <= 10)) {
    throw UsageError("--smoothing-max-radius must be in [0, 8] and "
                     "--smoothing-target-sigma-deg in (0, 10]");
  }
  if (a.model == "cone") {
    ec.model = mapping::FibreModel::kCone;
  } else if (a.model == "half-vector") {
    ec.model = mapping::FibreModel::kHalfVector;
  } else if (a.model == "harmonic") {
    ec.model = mapping::FibreModel::kHarmonic;
  } else {
    throw UsageError("--model must be cone, half-vector or harmonic (got '" + a.model + "')");
  }
  ec.emission_exponent = sensor.nominal.ring.emission_exponent;
  ec.standoff_m = sensor.nominal.standoff_m;
  ec.cone.max_tilt_rad = geometry::deg_to_rad(a.max_tilt_deg);
  const auto solver = mapping::cone_solver_from_string(a.solver);
  if (!solver) {
    throw UsageError("--solver must be gauss-newton, grid-gauss-newton or grid (got '" + a.solver + "')");
  }
  ec.cone.solver = *solver;
  mapping::SurfaceFilterConfig fc;
  fc.min_distance_m = cfg.sensor.standoff_m - 0.03;
  fc.max_distance_m = cfg.sensor.standoff_m + 0.03;
  const auto cal0 = std::chrono::steady_clock::now();
  std::optional<calib::SensorCalibration> cal;
  if (a.calibration == "sim") {
    cal = calib::calibrate_in_simulator(sensor, camera, ec, fc);
  } else if (a.calibration == "oracle") {
    // Diagnostics only: the hidden truth in place of the calibrations (no angle LUT).
    calib::apply_sensor_truth(sensor, ec);
  } else if (a.calibration != "none") {
    if (!std::filesystem::is_regular_file(a.calibration)) {
      throw UsageError("--calibration must be sim, oracle, none or a calibration file (got '" +
                       a.calibration + "')");
    }
    cal = calib::load_sensor_calibration(a.calibration);
  }
  mapping::AngleLut lut;
  if (cal) {
    try {
      calib::apply_calibration(*cal, ec);
    } catch (const std::invalid_argument& e) {
      throw UsageError("--calibration " + a.calibration + ": " + e.what());
    }
    if (!a.save_calibration.empty()) calib::save_sensor_calibration(*cal, a.save_calibration);
    // The LUT belongs to the estimator it was measured with; the structure tensor has none.
    if (a.angle_lut && a.estimator != "structure-tensor" && !cal->angle_lut.empty()) {
      if (cal->lut_model != a.model) {
        std::fprintf(stderr, "note: the calibration's angle LUT was measured with the %s model, "
                     "not %s: not applied\n", cal->lut_model.c_str(), a.model.c_str());
      } else {
        lut = cal->angle_lut;
      }
    }
  } else if (!a.save_calibration.empty()) {
    throw UsageError("--save-calibration needs --calibration sim or a file");
  }
  const double calibration_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - cal0).count();
  std::fprintf(stderr, "calibration (%s, %.1f s): black %.1f DN, vignetting %.3f %.3f, sigma %.3f rad, "
               "kappa %.3f, gains", a.calibration.c_str(), calibration_s, ec.black_level_dn,
               ec.vignetting_r2, ec.vignetting_r4, ec.cone.lobe_sigma_rad, ec.cone.diffuse_ratio);
  for (double g : ec.led_gains) std::fprintf(stderr, " %.4f", g);
  double lut_max = 0;
  for (double b : lut.bias_rad) lut_max = std::max(lut_max, std::abs(b));
  std::fprintf(stderr, "; angle LUT %s (max |bias| %.3f deg)\n", lut.empty() ? "none" : "applied",
               geometry::rad_to_deg(lut_max));
  if (a.sets == 0) {
    std::printf("calibration written to %s\n", a.save_calibration.c_str());
    return;
  }
  mapping::StructureTensorConfig stc;
  stc.window_sigma_px = a.st_sigma_px;

  const int n = rc.set_size;
  const double fps = sensor.nominal.fps_hz;
  const double path_s = geometry::to_seconds(traj.duration());
  if (a.full_scan && (a.set_stride < 1 || a.score_step < 1)) {
    throw UsageError("--set-stride and --score-step must be >= 1");
  }
  // Bursts of consecutive frames spread over the path; a full scan is one burst of every frame.
  // A burst's first set closes after `warmup` frames: the set and the pose window before it, as
  // in a continuous scan (the images of the frames before the set are rendered too: the
  // registration takes frames, not poses).
  const int bursts = a.full_scan ? 1 : std::min(a.sets, 8);
  const int per_burst = a.full_scan ? 0 : (a.sets + bursts - 1) / bursts;
  const int warmup = a.full_scan ? n : std::max(n, rc.pose_smoothing_window);
  const int scan_frames =
      static_cast<int>(std::floor((path_s - sensor.nominal.exposure_s) * fps));
  const int burst_frames =
      a.full_scan ? (a.max_frames > 0 ? std::min(a.max_frames, scan_frames) : scan_frames)
                  : warmup + per_burst - 1;
  const double burst_span = a.full_scan ? path_s : (warmup + per_burst) / fps;
  if (path_s < burst_span || burst_frames < n) {
    throw UsageError("the path is shorter than one burst of frames");
  }
  const int max_sets = a.full_scan ? std::numeric_limits<int>::max() : a.sets;
  std::optional<mapping::FusionMap> map;
  std::optional<sim::SeenSurface> seen;
  std::vector<sim::FrameTruth> truth_ring;
  if (a.full_scan) {
    mapping::FusionMapConfig mc;
    mc.voxel_size_m = a.voxel_mm * 1e-3;
    mc.max_inclination_deg = fc.max_inclination_deg;
    mc.min_distance_m = fc.min_distance_m;
    mc.max_distance_m = fc.max_distance_m;
    sim::SeenSurfaceConfig sc;
    sc.sample_spacing_m = a.seen_spacing_mm * 1e-3;
    sc.max_inclination_deg = fc.max_inclination_deg;
    sc.min_distance_m = fc.min_distance_m;
    sc.max_distance_m = fc.max_distance_m;
    sc.occlusion_tolerance_m = rc.occlusion_tolerance_m;
    try {
      map.emplace(mc);
      seen.emplace(part.mesh, sc);
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--voxel-mm / --seen-spacing-mm: ") + e.what());
    }
    truth_ring.resize(static_cast<std::size_t>(n));
  }
  std::ofstream sets_csv;
  if (!a.sets_csv.empty()) {
    sets_csv.open(a.sets_csv);
    if (!sets_csv) throw std::runtime_error("cannot write " + a.sets_csv);
    sets_csv << "set,frame,t_s,x,y,z,valid_fraction,accepted_fraction,smoothed,seen_mm2,fused_voxels,"
                "rej_incl,rej_dist,rej_res,rej_mod,rej_dark,rej_sat,rej_ill,axis_z\n";
  }
  const Pose3 T_part_base = cfg.cell.T_base_part.inverse();
  const Pose3 T_camera_flange = cfg.cell.T_flange_camera.inverse();
  std::mt19937_64 rng(a.seed * 31 + 7);

  Stats reg_px, az_flat, az_curved, az_all, o3d;
  Stats crb_flat, crb_curved;  // Cramér–Rao bound of the mean azimuth error, every 7th pixel
  double valid_fraction_sum = 0, accepted_fraction_sum = 0, compute_s = 0;
  int sets_done = 0, sets_smoothed = 0;
  std::uint64_t rej_mod = 0, rej_incl = 0, rej_dist = 0, rej_sat = 0, registered = 0;
  std::uint64_t rej_res = 0, rej_dark = 0, rej_ill = 0;
  mapping::RegisteredSet set;
  mapping::SampleLocations where;
  mapping::FibreMeasurements meas;
  mapping::RegistrationRefiner refiner;
  int sets_refined = 0, refine_steps = 0;
  Stats residual_start, residual_end;  // refinement subset's rms residual at the first / last step
  cv::Mat image;
  std::ofstream dump;
  std::uint64_t scored = 0;
  if (!a.dump.empty()) {
    dump.open(a.dump);
    if (!dump) throw std::runtime_error("cannot write " + a.dump);
    dump << "set,u,v,flat,nx,ny,nz,true_az,est_az,mod,residual,coverage,texture,true_tilt_deg,est_tilt_deg";
    for (int i = 0; i < n; ++i) dump << ",I" << i;
    for (int i = 0; i < n; ++i) dump << ",led" << i;
    dump << "\n";
  }
  // The true poses (and, in a full scan, the rendered truth) of the last n frames, by j mod n.
  std::vector<Pose3> true_pose(static_cast<std::size_t>(n));
  std::vector<Pose3> crb_poses;
  std::vector<int> crb_leds;
  // The window each scored pixel's average used, (2r + 1)² px, and the estimator's own
  // prediction of its noise (FibreMeasurements::sigma_rad, as a mean |error|: σ √(2/π)).
  Stats window_px, predicted_flat, predicted_curved;
  const auto ring = [n](int k) { return static_cast<std::size_t>(k % n); };
  std::uint64_t frame_id = 0;
  int frames_rendered = 0;
  for (int b = 0; b < bursts && sets_done < max_sets; ++b) {
    const double t0 = a.full_scan ? 0.0 : (path_s - burst_span) * (b + 0.5) / bursts;
    const int frames = burst_frames;
    for (int j = 0; j < frames && sets_done < max_sets; ++j, ++frame_id) {
      const double t_mid = t0 + j / fps + 0.5 * sensor.nominal.exposure_s;
      const Pose3 T_true = traj.at(geometry::from_seconds(t_mid));
      true_pose[ring(j)] = T_true;
      const int led = static_cast<int>(frame_id % static_cast<std::uint64_t>(n));
      renderer.render(T_true, led, frame_id, sim::RenderOptions{a.camera_noise, 2, a.full_scan},
                      image, a.full_scan ? &truth_ring[ring(j)] : nullptr);
      ++frames_rendered;
      const Pose3 T_base_flange = cfg.cell.T_base_part * T_true * T_camera_flange;
      const Pose3 reported = sim::perturb_pose(T_base_flange, rng, cfg.cell.pose_noise_m,
                                               geometry::deg_to_rad(cfg.cell.pose_noise_deg));
      mapping::PosedImage pi{image, T_part_base * reported * cfg.cell.T_flange_camera, led, frame_id};
      const auto c0 = std::chrono::steady_clock::now();
      if (reg.add_frame(pi) != mapping::SetStatus::kOk) throw std::runtime_error("frame rejected");
      if (j < warmup - 1 || (a.full_scan && (j - (n - 1)) % a.set_stride != 0)) {
        compute_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - c0).count();
        continue;
      }
      const auto st = a.registration == "6dof" ? reg.register_latest(set, &where)
                                               : reg.register_latest_planar(set, &where);
      if (st != mapping::SetStatus::kOk) throw std::runtime_error(mapping::to_string(st));
      if (a.estimator == "structure-tensor") {
        mapping::estimate_fibres_structure_tensor(set, pinhole, stc, fc, meas);
      } else {
        if (a.registration == "6dof") {
          mapping::ShiftRefinementStats rs;
          refiner.estimate(reg, set, ec, fc, meas, &where, &rs);
          refine_steps += rs.iterations;
          if (rs.applied) {
            ++sets_refined;
            residual_start.add(rs.rms_residual_start);
            residual_end.add(rs.rms_residual);
          }
        } else {
          mapping::estimate_fibres(set, ec, fc, meas);
        }
        mapping::apply_angle_lut(lut, set, meas);
      }
      if (map) {
        map->insert_set(set, meas,
                        static_cast<std::int64_t>(std::llround(t_mid * 1e9)), /*threads=*/2);
      }
      compute_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - c0).count();
      ++sets_done;
      if (set.poses_smoothed) ++sets_smoothed;

      // Score against the truth.
      const int first = j - n + 1;
      const Pose3& T_ref_true = true_pose[ring(first + n / 2)];
      if (seen) {
        std::vector<const sim::FrameTruth*> tf;
        std::vector<Pose3> tp;
        for (int i = 0; i < n; ++i) {
          tf.push_back(&truth_ring[ring(first + i)]);
          tp.push_back(true_pose[ring(first + i)]);
        }
        std::vector<float> before;
        if (!a.debug_faces.empty()) before = seen->face_fraction();
        seen->add_set(tf, tp, camera, n / 2);
        if (!a.debug_faces.empty()) {
          const std::vector<float> after = seen->face_fraction();
          for (const int df : a.debug_faces) {
            if (df < 0 || static_cast<std::size_t>(df) >= after.size()) continue;
            std::size_t n_reg = 0, n_acc = 0;
            for (std::size_t p = 0; p < set.triangle_id.size(); ++p) {
              if (set.triangle_id[p] != df) continue;
              n_reg += set.valid[p] != 0;
              n_acc += meas.valid[p] != 0;
            }
            const std::size_t fdf = static_cast<std::size_t>(df);
            if (after[fdf] > before[fdf] || n_reg > 0) {
              std::fprintf(stderr, "\n  debug set %d face %d: seen %.3f -> %.3f, registered %zu px, "
                           "accepted %zu px\n", sets_done, df, before[fdf], after[fdf], n_reg, n_acc);
            }
          }
        }
        if (sets_csv.is_open()) {
          const Eigen::Vector3d c = T_ref_true.translation();
          const double npx = static_cast<double>(set.width) * set.height;
          sets_csv << sets_done << ',' << j << ',' << t_mid << ',' << c.x() << ',' << c.y() << ','
                   << c.z() << ',' << set.num_valid / npx << ',' << meas.accepted / npx << ','
                   << set.poses_smoothed << ',' << seen->seen_area_m2() * 1e6 << ','
                   << map->num_voxels() << ',' << meas.rejected_inclination / npx << ','
                   << meas.rejected_distance / npx << ',' << meas.rejected_residual / npx << ','
                   << meas.rejected_low_modulation / npx << ',' << meas.rejected_dark / npx << ','
                   << meas.rejected_saturated / npx << ',' << meas.rejected_ill_conditioned / npx
                   << ',' << T_ref_true.linear()(2, 2) << '\n';
        }
      }
      const auto& K = pinhole.intrinsics();
      const std::size_t np = static_cast<std::size_t>(set.width) * set.height;
      valid_fraction_sum += static_cast<double>(set.num_valid) / static_cast<double>(np);
      accepted_fraction_sum += static_cast<double>(meas.accepted) / static_cast<double>(np);
      rej_mod += meas.rejected_low_modulation;
      rej_incl += meas.rejected_inclination;
      rej_dist += meas.rejected_distance;
      rej_sat += meas.rejected_saturated;
      rej_res += meas.rejected_residual;
      rej_dark += meas.rejected_dark;
      rej_ill += meas.rejected_ill_conditioned;
      registered += meas.registered;
      const std::size_t step = a.full_scan ? static_cast<std::size_t>(a.score_step) : 1;
      for (std::size_t p = 0; p < np; p += step) {
        if (!set.valid[p]) continue;
        const Eigen::Vector2i uv_ref = set.reference_pixel(p);
        const int u = uv_ref.x(), v = uv_ref.y();
        const Eigen::Vector3d ray = T_ref_true.linear() *
            Eigen::Vector3d((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0).normalized();
        const sim::RayHit hit = caster.intersect(T_ref_true.translation().cast<float>(), ray.cast<float>());
        if (hit.face < 0) continue;
        const auto& f = part.mesh.faces()[static_cast<std::size_t>(hit.face)];
        const double b1 = hit.u, b2 = hit.v, b0 = 1 - b1 - b2;
        const Eigen::Vector3d Xt = b0 * part.mesh.vertices()[f[0]].cast<double>() +
                                   b1 * part.mesh.vertices()[f[1]].cast<double>() +
                                   b2 * part.mesh.vertices()[f[2]].cast<double>();
        if ((Xt - set.point[p].cast<double>()).norm() > 0.002) continue;  // a depth edge
        // Registration error in every image of the set (sampled every 7th pixel).
        if (p % 7 == 0) {
          for (int i = 0; i < n; ++i) {
            const Eigen::Vector2f uv = where.uv[p * n + i];
            const auto tr = camera.project(true_pose[ring(first + i)].inverse() * Xt);
            if (tr && uv.allFinite()) reg_px.add((uv.cast<double>() - *tr).norm());
          }
        }
        if (!meas.valid[p]) continue;
        const auto& cn = part.mesh.corner_normals();
        const std::size_t corner0 = 3 * static_cast<std::size_t>(hit.face);
        const Eigen::Vector3d nt = (b0 * cn[corner0].cast<double>() +
                                    b1 * cn[corner0 + 1].cast<double>() +
                                    b2 * cn[corner0 + 2].cast<double>()).normalized();
        const sim::FibreSample fs = field->sample(Xt, nt, hit.face);
        if (fs.coverage < 0.5) continue;  // a gap: no fibre to score against
        const Eigen::Vector3d fe = meas.direction[p].cast<double>();
        const double az = std::abs(mapping::xy_azimuth_deg(fe) - mapping::xy_azimuth_deg(fs.direction));
        const double az_err = std::min(az, 180.0 - az);
        const bool flat = nt.z() > std::cos(geometry::deg_to_rad(2.0));
        if (dump.is_open() && scored++ % static_cast<std::uint64_t>(std::max(1, a.dump_every)) == 0) {
          dump << sets_done << ',' << u << ',' << v << ',' << flat << ',' << nt.x() << ',' << nt.y()
               << ',' << nt.z() << ',' << mapping::xy_azimuth_deg(fs.direction) << ','
               << mapping::xy_azimuth_deg(fe) << ',' << meas.modulation[p] << ','
               << meas.residual[p] << ',' << fs.coverage
               << ',' << fs.texture << ','
               << geometry::rad_to_deg(std::asin(std::clamp(fs.direction.dot(nt), -1.0, 1.0))) << ','
               << geometry::rad_to_deg(meas.tilt_rad[p]);
          for (int i = 0; i < n; ++i) dump << ',' << set.value(p, i);
          for (int i = 0; i < n; ++i) dump << ',' << set.led[i];
          dump << '\n';
        }
        if (p % 7 == 0 && a.estimator != "structure-tensor") {
          std::vector<Pose3>& poses = crb_poses;
          std::vector<int>& leds = crb_leds;
          poses.resize(static_cast<std::size_t>(n));
          leds.resize(static_cast<std::size_t>(n));
          for (int i = 0; i < n; ++i) {
            poses[static_cast<std::size_t>(i)] = true_pose[ring(first + i)];
            leds[static_cast<std::size_t>(i)] = set.led[static_cast<std::size_t>(i)];
          }
          const double var = fibre_angle_crb_rad2(renderer, sensor, poses, leds, Xt, nt, fs);
          // Mean |error| of a Gaussian, the smoothing window's pixels taken as independent
          // looks at the same fibre.
          const double window = std::pow((2.0 * meas.window_radius_px[p] + 1.0) * set.step, 2);
          if (std::isfinite(var)) {
            (flat ? crb_flat : crb_curved).add(geometry::rad_to_deg(
                std::sqrt(2.0 / M_PI * var / window)));
          }
        }
        window_px.add(std::pow((2.0 * meas.window_radius_px[p] + 1.0) * set.step, 2));
        if (meas.sigma_rad[p] > 0) {
          (flat ? predicted_flat : predicted_curved)
              .add(geometry::rad_to_deg(std::sqrt(2.0 / M_PI) * meas.sigma_rad[p]));
        }
        (flat ? az_flat : az_curved).add(az_err);
        az_all.add(az_err);
        o3d.add(geometry::rad_to_deg(std::acos(std::min(1.0, std::abs(fe.dot(fs.direction))))));
      }
      if (a.full_scan) {
        std::fprintf(stderr, "\r  frame %d / %d, %d sets", j + 1, frames, sets_done);
      } else {
        std::fprintf(stderr, "\r  %d / %d sets", sets_done, a.sets);
      }
    }
  }
  std::fprintf(stderr, "\n");
  nlohmann::json j{
      {"part", part.label}, {"field", a.field}, {"path", a.path}, {"speed_mps", a.speed_mps}, {"path_blend_mm", cfg.path.blend_m * 1e3},
      {"estimator", a.estimator}, {"model", a.model}, {"solver", a.solver}, {"calibration", a.calibration},
      {"lobe_sigma_rad_calibrated", ec.cone.lobe_sigma_rad}, {"registration", a.registration},
      {"lobe_sigma_rad", cfg.sensor.lobe_sigma_rad}, {"pose_noise_mm", a.pose_noise_mm},
      {"pose_noise_deg", a.pose_noise_deg}, {"pose_window", rc.pose_smoothing_window}, {"pose_degree", rc.pose_smoothing_degree}, {"seed", a.seed}, {"width", camera.width()},
      {"height", camera.height()}, {"grid_step_px", rc.grid_step_px}, {"leds", n}, {"smoothing_radius_px", a.smoothing_radius},
      {"smoothing_gate_deg", ec.smoothing_gate_deg},
      {"smoothing_max_radius_px", ec.smoothing_max_radius_px},
      {"smoothing_target_sigma_deg", ec.smoothing_target_sigma_deg},
      {"sets", sets_done},
      {"sets_pose_smoothed", sets_smoothed},
      {"refinement", {{"iterations", a.refine_iterations}, {"sigma_px", a.refine_sigma_px}, {"prior_px", a.refine_prior_px}, {"stride_px", a.refine_stride_px}, {"min_step_px", a.refine_min_step_px},
                      {"sets_refined", sets_refined}, {"steps", refine_steps},
                      {"subset_rms_residual_first_step", residual_start.json()},
                      {"subset_rms_residual_last_step", residual_end.json()}}},
      {"residual_weighting", a.residual_weighting},
      {"valid_pixel_fraction", valid_fraction_sum / std::max(1, sets_done)},
      {"accepted_pixel_fraction", accepted_fraction_sum / std::max(1, sets_done)},
      {"registration_px", reg_px.json()},
      {"azimuth_error_deg", {{"flat", az_flat.json()}, {"curved", az_curved.json()}, {"all", az_all.json()}}},
      {"orientation3d_error_deg", o3d.json()},
      {"cramer_rao_azimuth_deg", {{"flat", crb_flat.json()}, {"curved", crb_curved.json()},
                                  {"window_px", window_px.json()}}},
      {"predicted_noise_error_deg", {{"flat", predicted_flat.json()}, {"curved", predicted_curved.json()}}},
      {"rejected", {{"registered", registered}, {"low_modulation", rej_mod}, {"inclination", rej_incl},
                    {"distance", rej_dist}, {"saturated", rej_sat}, {"residual", rej_res},
                    {"dark", rej_dark}, {"ill_conditioned", rej_ill}}},
      {"max_tilt_deg", a.max_tilt_deg}, {"rotation_deg_s", a.rotation_deg_s},
      {"angle_lut", {{"applied", !lut.empty()}, {"max_bias_deg", geometry::rad_to_deg(lut_max)}}},
      {"calibration_s", calibration_s},
      {"sets_per_second", sets_done / std::max(1e-9, compute_s)}};
  const auto num = [](const nlohmann::json& x) { return x.is_null() ? NAN : x.get<double>(); };
  std::printf("eval fibre: %s, field %s, path %s at %.3f m/s, %s estimator, %s registration\n",
              part.label.c_str(), a.field.c_str(), a.path.c_str(), a.speed_mps,
              a.estimator.c_str(), a.registration.c_str());
  std::printf("  sets %d, valid pixels %.1f %%, accepted %.1f %%\n", sets_done,
              100 * j["valid_pixel_fraction"].get<double>(), 100 * j["accepted_pixel_fraction"].get<double>());
  std::printf("  rejected: modulation %.1f %%, residual %.1f %%, inclination %.1f %%, distance %.1f %%, "
              "saturated %.1f %% of registered\n", 100.0 * rej_mod / std::max<std::uint64_t>(1, registered),
              100.0 * rej_res / std::max<std::uint64_t>(1, registered),
              100.0 * rej_incl / std::max<std::uint64_t>(1, registered),
              100.0 * rej_dist / std::max<std::uint64_t>(1, registered),
              100.0 * rej_sat / std::max<std::uint64_t>(1, registered));
  std::printf("  registration error  mean %.3f px  p95 %.3f px\n", num(j["registration_px"]["mean"]),
              num(j["registration_px"]["p95"]));
  for (const char* k : {"flat", "curved", "all"}) {
    const auto& s = j["azimuth_error_deg"][k];
    std::printf("  azimuth error %-6s mean %.3f deg  p95 %.3f deg  (n %zu)\n", k, num(s["mean"]),
                num(s["p95"]), s["n"].get<std::size_t>());
  }
  std::printf("  Cramer-Rao bound (camera noise, mean window %.1f px)  flat %.3f deg  curved %.3f deg\n",
              num(j["cramer_rao_azimuth_deg"]["window_px"]["mean"]),
              num(j["cramer_rao_azimuth_deg"]["flat"]["mean"]),
              num(j["cramer_rao_azimuth_deg"]["curved"]["mean"]));
  std::printf("  estimator's predicted noise error  flat %.3f deg  curved %.3f deg\n",
              num(j["predicted_noise_error_deg"]["flat"]["mean"]),
              num(j["predicted_noise_error_deg"]["curved"]["mean"]));
  std::printf("  3D orientation error mean %.3f deg  p95 %.3f deg\n",
              num(j["orientation3d_error_deg"]["mean"]), num(j["orientation3d_error_deg"]["p95"]));
  std::printf("  registration + estimation: %.1f sets/s (single thread)\n", j["sets_per_second"].get<double>());
  if (map) {
    // Coverage of the fused map (mapping/coverage.h) against the area the simulator says the
    // scan saw (sim/seen_surface.h).
    const mapping::CoverageReport cov = mapping::compute_coverage(part.mesh, *map);
    const double seen_m2 = seen->seen_area_m2();
    const double rel = seen_m2 > 0 ? (cov.covered_area_m2 - seen_m2) / seen_m2 : NAN;
    const auto& mc = map->counters();
    j["full_scan"] = {{"frames", frames_rendered},
                      {"set_stride", a.set_stride},
                      {"path_s", path_s},
                      {"voxel_mm", a.voxel_mm},
                      {"voxels", map->num_voxels()},
                      {"measurements_offered", mc.offered},
                      {"measurements_accepted", mc.accepted},
                      {"part_area_mm2", cov.total_area_m2 * 1e6},
                      {"fused_coverage_mm2", cov.covered_area_m2 * 1e6},
                      {"fused_coverage_fraction", cov.fraction},
                      {"seen_area_mm2", seen_m2 * 1e6},
                      {"seen_fraction", seen_m2 / std::max(1e-300, seen->total_area_m2())},
                      {"seen_samples", seen->num_samples()},
                      {"seen_spacing_mm", a.seen_spacing_mm},
                      {"coverage_relative_error", rel},
                      {"uncovered_regions", cov.regions.size()}};
    std::printf("  full scan: %d frames over %.1f s, %d sets, %zu voxels\n", frames_rendered,
                path_s, sets_done, map->num_voxels());
    std::printf("  coverage: fused %.1f mm2 (%.2f %% of the part), seen by the scan (truth) %.1f "
                "mm2: relative difference %+.3f %%\n",
                cov.covered_area_m2 * 1e6, 100 * cov.fraction, seen_m2 * 1e6, 100 * rel);
    // With a misalignment patch in a preset field: the fused map against the nominal field (the
    // same preset without the patch, written and read back as a per-face PLY, as a plant would
    // get it from its draping simulation), failing where δ > half the patch angle; the truth is
    // the seen area where the true field deviates from that nominal by more than the same bound.
    const std::optional<sim::FibreFieldConfig>& preset = field_cfg;
    if (preset && preset->patch.radius_mm > 0) {
      sim::FibreFieldConfig nominal_cfg = *preset;
      nominal_cfg.patch.radius_mm = 0;
      const auto nominal_field = sim::make_fibre_field(nominal_cfg);
      const std::filesystem::path ply =
          std::filesystem::temp_directory_path() /
          ("cfrp-eval-nominal-" + std::to_string(::getpid()) + ".ply");
      sim::write_fibre_field(ply, part.mesh, *nominal_field);
      const mapping::NominalField nominal = mapping::load_nominal_field(ply, part.mesh);
      std::filesystem::remove(ply);
      mapping::DeviationConfig dc;
      dc.tolerance_deg = 0.5 * std::abs(preset->patch.delta_deg);
      const mapping::DeviationReport dev = mapping::compute_deviation(part.mesh, *map, nominal, dc);
      const double tol = geometry::deg_to_rad(dc.tolerance_deg);
      const double truth_m2 = seen->seen_area_m2_where(
          [&](const Eigen::Vector3f& p, const Eigen::Vector3f& nrm, std::int32_t face) {
            const Eigen::Vector3f d =
                field->sample(p.cast<double>(), nrm.cast<double>(), face).direction.cast<float>();
            return mapping::axial_deviation_rad(
                       d, nominal.nearest(static_cast<std::size_t>(face), d, nrm), nrm) > tol;
          });
      // The nominal field's axis at a point nearest to d: a fabric's other yarn family when that
      // is nearer (a rotated weave shows the other family where the tows moved).
      const auto nominal_axis_at = [&](const Eigen::Vector3d& pd, const Eigen::Vector3d& nd,
                                       std::int32_t face, const Eigen::Vector3f& d) {
        const sim::FibreSample ns = nominal_field->sample(pd, nd, face);
        const Eigen::Vector3f f = ns.direction.cast<float>(), o = ns.other_direction.cast<float>();
        return Eigen::Vector3f(mapping::nearer_axis(d, f, o, nd.cast<float>()));
      };
      // The patch alone: where the true field deviates from the same field without the patch
      // (point by point; the waviness, common to both, cancels) — the patch's seen area.
      const auto patch_only = [&](const Eigen::Vector3f& p, const Eigen::Vector3f& nrm,
                                  std::int32_t face) {
        const Eigen::Vector3d pd = p.cast<double>(), nd = nrm.cast<double>();
        const Eigen::Vector3f d = field->sample(pd, nd, face).direction.cast<float>();
        return mapping::axial_deviation_rad(d, nominal_axis_at(pd, nd, face, d), nrm) > tol;
      };
      const double patch_truth_m2 = seen->seen_area_m2_where(patch_only);
      // Regional rule (mapping/deviation.h) on the map, and the same rule's regions of the truth
      // on the same voxels (true field at the voxel's point; no smoothing: the truth has no noise).
      const std::vector<mapping::DeviationSample> samples =
          mapping::deviation_samples(part.mesh, *map, nominal, cov.face_fraction);
      // pointwise_samples: the measured axis against the nominal FIELD at the voxel's point
      // instead of the per-face file (what a dense nominal would give: waviness resolved).
      std::vector<mapping::DeviationSample> truth_samples = samples, patch_samples = samples,
                                            pointwise_samples = samples;
      std::vector<Eigen::Vector3f> measured(samples.size(), Eigen::Vector3f::Zero());
      {
        std::size_t i = 0;
        map->for_each_voxel([&](const mapping::FusedVoxel& v) { measured[i++] = v.direction; });
      }
      for (std::size_t i = 0; i < samples.size(); ++i) {
        const auto& sm = samples[i];
        if (!std::isfinite(sm.signed_rad)) continue;
        const Eigen::Vector3d pd = sm.point.cast<double>(), nd = sm.normal.cast<double>();
        const Eigen::Vector3f d = field->sample(pd, nd, sm.triangle_id).direction.cast<float>();
        truth_samples[i].signed_rad = static_cast<float>(mapping::signed_axial_deviation_rad(
            d, nominal.nearest(static_cast<std::size_t>(sm.triangle_id), d, sm.normal), sm.normal));
        patch_samples[i].signed_rad = static_cast<float>(mapping::signed_axial_deviation_rad(
            d, nominal_axis_at(pd, nd, sm.triangle_id, d), sm.normal));
        pointwise_samples[i].signed_rad = static_cast<float>(mapping::signed_axial_deviation_rad(
            measured[i], nominal_axis_at(pd, nd, sm.triangle_id, measured[i]), sm.normal));
      }
      mapping::RegionalDeviationConfig rdc;
      rdc.tolerance_deg = dc.tolerance_deg;
      rdc.period_deg = nominal.other.empty() ? 180 : 90;  // as compute_regional_deviation does
      rdc.smoothing_radius_m = a.deviation_radius_mm * 1e-3;
      rdc.min_region_area_m2 = a.deviation_min_area_mm2 * 1e-6;
      if (const auto problems = rdc.validate(); !problems.empty()) {
        throw UsageError("--deviation-radius-mm / --deviation-min-area-mm2: " + problems.front());
      }
      mapping::RegionalDeviationConfig rc_truth = rdc;
      rc_truth.smoothing_radius_m = 0;
      const auto regional = mapping::regional_deviation(samples, rdc);
      const auto truth_regions = mapping::regional_deviation(truth_samples, rc_truth);
      const auto patch_regions = mapping::regional_deviation(patch_samples, rc_truth);
      // The map's regions that share a voxel with the patch's (truth) regions: "the patch found".
      const auto overlap_area = [&](const mapping::RegionalDeviationReport& r) {
        std::vector<std::uint8_t> hit(r.regions.size(), 0);
        for (std::size_t i = 0; i < r.region.size(); ++i)
          if (r.region[i] >= 0 && patch_regions.region[i] >= 0)
            hit[static_cast<std::size_t>(r.region[i])] = 1;
        double area = 0;
        int found = 0;
        for (std::size_t g = 0; g < hit.size(); ++g)
          if (hit[g]) {
            area += r.regions[g].area_m2;
            ++found;
          }
        return std::pair<double, int>(area, found);
      };
      const auto [patch_found_m2, patch_found_regions] = overlap_area(regional);
      const auto pointwise = mapping::regional_deviation(pointwise_samples, rdc);
      const auto [pw_found_m2, pw_found_regions] = overlap_area(pointwise);
      const auto region_json = [](const mapping::RegionalDeviationReport& r) {
        nlohmann::json arr = nlohmann::json::array();
        for (std::size_t g = 0; g < r.regions.size() && g < 20; ++g) {
          const auto& x = r.regions[g];
          arr.push_back({{"area_mm2", x.area_m2 * 1e6},
                         {"voxels", x.voxels},
                         {"centroid_mm",
                          {x.centroid.x() * 1e3, x.centroid.y() * 1e3, x.centroid.z() * 1e3}},
                         {"mean_deg", x.mean_deg},
                         {"max_deg", x.max_deg},
                         {"mean_signed_deg", x.mean_signed_deg}});
        }
        return nlohmann::json{{"failed_area_mm2", r.failed_area_m2 * 1e6},
                              {"regions", r.regions.size()},
                              {"small_regions", r.small_regions},
                              {"small_regions_area_mm2", r.small_regions_area_m2 * 1e6},
                              {"voxels_failed", r.samples_failed},
                              {"largest", arr}};
      };
      // Sensitivity: radius × minimum area (regions for a larger minimum area are a subset).
      nlohmann::json sens = nlohmann::json::array();
      for (double r_mm : {0.0, 1.5, 3.0, 5.0}) {
        mapping::RegionalDeviationConfig rs = rdc;
        rs.smoothing_radius_m = r_mm * 1e-3;
        rs.min_region_area_m2 = 0;
        const auto rr = mapping::regional_deviation(samples, rs);
        for (double min_mm2 : {0.0, 10.0, 30.0, 100.0}) {
          double total = 0, on_patch = 0;
          int count = 0;
          std::vector<std::uint8_t> hit(rr.regions.size(), 0);
          for (std::size_t i = 0; i < rr.region.size(); ++i)
            if (rr.region[i] >= 0 && patch_regions.region[i] >= 0)
              hit[static_cast<std::size_t>(rr.region[i])] = 1;
          for (std::size_t g = 0; g < rr.regions.size(); ++g) {
            if (rr.regions[g].area_m2 * 1e6 < min_mm2) continue;
            total += rr.regions[g].area_m2;
            ++count;
            if (hit[g]) on_patch += rr.regions[g].area_m2;
          }
          sens.push_back({{"radius_mm", r_mm},
                          {"min_area_mm2", min_mm2},
                          {"regions", count},
                          {"failed_area_mm2", total * 1e6},
                          {"patch_regions_area_mm2", on_patch * 1e6}});
        }
      }
      const double rel_faces = truth_m2 > 0 ? (dev.failed_area_faces_m2 - truth_m2) / truth_m2 : NAN;
      const double rel_voxels =
          truth_m2 > 0 ? (dev.failed_area_voxels_m2 - truth_m2) / truth_m2 : NAN;
      j["full_scan"]["deviation"] = {{"tolerance_deg", dc.tolerance_deg},
                                     {"patch_delta_deg", preset->patch.delta_deg},
                                     {"patch_radius_mm", preset->patch.radius_mm},
                                     {"mean_deg", dev.mean_deg},
                                     {"p95_deg", dev.p95_deg},
                                     {"max_deg", dev.max_deg},
                                     {"failed_area_faces_mm2", dev.failed_area_faces_m2 * 1e6},
                                     {"failed_area_voxels_mm2", dev.failed_area_voxels_m2 * 1e6},
                                     {"truth_area_mm2", truth_m2 * 1e6},
                                     {"relative_error_faces", rel_faces},
                                     {"relative_error_voxels", rel_voxels},
                                     {"patch_truth_seen_mm2", patch_truth_m2 * 1e6},
                                     {"regional",
                                      {{"smoothing_radius_mm", a.deviation_radius_mm},
                                       {"min_region_area_mm2", a.deviation_min_area_mm2},
                                       {"map", region_json(regional)},
                                       {"truth_on_voxels", region_json(truth_regions)},
                                       {"patch_truth_on_voxels", region_json(patch_regions)},
                                       {"patch_found_area_mm2", patch_found_m2 * 1e6},
                                       {"patch_found_regions", patch_found_regions},
                                       {"patch_found_relative_error",
                                        patch_truth_m2 > 0
                                            ? (patch_found_m2 - patch_truth_m2) / patch_truth_m2
                                            : NAN},
                                       {"sensitivity", sens},
                                       {"pointwise_nominal",
                                        {{"map", region_json(pointwise)},
                                         {"patch_found_area_mm2", pw_found_m2 * 1e6},
                                         {"patch_found_regions", pw_found_regions}}}}}};
      std::printf("  deviation from the nominal field (no patch), tolerance %.2f deg: failing %.1f "
                  "mm2 (faces; %.1f mm2 voxels) vs %.1f mm2 truth (seen area beyond the "
                  "tolerance): %+.2f %% (faces), %+.2f %% (voxels); mean %.3f deg, p95 %.3f deg\n",
                  dc.tolerance_deg, dev.failed_area_faces_m2 * 1e6, dev.failed_area_voxels_m2 * 1e6,
                  truth_m2 * 1e6, 100 * rel_faces, 100 * rel_voxels, dev.mean_deg, dev.p95_deg);
      std::printf("  regional rule (radius %.1f mm, min area %.0f mm2): %zu regions, %.1f mm2 "
                  "(truth on the voxels: %zu regions, %.1f mm2); the patch: %d region(s), %.1f mm2 "
                  "vs %.1f mm2 seen patch area (%+.2f %%; on the voxels %.1f mm2)\n",
                  a.deviation_radius_mm, a.deviation_min_area_mm2, regional.regions.size(),
                  regional.failed_area_m2 * 1e6, truth_regions.regions.size(),
                  truth_regions.failed_area_m2 * 1e6, patch_found_regions, patch_found_m2 * 1e6,
                  patch_truth_m2 * 1e6,
                  patch_truth_m2 > 0 ? 100 * (patch_found_m2 - patch_truth_m2) / patch_truth_m2 : NAN,
                  patch_regions.failed_area_m2 * 1e6);
      std::printf("  regional rule against the nominal field at each voxel's point (not per face): "
                  "%zu regions, %.1f mm2; the patch: %d region(s), %.1f mm2 (%+.2f %%)\n",
                  pointwise.regions.size(), pointwise.failed_area_m2 * 1e6, pw_found_regions,
                  pw_found_m2 * 1e6,
                  patch_truth_m2 > 0 ? 100 * (pw_found_m2 - patch_truth_m2) / patch_truth_m2 : NAN);
      for (std::size_t g = 0; g < regional.regions.size() && g < 5; ++g) {
        const auto& x = regional.regions[g];
        std::printf("    region %zu: %.1f mm2 at (%.1f, %.1f, %.1f) mm, mean %.2f deg, max %.2f deg\n",
                    g, x.area_m2 * 1e6, x.centroid.x() * 1e3, x.centroid.y() * 1e3,
                    x.centroid.z() * 1e3, x.mean_deg, x.max_deg);
      }
    }
    if (!a.coverage_faces.empty()) {
      std::ofstream csv(a.coverage_faces);
      if (!csv) throw std::runtime_error("cannot write " + a.coverage_faces);
      const std::vector<float> sf = seen->face_fraction();
      csv << "face,area_mm2,cx,cy,cz,nz,fused_fraction,seen_fraction\n";
      for (std::size_t f = 0; f < part.mesh.num_faces(); ++f) {
        const Eigen::Vector3f c = (part.mesh.vertex(static_cast<int>(f), 0) +
                                   part.mesh.vertex(static_cast<int>(f), 1) +
                                   part.mesh.vertex(static_cast<int>(f), 2)) / 3.0f;
        csv << f << ',' << part.mesh.face_areas()[f] * 1e6 << ',' << c.x() << ',' << c.y() << ','
            << c.z() << ',' << part.mesh.face_normals()[f].z() << ',' << cov.face_fraction[f]
            << ',' << sf[f] << '\n';
      }
    }
    if (!a.store.empty()) {
      store::ScanStore db(a.store);
      const std::int64_t id = db.create_scan(
          {part.label, sim::make_named_part(a.part) ? "" : store::mesh_file_hash(a.part),
           a.calibration, "# cfrp-inspect eval fibre --full-scan --part " + a.part + " --field " +
                              a.field + "\n"});
      db.set_state(id, store::ScanState::kScanning);
      const auto blobs = map->encode_dirty_bricks(true);
      std::vector<store::BrickView> views;
      views.reserve(blobs.size());
      for (const auto& bl : blobs) views.push_back({bl.key, bl.bytes});
      db.checkpoint(id, views);
      db.close_scan(id, store::ScanState::kDone, j["full_scan"].dump());
      std::printf("  fused map written as scan %lld to %s\n", static_cast<long long>(id),
                  a.store.c_str());
    }
  }
  if (!a.json.empty()) {
    std::ofstream out(a.json);
    out << j.dump(2) << "\n";
    if (!out) throw std::runtime_error("cannot write " + a.json);
  }
}

}  // namespace

void add_eval_commands(CLI::App& app) {
  auto* eval = app.add_subcommand("eval", "accuracy evaluations against the simulator's ground truth");
  eval->require_subcommand(1);
  auto* fibre = eval->add_subcommand("fibre", "registration + fibre estimation + mapping accuracy");
  auto a = std::make_shared<EvalFibreArgs>();
  fibre->add_option("--part", a->part, "procedural part or mesh file")->capture_default_str();
  fibre->add_option("--units", a->units, "unit of a mesh file")->capture_default_str();
  fibre->add_option("--field", a->field, "fibre field preset or file")->capture_default_str();
  fibre->add_option("--camera", a->camera, "nominal sensor file ([camera], [leds])");
  fibre->add_option("--config", a->config, "sim.toml");
  fibre->add_option("--path", a->path, "coverage | rotate | 6dof")->capture_default_str();
  fibre->add_option("--speed-mps", a->speed_mps, "sensor speed")->capture_default_str();
  fibre->add_option("--path-blend-mm", a->path_blend_mm,
                    "robot controller blending: poses averaged over ±this much path (0: the "
                    "planned polyline; default: the config's [path] blend_mm, else 0)")
      ->check(CLI::Range(0.0, 50.0));
  fibre->add_option("--pose-noise-mm", a->pose_noise_mm, "reported pose noise")->capture_default_str();
  fibre->add_option("--pose-noise-deg", a->pose_noise_deg, "reported pose noise")->capture_default_str();
  fibre->add_option("--pose-window", a->pose_window,
                    "frames the pose smoothing fits over (RegistrationConfig::pose_smoothing_window; "
                    "<= the set size: the set only)")
      ->capture_default_str();
  fibre->add_option("--pose-degree", a->pose_degree,
                    "degree of the pose polynomial (RegistrationConfig::pose_smoothing_degree; "
                    "-1: the reported poses as they are)")
      ->capture_default_str();
  fibre->add_option("--grid-step", a->grid_step,
                    "virtual image on every k-th reference pixel (RegistrationConfig::grid_step_px); 0: the "
                    "coarsest the --voxel-mm voxel allows at the sensor's stand-off")
      ->check(CLI::Range(0, 4))
      ->capture_default_str();
  fibre->add_option("--lobe-sigma-rad", a->lobe_sigma_rad, "specular lobe width (default 0.2)");
  fibre->add_option("--solver", a->solver, "cone model solver: grid-gauss-newton | gauss-newton | grid")
      ->capture_default_str();
  fibre->add_option("--estimator", a->estimator, "motion | static | structure-tensor")
      ->capture_default_str();
  fibre->add_option("--rotation-deg-s", a->rotation_deg_s,
                    "--path rotate: rotation rate about the optical axis")->capture_default_str();
  fibre->add_option("--st-sigma-px", a->st_sigma_px, "structure tensor: window std (px)")
      ->capture_default_str();
  fibre->add_option("--registration", a->registration, "6dof | planar")->capture_default_str();
  fibre->add_option("--model", a->model, "cone | half-vector | harmonic")->capture_default_str();
  fibre->add_option("--calibration", a->calibration,
                    "sim (dark frame, flat field, coupons in the simulator) | none | "
                    "oracle (truth; diagnostics) | FILE (docs/calibration.md)")
      ->capture_default_str();
  fibre->add_option("--save-calibration", a->save_calibration,
                    "write the calibration used (sim or FILE) to this file");
  fibre->add_flag("!--no-angle-lut", a->angle_lut, "do not apply the calibration's angle LUT");
  fibre->add_option("--sets", a->sets, "sets to evaluate (0: only calibrate, with --save-calibration)")
      ->capture_default_str();
  fibre->add_option("--smoothing-radius", a->smoothing_radius, "harmonic averaging radius (px)")
      ->capture_default_str();
  fibre->add_option("--smoothing-gate-deg", a->smoothing_gate_deg,
                    "the average leaves out neighbours whose axis is more than this from the pixel's "
                    "(FibreEstimationConfig::smoothing_gate_deg; 90: every neighbour)")->capture_default_str();
  fibre->add_option("--smoothing-max-radius", a->smoothing_max_radius,
                    "the average grows up to this radius (px) where the predicted noise is above "
                    "--smoothing-target-sigma-deg (FibreEstimationConfig::smoothing_max_radius_px; "
                    "default 2; at most --smoothing-radius: a fixed window)");
  fibre->add_option("--smoothing-target-sigma-deg", a->smoothing_target_sigma_deg,
                    "predicted 1-sigma noise of the averaged angle the window grows to reach")
      ->capture_default_str();
  fibre->add_option("--seed", a->seed, "random seed")->capture_default_str();
  fibre->add_option("--json", a->json, "write the results as JSON");
  fibre->add_option("--texture-contrast", a->texture_contrast,
                    "diagnostics: override the field preset's striation contrast");
  fibre->add_option("--max-residual", a->max_residual, "cone fit: reject above this rms / mean")
      ->capture_default_str();
  fibre->add_option("--refine-iterations", a->refine_iterations,
                    "registration refinement from the cone model: Gauss-Newton steps (0: off; docs/registration.md)")
      ->capture_default_str();
  fibre->add_option("--refine-sigma-px", a->refine_sigma_px,
                    "registration refinement: Gaussian the images are sampled with")
      ->capture_default_str();
  fibre->add_option("--refine-stride-px", a->refine_stride_px,
                    "registration refinement: every k-th row and column of accepted pixels")
      ->capture_default_str();
  fibre->add_option("--refine-min-step-px", a->refine_min_step_px,
                    "registration refinement: a smaller step ends the iterations")
      ->capture_default_str();
  fibre->add_option("--refine-prior-px", a->refine_prior_px,
                    "registration refinement: 1 sigma of the poses' registration error (px)")
      ->capture_default_str();
  fibre->add_flag("!--no-residual-weighting", a->residual_weighting,
                  "average angles by modulation only (not also by the fit residual)");
  fibre->add_option("--gap-width-mm", a->gap_width_mm, "diagnostics: override the preset's gap width");
  fibre->add_option("--crimp-deg", a->crimp_deg, "diagnostics: override the preset's weave crimp amplitude");
  fibre->add_option("--waviness-deg", a->waviness_deg,
                    "diagnostics: override the preset's in-plane waviness (std, deg)");
  fibre->add_option("--patch-deg", a->patch_deg,
                    "diagnostics: override the preset's misalignment patch angle (deg)");
  fibre->add_option("--patch-radius-mm", a->patch_radius_mm,
                    "diagnostics: override the preset's misalignment patch radius (mm; at the "
                    "origin; 0: none)");
  fibre->add_option("--deviation-radius-mm", a->deviation_radius_mm,
                    "full scan: regional deviation rule, smoothing radius on the surface (0: none)")
      ->capture_default_str();
  fibre->add_option("--deviation-min-area-mm2", a->deviation_min_area_mm2,
                    "full scan: regional deviation rule, smallest region reported")
      ->capture_default_str();
  fibre->add_option("--max-tilt-deg", a->max_tilt_deg, "cone fit: bound of the fitted out-of-plane tilt (0: in-plane)")
      ->capture_default_str();
  fibre->add_flag("!--no-camera-noise", a->camera_noise, "diagnostics: noise-free images");
  fibre->add_option("--dump", a->dump, "diagnostics: CSV of every k-th scored pixel");
  fibre->add_option("--dump-every", a->dump_every, "k for --dump")->capture_default_str();
  fibre->add_flag("--full-scan", a->full_scan,
                  "every frame of the whole path, fused into a map; coverage vs the area the "
                  "scan saw (truth); --sets is ignored");
  fibre->add_option("--set-stride", a->set_stride, "full scan: register a set every k frames")
      ->capture_default_str();
  fibre->add_option("--score-step", a->score_step, "full scan: score every k-th valid pixel")
      ->capture_default_str();
  fibre->add_option("--voxel-mm", a->voxel_mm, "fusion map voxel size (full scan), and the bound of the automatic --grid-step")
      ->capture_default_str();
  fibre->add_option("--seen-spacing-mm", a->seen_spacing_mm,
                    "full scan: sample spacing of the truth's seen surface")->capture_default_str();
  fibre->add_option("--coverage-faces", a->coverage_faces,
                    "full scan: CSV per face (area, centroid, fused and seen coverage fractions)");
  fibre->add_option("--sets-csv", a->sets_csv,
                    "full scan: CSV per set (reference position, valid / accepted fractions)");
  fibre->add_option("--max-frames", a->max_frames, "full scan: stop after this many frames")
      ->capture_default_str();
  fibre->add_option("--debug-faces", a->debug_faces,
                    "full scan, diagnostics: per set, seen fraction and registered / accepted "
                    "pixels on these faces")->delimiter(',');
  fibre->add_option("--store", a->store,
                    "full scan: write the fused map as a scan into this store (for `report`)");
  fibre->callback([a] { run_eval_fibre(*a); });
  add_eval_sync_command(*eval);
}

}  // namespace cfrp::tools
