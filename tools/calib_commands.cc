// cfrp-inspect calib intrinsics | hand-eye | auto | part-frame (docs/calibration.md).
#include "tools/calib_commands.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "calib/calibration_file.h"
#include "calib/hand_eye.h"
#include "calib/intrinsics.h"
#include "calib/part_frame.h"
#include "calib/pattern.h"
#include "sim/sensor.h"
#include "tools/commands.h"

namespace cfrp::tools {
namespace {

namespace fs = std::filesystem;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

struct PatternArgs {
  std::string kind = "chessboard";
  int cols = 9, rows = 6;
  double spacing_mm = 20;
  calib::PatternSpec spec() const {
    calib::PatternSpec s;
    try {
      s.kind = calib::parse_pattern_kind(kind);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
    s.cols = cols;
    s.rows = rows;
    s.spacing_m = spacing_mm * 1e-3;
    if (auto e = s.validate(); !e.empty()) throw UsageError(e.front());
    return s;
  }
};

void add_pattern_options(CLI::App* c, PatternArgs& p) {
  c->add_option("--pattern", p.kind, "chessboard | circles (asymmetric grid)")
      ->capture_default_str();
  c->add_option("--cols", p.cols, "inner corners (circles) per row")->capture_default_str();
  c->add_option("--rows", p.rows, "inner corner (circle) rows")->capture_default_str();
  c->add_option("--spacing-mm", p.spacing_mm,
                "square size (chessboard) or half the circle distance in a row (circles)")
      ->capture_default_str();
}

// A one-line progress bar on stderr (only when stderr is a terminal or verbose).
void progress(const char* what, std::size_t done, std::size_t total) {
  static const bool tty = isatty(2) != 0;
  if (!tty) {
    // Not a terminal: a line every 10 %.
    if (total && (done == total || (10 * done / total) != (10 * (done - 1) / total)))
      std::fprintf(stderr, "%s %zu/%zu\n", what, done, total);
    return;
  }
  const int width = 30;
  const int filled = total ? static_cast<int>(width * done / total) : width;
  std::fprintf(stderr, "\r%s [%.*s%*s] %zu/%zu", what, filled, "##############################",
               width - filled, "", done, total);
  if (done == total) std::fprintf(stderr, "\n");
  std::fflush(stderr);
}

std::vector<fs::path> list_images(const fs::path& dir) {
  if (!fs::is_directory(dir)) throw UsageError("--images: not a directory: " + dir.string());
  std::vector<fs::path> v;
  for (const auto& e : fs::directory_iterator(dir)) {
    const auto ext = e.path().extension().string();
    if (ext == ".png" || ext == ".jpg" || ext == ".bmp" || ext == ".tif" || ext == ".tiff" ||
        ext == ".pgm")
      v.push_back(e.path());
  }
  std::sort(v.begin(), v.end());
  if (v.empty()) throw UsageError("--images: no images (png/jpg/bmp/tif/pgm) in " + dir.string());
  return v;
}

struct Detections {
  std::vector<std::string> ids;
  std::vector<std::vector<Eigen::Vector2d>> corners;  // empty = not found
  int width = 0, height = 0;
};

Detections detect_all(const std::vector<fs::path>& images, const calib::PatternSpec& spec) {
  Detections d;
  std::size_t k = 0;
  for (const auto& p : images) {
    const cv::Mat img = cv::imread(p.string(), cv::IMREAD_GRAYSCALE);
    if (img.empty()) throw std::runtime_error("cannot read image " + p.string());
    if (d.width == 0) {
      d.width = img.cols;
      d.height = img.rows;
    } else if (img.cols != d.width || img.rows != d.height) {
      throw std::runtime_error(p.string() + ": image size differs from the first image");
    }
    auto c = calib::detect_pattern(img, spec);
    d.ids.push_back(p.filename().string());
    d.corners.push_back(c ? *c : std::vector<Eigen::Vector2d>{});
    progress("detecting pattern", ++k, images.size());
  }
  return d;
}

// Robot poses: CSV "id,x,y,z,qw,qx,qy,qz" (header optional; id = image file name or index), or the
// matrix list of Tabb & Ahmad Yousef's datasets (count, then one 4×4 matrix per image).
std::vector<Pose3> read_poses(const fs::path& path, double unit_m, std::size_t expected,
                              const std::vector<std::string>& ids) {
  std::ifstream in(path);
  if (!in) throw UsageError("--poses: cannot read " + path.string());
  std::vector<Pose3> out;
  if (path.extension() == ".csv") {
    std::vector<std::optional<Pose3>> by_index(expected);
    std::string line;
    int lineno = 0;
    while (std::getline(in, line)) {
      ++lineno;
      if (line.empty() || line[0] == '#') continue;
      std::replace(line.begin(), line.end(), ',', ' ');
      std::istringstream s(line);
      std::string id;
      std::array<double, 7> v{};
      s >> id;
      for (auto& x : v) s >> x;
      if (!s) {
        if (lineno == 1) continue;  // header
        throw UsageError(path.string() + ":" + std::to_string(lineno) +
                         ": expected id,x,y,z,qw,qx,qy,qz");
      }
      for (int a = 0; a < 3; ++a) v[static_cast<std::size_t>(a)] *= unit_m;
      auto it = std::find(ids.begin(), ids.end(), id);
      std::size_t idx = 0;
      if (it != ids.end()) {
        idx = static_cast<std::size_t>(it - ids.begin());
      } else {
        try {
          idx = std::stoul(id);
        } catch (...) {
          throw UsageError(path.string() + ":" + std::to_string(lineno) + ": id '" + id +
                           "' is neither an image name nor an index");
        }
      }
      if (idx >= expected) throw UsageError(path.string() + ": pose index out of range: " + id);
      by_index[idx] = geometry::from_xyz_wxyz(v);
    }
    for (std::size_t i = 0; i < expected; ++i) {
      if (!by_index[i]) throw UsageError(path.string() + ": no pose for image " + ids[i]);
      out.push_back(*by_index[i]);
    }
    return out;
  }
  std::size_t count = 0;
  in >> count;
  if (!in) throw UsageError(path.string() + ": expected the pose count first");
  for (std::size_t i = 0; i < count; ++i) {
    Eigen::Matrix4d M;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) in >> M(r, c);
    if (!in) throw UsageError(path.string() + ": truncated at matrix " + std::to_string(i));
    Pose3 T;
    T.matrix() = M;
    T.translation() *= unit_m;
    out.push_back(T);
  }
  if (out.size() != expected) {
    throw UsageError(path.string() + ": " + std::to_string(out.size()) + " poses for " +
                     std::to_string(expected) + " images");
  }
  return out;
}

double unit_of(const std::string& u) {
  if (u == "m") return 1.0;
  if (u == "mm") return 1e-3;
  throw UsageError("--pose-units: '" + u + "' (valid: m, mm)");
}

nlohmann::json pose_json(const Pose3& T) {
  const auto v = geometry::to_xyz_wxyz(T);
  return {{"xyz_m", {v[0], v[1], v[2]}}, {"q_wxyz", {v[3], v[4], v[5], v[6]}}};
}

nlohmann::json intrinsics_json(const geometry::CameraIntrinsics& k) {
  return {{"width_px", k.width},
          {"height_px", k.height},
          {"fx_px", k.fx},
          {"fy_px", k.fy},
          {"cx_px", k.cx},
          {"cy_px", k.cy},
          {"distortion",
           {k.distortion.k1, k.distortion.k2, k.distortion.p1, k.distortion.p2, k.distortion.k3}}};
}

void write_json(const std::string& path, const nlohmann::json& j) {
  if (path.empty()) return;
  std::ofstream f(path);
  if (!f) throw std::runtime_error("cannot write " + path);
  f << j.dump(2) << "\n";
}

// Intrinsics: from a sensor.toml, a cell calibration file with [camera], or nullopt.
std::optional<geometry::CameraIntrinsics> load_intrinsics(const std::string& path) {
  if (path.empty()) return std::nullopt;
  std::ifstream f(path);
  if (!f) throw UsageError("--intrinsics: cannot read " + path);
  std::stringstream ss;
  ss << f.rdbuf();
  if (ss.str().find("cfrp-cell-calibration") != std::string::npos) {
    auto c = calib::load_cell_calibration(path);
    if (!c.camera) throw UsageError(path + ": no [camera] table");
    return c.camera;
  }
  return sim::load_sensor_nominal(path).camera;
}

// ----------------------------------------------------------------------------------------------

struct IntrinsicsArgs {
  std::string images, sensor_in, sensor_out, out, json;
  PatternArgs pattern;
  double max_view_rms_px = 1.0;
  bool free_k3 = false;
};

void run_intrinsics(const IntrinsicsArgs& a) {
  const auto spec = a.pattern.spec();
  const auto det = detect_all(list_images(a.images), spec);
  std::vector<calib::IntrinsicsView> views;
  for (std::size_t i = 0; i < det.ids.size(); ++i) views.push_back({det.ids[i], det.corners[i]});
  calib::IntrinsicsOptions o;
  o.pattern = spec;
  o.width = det.width;
  o.height = det.height;
  o.max_view_rms_px = a.max_view_rms_px;
  o.fix_k3 = !a.free_k3;
  const auto r = calib::calibrate_intrinsics(views, o);
  std::printf("intrinsics from %d of %zu views: RMS %.4f px\n  %s\n", r.used_views, views.size(),
              r.rms_px, geometry::describe(r.intrinsics).c_str());
  nlohmann::json jv = nlohmann::json::array();
  for (const auto& v : r.views) {
    if (!v.used) std::printf("  %s: %s\n", v.id.c_str(), v.note.c_str());
    jv.push_back({{"id", v.id},
                  {"found", v.found},
                  {"used", v.used},
                  {"rms_px", v.rms_px},
                  {"note", v.note}});
  }
  if (!a.sensor_out.empty()) {
    sim::SensorNominal n = a.sensor_in.empty() ? sim::nominal_of(sim::SensorConfig{})
                                               : sim::load_sensor_nominal(a.sensor_in);
    n.camera = r.intrinsics;
    sim::write_sensor_nominal(n, a.sensor_out);
    std::printf("wrote %s (sensor model with the calibrated camera%s)\n", a.sensor_out.c_str(),
                a.sensor_in.empty() ? "; LED ring: simulator defaults, give --sensor" : "");
  }
  if (!a.out.empty()) {
    calib::CellCalibration c;
    if (fs::exists(a.out)) c = calib::load_cell_calibration(a.out);
    c.camera = r.intrinsics;
    calib::write_cell_calibration(c, a.out);
    std::printf("wrote %s\n", a.out.c_str());
  }
  write_json(a.json, {{"rms_px", r.rms_px},
                      {"used_views", r.used_views},
                      {"intrinsics", intrinsics_json(r.intrinsics)},
                      {"views", jv}});
}

// ----------------------------------------------------------------------------------------------

struct HandEyeArgs {
  std::string images, poses, intrinsics, out, json;
  std::string pose_units = "m", convention = "auto", method = "park", loss = "huber";
  double loss_scale_px = 1.0;
  bool refine_intrinsics = false;
  bool refine_pattern_scale = false;
  bool drop_missing = false;
  PatternArgs pattern;
};

void run_hand_eye(const HandEyeArgs& a) {
  const auto spec = a.pattern.spec();
  const auto images = list_images(a.images);
  const auto det = detect_all(images, spec);
  const auto poses = read_poses(a.poses, unit_of(a.pose_units), det.ids.size(), det.ids);
  std::vector<calib::HandEyeSample> samples;
  int missing = 0;
  for (std::size_t i = 0; i < det.ids.size(); ++i) {
    if (det.corners[i].empty() && a.drop_missing) {
      std::printf("  %s: pattern not found, dropped\n", det.ids[i].c_str());
      ++missing;
      continue;
    }
    samples.push_back({det.ids[i], poses[i], det.corners[i]});
  }
  auto K = load_intrinsics(a.intrinsics);
  double intrinsics_rms = 0;
  if (!K) {
    std::vector<calib::IntrinsicsView> views;
    for (const auto& s : samples) views.push_back({s.id, s.corners});
    calib::IntrinsicsOptions io;
    io.pattern = spec;
    io.width = det.width;
    io.height = det.height;
    io.max_view_rms_px = 1e9;  // keep every view: the hand-eye uses them all
    const auto r = calib::calibrate_intrinsics(views, io);
    K = r.intrinsics;
    intrinsics_rms = r.rms_px;
    std::printf("no --intrinsics: calibrated from the same %d views, RMS %.4f px\n  %s\n",
                r.used_views, r.rms_px, geometry::describe(*K).c_str());
  }
  calib::HandEyeOptions o;
  o.pattern = spec;
  try {
    o.method = calib::parse_hand_eye_method(a.method);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  if (a.convention == "auto")
    o.convention = calib::PoseConvention::kAuto;
  else if (a.convention == "as-given")
    o.convention = calib::PoseConvention::kAsGiven;
  else if (a.convention == "inverted")
    o.convention = calib::PoseConvention::kInverted;
  else
    throw UsageError("--convention: '" + a.convention + "' (valid: auto, as-given, inverted)");
  if (a.loss == "huber")
    o.refinement.loss = calib::RobustLoss::kHuber;
  else if (a.loss == "cauchy")
    o.refinement.loss = calib::RobustLoss::kCauchy;
  else if (a.loss == "none")
    o.refinement.loss = calib::RobustLoss::kNone;
  else
    throw UsageError("--loss: '" + a.loss + "' (valid: huber, cauchy, none)");
  o.refinement.loss_scale_px = a.loss_scale_px;
  o.refinement.refine_intrinsics = a.refine_intrinsics;
  o.refinement.refine_pattern_scale = a.refine_pattern_scale;
  std::fprintf(stderr, "hand-eye: %zu samples, refining…\n", samples.size());
  const auto r = calib::calibrate_hand_eye(samples, geometry::PinholeCamera(*K), o);

  std::printf("pose convention: %s (closed-form RMS %.3f px as T_base_flange, %.3f px inverted)\n",
              r.poses_inverted ? "inverted (file holds T_flange_base)" : "as given (T_base_flange)",
              r.rms_as_given_px, r.rms_inverted_px);
  std::printf("corner ordering: %d of %zu images flipped to match\n", r.flipped_samples,
              samples.size());
  std::printf("closed forms (T_flange_camera, reprojection RMS with the mean pattern pose):\n");
  for (const auto& c : r.closed_forms) {
    const auto t = c.T_flange_camera.translation() * 1e3;
    std::printf("  %-18s t = (%8.2f, %8.2f, %8.2f) mm   RMS %8.3f px\n", c.name.c_str(), t.x(),
                t.y(), t.z(), c.rms_px);
  }
  const auto tx = r.T_flange_camera.translation() * 1e3;
  const auto q = geometry::to_xyz_wxyz(r.T_flange_camera);
  std::printf("refined (%s loss %.2g px%s): RMS %.4f px after %d iterations%s\n", a.loss.c_str(),
              a.loss_scale_px, a.refine_intrinsics ? ", intrinsics free" : "", r.rms_px,
              r.iterations, r.converged ? "" : " (not converged)");
  std::printf("  per image coordinate (Ceres/Caliban convention, sqrt(Σ‖e‖²/(2N − p))): %.4f px\n",
              r.rms_per_coordinate_px);
  std::printf("  %d samples, %d corners, all in the RMS; %d above the loss scale (down-weighted)\n",
              static_cast<int>(samples.size()), r.corners_used, r.downweighted_corners);
  std::printf(
      "  reported only: inliers (‖e‖ ≤ 3σ̂ = %.2f px) %d of %d corners, RMS %.4f px; "
      "outlier views (RMS > median + 3·1.4826·MAD = %.2f px): %d\n",
      r.inlier_threshold_px, r.inlier_corners, r.corners_used, r.rms_inliers_px,
      r.outlier_view_threshold_px, r.outlier_views);
  if (a.refine_pattern_scale) {
    std::printf("  pattern scale %.5f ± %.5f (square %.3f mm instead of %.3f mm)\n",
                r.pattern_scale, r.sigma_pattern_scale, a.pattern.spacing_mm * r.pattern_scale,
                a.pattern.spacing_mm);
  }
  std::printf("  T_flange_camera t = (%.2f, %.2f, %.2f) mm, q_wxyz = (%.6f, %.6f, %.6f, %.6f)\n",
              tx.x(), tx.y(), tx.z(), q[3], q[4], q[5], q[6]);
  std::printf("  1σ: rotation (%.4f, %.4f, %.4f)°, translation (%.3f, %.3f, %.3f) mm\n",
              r.sigma_flange_camera.rotation_deg.x(), r.sigma_flange_camera.rotation_deg.y(),
              r.sigma_flange_camera.rotation_deg.z(), r.sigma_flange_camera.translation_mm.x(),
              r.sigma_flange_camera.translation_mm.y(), r.sigma_flange_camera.translation_mm.z());
  const auto ty = r.T_base_pattern.translation() * 1e3;
  std::printf("  T_base_pattern  t = (%.2f, %.2f, %.2f) mm\n", ty.x(), ty.y(), ty.z());
  // Independent check: OpenCV's robot-world/hand-eye solver on the same detections.
  // With the intrinsics or the pattern scale refined, the pattern poses are recomputed with the
  // refined intrinsics and pattern so that both solvers see the same camera and pattern model.
  std::vector<Pose3> Tcp = r.T_camera_pattern;
  if (a.refine_intrinsics || a.refine_pattern_scale) {
    auto points = spec.points();
    for (auto& p : points) p *= r.pattern_scale;
    for (std::size_t i = 0; i < Tcp.size(); ++i) {
      if (auto p = calib::pattern_pose(r.corners[i], points, r.intrinsics)) Tcp[i] = *p;
    }
  }
  const auto [Xo, Yo] = calib::robot_world_hand_eye_opencv(r.T_base_flange, Tcp);
  const double dq = geometry::rotation_angle_between(Xo, r.T_flange_camera) / kDeg;
  const double dt = geometry::translation_distance(Xo, r.T_flange_camera) * 1e3;
  std::printf(
      "OpenCV calibrateRobotWorldHandEye on the same detections: ΔT_flange_camera %.3f°, "
      "%.2f mm; ΔT_base_pattern %.3f°, %.2f mm\n",
      dq, dt, geometry::rotation_angle_between(Yo, r.T_base_pattern) / kDeg,
      geometry::translation_distance(Yo, r.T_base_pattern) * 1e3);
  std::vector<std::pair<double, std::string>> worst;
  nlohmann::json jr = nlohmann::json::array();
  for (const auto& s : r.residuals) {
    worst.push_back({s.rms_px, s.id});
    jr.push_back({{"id", s.id},
                  {"rms_px", s.rms_px},
                  {"max_px", s.max_px},
                  {"flipped", s.flipped},
                  {"outlier_view", s.outlier_view}});
  }
  std::sort(worst.rbegin(), worst.rend());
  std::printf("worst samples:");
  for (std::size_t i = 0; i < std::min<std::size_t>(5, worst.size()); ++i)
    std::printf(" %s %.2f px;", worst[i].second.c_str(), worst[i].first);
  std::printf("\n");
  if (!a.out.empty()) {
    calib::CellCalibration c;
    if (fs::exists(a.out)) c = calib::load_cell_calibration(a.out);
    c.camera = r.intrinsics;
    c.T_flange_camera = r.T_flange_camera;
    c.T_base_pattern = r.T_base_pattern;
    c.method = std::string(calib::to_string(o.method)) + " + joint refinement (" + a.loss + ")";
    c.samples = static_cast<int>(samples.size());
    c.rms_px = r.rms_px;
    c.sigma_rotation_deg = r.sigma_flange_camera.rotation_deg;
    c.sigma_translation_mm = r.sigma_flange_camera.translation_mm;
    calib::write_cell_calibration(c, a.out);
    std::printf("wrote %s\n", a.out.c_str());
  }
  nlohmann::json cf = nlohmann::json::array();
  for (const auto& c : r.closed_forms)
    cf.push_back({{"name", c.name},
                  {"T_flange_camera", pose_json(c.T_flange_camera)},
                  {"rms_px", c.rms_px}});
  write_json(
      a.json,
      {{"samples", samples.size()},
       {"dropped_not_found", missing},
       {"poses_inverted", r.poses_inverted},
       {"rms_as_given_px", r.rms_as_given_px},
       {"rms_inverted_px", r.rms_inverted_px},
       {"flipped_samples", r.flipped_samples},
       {"intrinsics_rms_px", intrinsics_rms},
       {"intrinsics", intrinsics_json(r.intrinsics)},
       {"closed_forms", cf},
       {"closed_form_rms_px", r.closed_form_rms_px},
       {"rms_px", r.rms_px},
       {"rms_per_coordinate_px", r.rms_per_coordinate_px},
       {"corners_used", r.corners_used},
       {"downweighted_corners", r.downweighted_corners},
       {"inlier_threshold_px", r.inlier_threshold_px},
       {"inlier_corners", r.inlier_corners},
       {"rms_inliers_px", r.rms_inliers_px},
       {"outlier_view_threshold_px", r.outlier_view_threshold_px},
       {"outlier_views", r.outlier_views},
       {"pattern_scale", r.pattern_scale},
       {"sigma_pattern_scale", r.sigma_pattern_scale},
       {"iterations", r.iterations},
       {"T_flange_camera", pose_json(r.T_flange_camera)},
       {"T_base_pattern", pose_json(r.T_base_pattern)},
       {"sigma_flange_camera",
        {{"rotation_deg",
          {r.sigma_flange_camera.rotation_deg.x(), r.sigma_flange_camera.rotation_deg.y(),
           r.sigma_flange_camera.rotation_deg.z()}},
         {"translation_mm",
          {r.sigma_flange_camera.translation_mm.x(), r.sigma_flange_camera.translation_mm.y(),
           r.sigma_flange_camera.translation_mm.z()}}}},
       {"opencv_robot_world",
        {{"T_flange_camera", pose_json(Xo)},
         {"T_base_pattern", pose_json(Yo)},
         {"hand_eye_dq_deg", dq},
         {"hand_eye_dt_mm", dt}}},
       {"residuals", jr}});
}

// ----------------------------------------------------------------------------------------------

std::vector<Eigen::Vector3d> parse_points_mm(const std::string& text, const char* option) {
  std::string t = text;
  std::replace(t.begin(), t.end(), ',', ' ');
  std::replace(t.begin(), t.end(), ';', ' ');
  std::istringstream s(t);
  std::vector<double> v;
  double x = 0;
  while (s >> x) v.push_back(x);
  if (!s.eof() || v.size() % 3 != 0 || v.empty()) {
    throw UsageError(std::string(option) + ": expected x,y,z;x,y,z;… in mm, got '" + text + "'");
  }
  std::vector<Eigen::Vector3d> p;
  for (std::size_t i = 0; i < v.size(); i += 3)
    p.emplace_back(v[i] * 1e-3, v[i + 1] * 1e-3, v[i + 2] * 1e-3);
  return p;
}

struct PartFrameArgs {
  std::string touched, cad, pattern_part, out;
  double tolerance_mm = 2.0;
};

void run_part_frame(const PartFrameArgs& a) {
  calib::CellCalibration c;
  if (!a.out.empty() && fs::exists(a.out)) c = calib::load_cell_calibration(a.out);
  Pose3 T;
  if (!a.pattern_part.empty()) {
    if (!c.T_base_pattern) {
      throw UsageError("--pattern-part needs T_base_pattern in " + a.out +
                       " (run calib hand-eye first)");
    }
    std::istringstream s(a.pattern_part);
    std::array<double, 7> v{};
    for (auto& x : v) s >> x;
    if (!s) throw UsageError("--pattern-part: expected 'x y z qw qx qy qz' (mm, quaternion)");
    for (int i = 0; i < 3; ++i) v[static_cast<std::size_t>(i)] *= 1e-3;
    T = calib::part_frame_from_pattern(*c.T_base_pattern, geometry::from_xyz_wxyz(v));
    std::printf("T_base_part from the pattern\n");
  } else {
    if (a.touched.empty()) throw UsageError("give --touched-mm (and --cad-mm), or --pattern-part");
    const auto pb = parse_points_mm(a.touched, "--touched-mm");
    std::vector<Eigen::Vector3d> pp;
    if (a.cad.empty()) {
      if (pb.size() != 3) throw UsageError("without --cad-mm give exactly 3 touched points");
      // Origin, a point on +X, a point in the XY plane: CAD coordinates from the distances.
      const Eigen::Vector3d ex = (pb[1] - pb[0]).normalized();
      const Eigen::Vector3d d2 = pb[2] - pb[0];
      const double x2 = d2.dot(ex), y2 = (d2 - x2 * ex).norm();
      pp = {Eigen::Vector3d::Zero(), Eigen::Vector3d((pb[1] - pb[0]).norm(), 0, 0),
            Eigen::Vector3d(x2, y2, 0)};
    } else {
      pp = parse_points_mm(a.cad, "--cad-mm");
    }
    std::vector<Eigen::Vector3d> pb2 = pb;
    const auto f = calib::part_frame_from_points(pb2, pp, a.tolerance_mm * 1e-3);
    T = f.T_base_part;
    std::printf("T_base_part from %zu touched points: fit RMS %.3f mm, max %.3f mm\n", pb.size(),
                f.rms_m * 1e3, f.max_m * 1e3);
  }
  const auto v = geometry::to_xyz_wxyz(T);
  std::printf("  xyz_mm = [%.3f, %.3f, %.3f]\n  q_wxyz = [%.8f, %.8f, %.8f, %.8f]\n", v[0] * 1e3,
              v[1] * 1e3, v[2] * 1e3, v[3], v[4], v[5], v[6]);
  if (!a.out.empty()) {
    c.T_base_part = T;
    calib::write_cell_calibration(c, a.out);
    std::printf("wrote %s\n", a.out.c_str());
  }
}

}  // namespace

void add_calib_part_frame_command(CLI::App& calib) {
  auto* pf =
      calib.add_subcommand("part-frame", "T_base_part from three touched points or the pattern");
  auto a = std::make_shared<PartFrameArgs>();
  pf->add_option("--touched-mm", a->touched,
                 "touched points in the base frame, 'x,y,z;x,y,z;x,y,z' (mm): origin, a point on "
                 "+X, a point in the XY plane (or any ≥ 3 with --cad-mm)");
  pf->add_option("--cad-mm", a->cad, "the same points' CAD coordinates (mm)");
  pf->add_option("--tolerance-mm", a->tolerance_mm, "allowed mismatch of point distances")
      ->capture_default_str();
  pf->add_option("--pattern-part", a->pattern_part,
                 "T_pattern_part 'x y z qw qx qy qz' (mm): part frame from the calibrated pattern");
  pf->add_option("--out", a->out, "cell calibration file to update");
  pf->callback([a] { run_part_frame(*a); });
}

void add_calib_commands(CLI::App& app) {
  auto* calib = app.add_subcommand("calib",
                                   "calibrations: intrinsics, hand-eye, automatic "
                                   "procedure, part frame (docs/calibration.md)");
  calib->require_subcommand(1);

  auto* in = calib->add_subcommand("intrinsics", "camera intrinsics from pattern images");
  auto ia = std::make_shared<IntrinsicsArgs>();
  in->add_option("--images", ia->images, "directory of pattern images")->required();
  add_pattern_options(in, ia->pattern);
  in->add_option("--sensor", ia->sensor_in, "sensor.toml to take the LED ring etc. from");
  in->add_option("--sensor-out", ia->sensor_out, "write sensor.toml with the calibrated camera");
  in->add_option("--out", ia->out, "cell calibration file to write/update ([camera])");
  in->add_option("--max-view-rms-px", ia->max_view_rms_px, "reject views above this")
      ->capture_default_str();
  in->add_flag("--free-k3", ia->free_k3, "estimate k3 too (wide-angle lenses)");
  in->add_option("--json", ia->json, "report (RMS, per-view errors)");
  in->callback([ia] { run_intrinsics(*ia); });

  auto* he = calib->add_subcommand("hand-eye", "hand-eye calibration from images + robot poses");
  auto ha = std::make_shared<HandEyeArgs>();
  he->add_option("--images", ha->images, "directory of images (sorted by name = sample order)")
      ->required();
  he->add_option("--poses", ha->poses,
                 "robot poses: .csv (id,x,y,z,qw,qx,qy,qz) or a 4×4 matrix list (count first)")
      ->required();
  he->add_option("--pose-units", ha->pose_units, "m | mm")->capture_default_str();
  he->add_option("--convention", ha->convention,
                 "auto | as-given (T_base_flange) | inverted (T_flange_base)")
      ->capture_default_str();
  add_pattern_options(he, ha->pattern);
  he->add_option(
      "--intrinsics", ha->intrinsics,
      "sensor.toml or cell calibration with [camera]; default: calibrate from the images");
  he->add_option("--method", ha->method,
                 "closed form seeding the refinement: tsai | park | "
                 "horaud | andreff | daniilidis")
      ->capture_default_str();
  he->add_option("--loss", ha->loss, "huber | cauchy | none")->capture_default_str();
  he->add_option("--loss-scale-px", ha->loss_scale_px, "robust loss scale")->capture_default_str();
  he->add_flag("--refine-intrinsics", ha->refine_intrinsics, "refine the intrinsics jointly");
  he->add_flag("--refine-pattern-scale", ha->refine_pattern_scale,
               "refine the printed pattern's scale jointly (the robot translations are metric)");
  he->add_flag("--drop-missing", ha->drop_missing,
               "drop images without the pattern (else an error)");
  he->add_option("--out", ha->out, "cell calibration file to write/update");
  he->add_option("--json", ha->json, "full report");
  he->callback([ha] { run_hand_eye(*ha); });

  add_calib_auto_command(*calib);
  add_calib_part_frame_command(*calib);
  if (auto* eval = app.get_subcommand("eval")) add_eval_calib_command(*eval);
}

}  // namespace cfrp::tools
