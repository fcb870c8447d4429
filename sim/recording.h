// A recorded scan of the simulated work-cell: what the camera and the robot stream would have
// delivered, plus the hidden ground truth for evaluation. Format: docs/recording.md.
//
//   DIR/recording.json   metadata: format version, part, units, path, counts, clocks
//   DIR/sensor.toml      nominal sensor model (what the measuring side may read)
//   DIR/calibration.json T_base_part and T_flange_camera as a calibration would give them
//   DIR/part.ply         the part mesh (mm)
//   DIR/frames.csv       one row per frame: id, LED, camera-clock exposure start, file
//   DIR/frames/NNNNNN.png  16-bit PNG, values 0 … 2^bit_depth − 1 (not shifted)
//   DIR/poses.csv        the robot stream: seq, controller time, reported T_base_flange
//   DIR/truth/           hidden: truth.json (sensor truth, true poses per frame, field), and
//                        NNNNNN.bin.gz per-pixel ground truth of frame NNNNNN
//
// Thread-compatible free functions.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <random>
#include <string>

#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "sim/fibre_field.h"
#include "sim/renderer.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"

namespace cfrp::sim {

// Geometry of the cell and of the robot's pose stream (hidden truth unless stated).
struct CellConfig {
  geometry::Pose3 T_base_part = default_T_base_part();
  geometry::Pose3 T_flange_camera = default_T_flange_camera();
  double robot_rate_hz = 250;
  double pose_noise_m = 0.05e-3;   // reported vs true, per axis rms
  double pose_noise_deg = 0.01;    // reported vs true, rotation rms
  double controller_offset_s = 0;  // controller clock = true time + offset
  double camera_offset_s = 0;      // camera device clock = true time + offset
  double lead_in_s = 0.2;          // robot stream starts this long before the first exposure

  static geometry::Pose3 default_T_base_part();
  static geometry::Pose3 default_T_flange_camera();
};

struct RecordingRequest {
  std::string part_label;             // name or file path, for the record
  const geometry::TriangleMesh* mesh = nullptr;  // borrowed
  const FibreField* field = nullptr;             // borrowed
  std::string field_label;
  SensorConfig sensor;
  ScanPathConfig path;
  CellConfig cell;
  int frames = 64;          // frames to render (from the start of the path), ≥ 1
  double start_s = 0;       // path time of the first exposure
  int truth_stride = 1;     // write ground truth every k-th frame (0: none)
  std::uint64_t seed = 1;
  int threads = 2;
};

struct RecordingSummary {
  int frames = 0;
  int truth_frames = 0;
  std::size_t poses = 0;
  double path_seconds = 0;    // length of the planned path
  double scan_seconds = 0;    // time span of the recorded frames
  double render_seconds = 0;  // wall time spent rendering
  double hit_fraction = 0;    // mean fraction of pixels that see the part
  double mean_dn = 0;         // mean pixel value over all frames
  double max_dn = 0;
};

// A reported robot pose: T plus Gaussian noise, sigma_m per axis on the translation and a rotation
// of sigma_rad per axis (rotation vector) applied on the left (in the base frame).
geometry::Pose3 perturb_pose(const geometry::Pose3& T, std::mt19937_64& rng, double sigma_m,
                             double sigma_rad);

// Renders and writes the recording. Throws std::invalid_argument for invalid requests and
// std::runtime_error for I/O failures (the message names the file).
RecordingSummary record_scan(const RecordingRequest& request, const std::filesystem::path& out,
                             const std::function<void(int done, int total)>& progress = {});

}  // namespace cfrp::sim
