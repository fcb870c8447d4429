#include "calib/calibration_file.h"

#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "calib/internal/file_header.h"
#include "config/document.h"
#include "config/pose_keys.h"
#include "config/table.h"

namespace cfrp::calib {
namespace {

constexpr const char* kFormat = "cfrp-cell-calibration";

void write_pose(std::ostream& out, const char* name, const geometry::Pose3& T) {
  const auto v = geometry::to_xyz_wxyz(T);
  out << "\n[" << name << "]\n"
      << "xyz_m = [" << v[0] << ", " << v[1] << ", " << v[2] << "]\n"
      << "q_wxyz = [" << v[3] << ", " << v[4] << ", " << v[5] << ", " << v[6] << "]\n";
}

std::optional<geometry::Pose3> read_pose_table(const config::Table& root, const char* name) {
  if (!root.has(name)) return std::nullopt;
  const config::Table t = root.table(name);
  t.require("q_wxyz");
  t.check(t.has("xyz_m") || t.has("xyz_mm"), "xyz_m", "missing translation (xyz_m or xyz_mm)");
  geometry::Pose3 T = geometry::Pose3::Identity();
  config::read_pose(t, T);
  return T;
}

CellCalibration read(const config::Document& doc) {
  const config::Table root = doc.root();
  CellCalibration c;
  internal::read_file_header(root, kFormat, 1);
  if (root.has("camera")) {
    const config::Table t = root.table("camera");
    geometry::CameraIntrinsics k;
    for (const char* key :
         {"width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "distortion"})
      t.require(key);
    t.get("width_px", k.width, config::Range::between(16, 16384));
    t.get("height_px", k.height, config::Range::between(16, 16384));
    t.get("fx_px", k.fx, config::Range::above(0));
    t.get("fy_px", k.fy, config::Range::above(0));
    t.get("cx_px", k.cx);
    t.get("cy_px", k.cy);
    std::array<double, 5> d{};
    t.get("distortion", d);
    k.distortion = {d[0], d[1], d[2], d[3], d[4]};
    c.camera = k;
  }
  c.T_flange_camera = read_pose_table(root, "T_flange_camera");
  c.T_base_pattern = read_pose_table(root, "T_base_pattern");
  c.T_base_part = read_pose_table(root, "T_base_part");
  if (root.has("quality")) {
    const config::Table q = root.table("quality");
    q.get("method", c.method);
    q.get("samples", c.samples, config::Range::at_least(0));
    q.get("rms_px", c.rms_px, config::Range::at_least(0));
    std::array<double, 3> a{}, b{};
    q.get("sigma_rotation_deg", a, config::Range::at_least(0));
    q.get("sigma_translation_mm", b, config::Range::at_least(0));
    c.sigma_rotation_deg = {a[0], a[1], a[2]};
    c.sigma_translation_mm = {b[0], b[1], b[2]};
  }
  doc.finish();
  return c;
}

}  // namespace

std::string format_cell_calibration(const CellCalibration& c) {
  std::ostringstream out;
  out << std::setprecision(12);
  out << "# cfrp-inspect cell calibration (docs/calibration.md). T_a_b maps points from b to a;\n"
      << "# metres, Hamilton quaternions (w, x, y, z).\n";
  internal::write_file_header(out, kFormat, 1);
  if (c.camera) {
    const auto& k = *c.camera;
    out << "\n[camera]  # intrinsics, OpenCV plumb-bob model (same keys as sensor.toml)\n"
        << "width_px = " << k.width << "\nheight_px = " << k.height << "\nfx_px = " << k.fx
        << "\nfy_px = " << k.fy << "\ncx_px = " << k.cx << "\ncy_px = " << k.cy
        << "\ndistortion = [" << k.distortion.k1 << ", " << k.distortion.k2 << ", "
        << k.distortion.p1 << ", " << k.distortion.p2 << ", " << k.distortion.k3 << "]\n";
  }
  if (c.T_flange_camera) write_pose(out, "T_flange_camera", *c.T_flange_camera);
  if (c.T_base_pattern) write_pose(out, "T_base_pattern", *c.T_base_pattern);
  if (c.T_base_part) write_pose(out, "T_base_part", *c.T_base_part);
  if (!c.method.empty() || c.samples > 0) {
    out << "\n[quality]  # provenance, informational\n"
        << "method = \"" << c.method << "\"\nsamples = " << c.samples << "\nrms_px = " << c.rms_px
        << "\nsigma_rotation_deg = [" << c.sigma_rotation_deg[0] << ", " << c.sigma_rotation_deg[1]
        << ", " << c.sigma_rotation_deg[2] << "]\nsigma_translation_mm = ["
        << c.sigma_translation_mm[0] << ", " << c.sigma_translation_mm[1] << ", "
        << c.sigma_translation_mm[2] << "]\n";
  }
  return out.str();
}

void write_cell_calibration(const CellCalibration& c, const std::filesystem::path& path) {
  std::ofstream f(path);
  if (!f) throw std::runtime_error("cannot write " + path.string());
  f << format_cell_calibration(c);
  if (!f) throw std::runtime_error("error writing " + path.string());
}

CellCalibration load_cell_calibration(const std::filesystem::path& path) {
  return read(config::Document::from_file(path));
}

CellCalibration parse_cell_calibration(std::string_view toml, std::string name) {
  return read(config::Document::from_string(toml, std::move(name)));
}

CellCalibration merge(const CellCalibration& base, const CellCalibration& u) {
  CellCalibration c = base;
  if (u.camera) c.camera = u.camera;
  if (u.T_flange_camera) c.T_flange_camera = u.T_flange_camera;
  if (u.T_base_pattern) c.T_base_pattern = u.T_base_pattern;
  if (u.T_base_part) c.T_base_part = u.T_base_part;
  if (!u.method.empty()) {
    c.method = u.method;
    c.samples = u.samples;
    c.rms_px = u.rms_px;
    c.sigma_rotation_deg = u.sigma_rotation_deg;
    c.sigma_translation_mm = u.sigma_translation_mm;
  }
  return c;
}

}  // namespace cfrp::calib
