// cfrp-inspect report: exports of a stored scan (docs/reports.md).
//   report --store FILE [--scan ID] --out DIR [--part NAME|FILE] [--units U] [--nominal FILE]
//          [--tolerance-deg X] [--width PX] [--height PX] [--no-pictures]
// Writes DIR/fused_map.ply, DIR/<layer>_<view>.png and DIR/report.json.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "mapping/coverage.h"
#include "mapping/deviation.h"
#include "mapping/exporters.h"
#include "mapping/fibre_estimator.h"
#include "mapping/fusion_map.h"
#include "sim/fibre_field.h"
#include "sim/parts.h"
#include "store/scan_store.h"
#include "tools/commands.h"
#include "tools/part_args.h"
#include "tools/stored_map.h"

namespace cfrp::tools {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct ReportArgs {
  std::string store;
  std::int64_t scan = 0;  // 0: the newest scan with bricks
  std::string out;
  std::string part;  // "": the scan's part name
  std::string units = "mm";
  std::string nominal;
  double tolerance_deg = 3.0;
  int width = 1200, height = 800;
  bool no_pictures = false;
};

// The voxel size written in a brick's header (bytes 4..7, f32; fusion_map.h).
double brick_voxel_size(std::span<const std::uint8_t> bytes) {
  if (bytes.size() < mapping::kBrickHeaderBytes) return 0;
  float s = 0;
  std::memcpy(&s, bytes.data() + 4, 4);
  return s;
}


}  // namespace

StoredMap load_stored_map(const std::string& store_path, std::int64_t scan_id,
                          const std::string& part_arg, const std::string& units) {
  if (!fs::exists(store_path)) throw UsageError("--store " + store_path + ": no such file");
  // Open as the writer when no daemon holds the store (this also recovers interrupted scans);
  // otherwise read what has been committed.
  StoredMap r;
  auto& db = r.db;
  try {
    db = std::make_unique<store::ScanStore>(store_path);
  } catch (const store::StoreBusyError&) {
    db = std::make_unique<store::ScanStore>(store_path,
                                            store::StoreConfig{.mode = store::StoreMode::kReader});
  }
  std::optional<store::ScanRecord> scan;
  if (scan_id != 0) {
    scan = db->scan(scan_id);
    if (!scan) throw UsageError("--scan " + std::to_string(scan_id) + ": no such scan in " + store_path);
  } else {
    const auto scans = db->list_scans();
    for (auto it = scans.rbegin(); it != scans.rend(); ++it) {
      if (it->num_bricks > 0) {
        scan = *it;
        break;
      }
    }
    if (!scan) throw UsageError(store_path + ": no scan with a fused map (give --scan ID)");
  }
  // The mesh: --part, else the part recorded with the scan.
  const std::string part = part_arg.empty() ? scan->info.part_name : part_arg;
  if (part.empty()) throw UsageError("the scan records no part name; give --part NAME|FILE");
  r.part = load_part(part, units);
  if (!sim::make_named_part(part) && scan->info.mesh_hash.rfind("fnv1a64:", 0) == 0) {
    const std::string h = store::mesh_file_hash(part);
    if (h != scan->info.mesh_hash) {
      throw UsageError("mesh " + part + " has hash " + h + " but scan " +
                       std::to_string(scan->id) + " was taken with " + scan->info.mesh_hash);
    }
  }
  // The fused map from its bricks.
  double voxel = 0;
  db->for_each_brick(scan->id, [&](std::int64_t, std::span<const std::uint8_t> b) {
    if (voxel == 0) voxel = brick_voxel_size(b);
  });
  mapping::FusionMapConfig map_config;
  if (voxel > 0) map_config.voxel_size_m = voxel;
  r.map = mapping::FusionMap(map_config);
  db->for_each_brick(scan->id, [&](std::int64_t key, std::span<const std::uint8_t> b) {
    try {
      r.map.load_brick(key, b);
    } catch (const std::exception& e) {
      throw std::runtime_error(store_path + ": scan " + std::to_string(scan->id) + ", brick " +
                               std::to_string(key) + ": " + e.what());
    }
  });
  r.scan = *scan;
  return r;
}

nlohmann::json quantiles(std::vector<double> v) {
  if (v.empty()) return nullptr;
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v[static_cast<std::size_t>(p * (v.size() - 1) + 0.5)]; };
  double sum = 0;
  for (const double x : v) sum += x;
  return {{"mean", sum / v.size()}, {"p05", q(0.05)}, {"median", q(0.5)},
          {"p95", q(0.95)},         {"max", v.back()}};
}

namespace {

void run_report(const ReportArgs& a) {
  if (a.store.empty() || a.out.empty()) throw UsageError("report needs --store FILE and --out DIR");
  StoredMap stored = load_stored_map(a.store, a.scan, a.part, a.units);
  const std::optional<store::ScanRecord> scan = stored.scan;
  const PartArg& mesh = stored.part;
  mapping::FusionMap& map = stored.map;
  const std::string part = a.part.empty() ? scan->info.part_name : a.part;
  fs::create_directories(a.out);
  const fs::path out(a.out);

  const mapping::CoverageReport coverage = mapping::compute_coverage(mesh.mesh, map);
  std::optional<mapping::DeviationReport> deviation;
  if (!a.nominal.empty()) {
    const auto nominal = mapping::load_nominal_field(a.nominal, mesh.mesh);
    deviation = mapping::compute_deviation(mesh.mesh, map, nominal,
                                           {.tolerance_deg = a.tolerance_deg});
  }
  const auto points = mapping::points_from_map(
      map, deviation ? std::span<const float>(deviation->voxel_deg) : std::span<const float>());
  json files = json::array();
  mapping::write_fused_ply(out / "fused_map.ply", points);
  files.push_back("fused_map.ply");
  if (!a.no_pictures) {
    mapping::PictureConfig pc;
    pc.width_px = a.width;
    pc.height_px = a.height;
    pc.match_distance_m = 3 * map.config().voxel_size_m;
    pc.deviation_tolerance_deg = a.tolerance_deg;
    pc.deviation_max_deg = std::max(10.0, 2 * a.tolerance_deg);
    pc.title = fs::path(part).stem().string();
    if (const auto problems = pc.validate(); !problems.empty()) {
      throw UsageError("--width/--height: " + problems.front());
    }
    std::vector<mapping::PictureLayer> layers = {mapping::PictureLayer::kAzimuth,
                                                 mapping::PictureLayer::kCoverage};
    if (deviation) layers.push_back(mapping::PictureLayer::kDeviation);
    const auto views = mapping::default_views();
    for (const auto& f : mapping::write_pictures(
             out, {&mesh.mesh, points, coverage.face_fraction}, layers, views, pc)) {
      files.push_back(f.filename().string());
    }
  }

  // report.json
  constexpr double kDeg = 180.0 / std::numbers::pi;
  std::vector<double> incl, conf, dist, counts;
  std::uint64_t no_fibre = 0;
  map.for_each_voxel([&](const mapping::FusedVoxel& v) {
    if (!v.fibre) {  // inspected, no fibre axis (resin, gaps): coverage only
      ++no_fibre;
      return;
    }
    incl.push_back(v.inclination_rad * kDeg);
    conf.push_back(v.confidence);
    dist.push_back(v.distance_m * 1e3);
    counts.push_back(v.count);
  });
  json regions = json::array();
  for (std::size_t i = 0; i < coverage.regions.size() && i < 20; ++i) {
    const auto& r = coverage.regions[i];
    regions.push_back({{"faces", r.faces.size()},
                       {"area_mm2", r.area_m2 * 1e6},
                       {"uncovered_area_mm2", r.uncovered_area_m2 * 1e6},
                       {"box_min_mm", {r.box_min.x() * 1e3, r.box_min.y() * 1e3, r.box_min.z() * 1e3}},
                       {"box_max_mm", {r.box_max.x() * 1e3, r.box_max.y() * 1e3, r.box_max.z() * 1e3}}});
  }
  json summary = nullptr;
  if (!scan->summary_json.empty()) {
    summary = json::parse(scan->summary_json, nullptr, /*allow_exceptions=*/false);
    if (summary.is_discarded()) summary = scan->summary_json;  // keep it as text
  }
  const auto& c = map.counters();
  json report = {
      {"scan",
       {{"id", scan->id},
        {"part", scan->info.part_name},
        {"mesh_hash", scan->info.mesh_hash},
        {"calibration", scan->info.calibration},
        {"state", store::to_string(scan->state)},
        {"start_ns", scan->start_ns},
        {"end_ns", scan->end_ns ? json(*scan->end_ns) : json(nullptr)},
        {"checkpoints", scan->checkpoint_seq},
        {"summary", summary}}},
      {"map",
       {{"voxel_size_mm", map.config().voxel_size_m * 1e3},
        {"voxels", map.num_voxels()},
        {"voxels_no_fibre", no_fibre},
        {"bricks", map.num_bricks()}}},
      {"coverage",
       {{"fraction", coverage.fraction},
        {"total_area_mm2", coverage.total_area_m2 * 1e6},
        {"covered_area_mm2", coverage.covered_area_m2 * 1e6},
        {"uncovered_regions", coverage.regions.size()},
        {"largest_uncovered_regions", regions}}},
      {"accuracy",
       {{"note", "view quality of the fused best views; errors against ground truth: eval fibre"},
        {"inclination_deg", quantiles(incl)},
        {"distance_mm", quantiles(dist)},
        {"confidence", quantiles(conf)},
        {"measurements_per_voxel", quantiles(counts)}}},
      {"deviation", nullptr},
      {"counters",
       {{"voxels_loaded", map.num_voxels()},
        {"offered", c.offered},
        {"accepted", c.accepted},
        {"rejected_inclination", c.rejected_inclination},
        {"rejected_distance", c.rejected_distance},
        {"rejected_invalid", c.rejected_invalid}}},
      {"files", files}};
  if (deviation) {
    const auto& d = *deviation;
    report["deviation"] = {{"nominal", a.nominal},
                           {"tolerance_deg", a.tolerance_deg},
                           {"voxels", d.voxels},
                           {"voxels_failed", d.voxels_failed},
                           {"voxels_skipped", d.voxels_skipped},
                           {"failed_fraction", d.voxels ? double(d.voxels_failed) / d.voxels : 0.0},
                           {"mean_deg", d.mean_deg},
                           {"rms_deg", d.rms_deg},
                           {"median_deg", d.median_deg},
                           {"p95_deg", d.p95_deg},
                           {"max_deg", d.max_deg},
                           {"failed_area_voxels_mm2", d.failed_area_voxels_m2 * 1e6},
                           {"failed_area_faces_mm2", d.failed_area_faces_m2 * 1e6},
                           {"faces_failed", d.faces_failed},
                           {"pass", d.voxels_failed == 0}};
  }
  std::ofstream(out / "report.json") << report.dump(2) << "\n";
  std::printf("scan %lld (%s, %s): %zu voxels, coverage %.1f %%%s\nwrote %zu files to %s\n",
              static_cast<long long>(scan->id), scan->info.part_name.c_str(),
              store::to_string(scan->state), map.num_voxels(), 100 * coverage.fraction,
              deviation ? (", deviation p95 " + std::to_string(deviation->p95_deg) + " deg").c_str()
                        : "",
              files.size() + 1, a.out.c_str());
}


struct SynthArgs {
  std::string part;
  std::string units = "mm";
  std::string field = "ud0";
  std::string store;
  std::string nominal_out;
  double patch_deg = 5, patch_radius_mm = 40, patch_x_mm = 0, patch_y_mm = 0;
  double density = 2;  // measurements per voxel area
  int checkpoints = 20;
  std::uint64_t seed = 1;
};

// A synthetic scan for demos and documentation pictures: measurements on random surface points
// (uniform in area) with the simulator's fibre field (plus a misalignment patch) as the fibre
// direction, seen by a top-down sensor at the stand-off (view inclination = angle between the
// face normal and +Z, so the 10° filter leaves steep flanks uncovered). Inserted into a
// FusionMap and checkpointed into the store like a daemon's scan; the nominal field (the same
// field without patch and waviness) is written for the deviation.
void run_synth(const SynthArgs& a) {
  const PartArg part = load_part(a.part, a.units);
  const auto& mesh = part.mesh;
  sim::FibreFieldConfig truth_cfg;
  try {
    truth_cfg = sim::fibre_field_preset(a.field);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--field: ") + e.what());
  }
  sim::FibreFieldConfig nominal_cfg = truth_cfg;
  nominal_cfg.waviness_std_deg = 0;
  nominal_cfg.patch = {};
  truth_cfg.patch = {a.patch_x_mm, a.patch_y_mm, a.patch_deg != 0 ? a.patch_radius_mm : 0,
                     a.patch_deg};
  const auto truth = sim::make_fibre_field(truth_cfg);
  if (!a.nominal_out.empty()) {
    sim::write_fibre_field(a.nominal_out, mesh, *sim::make_fibre_field(nominal_cfg));
  }
  mapping::FusionMap map;
  const double s = map.config().voxel_size_m;
  std::mt19937_64 rng(a.seed);
  std::uniform_real_distribution<double> u(0, 1);
  // Faces in a random order so the checkpoints cut the scan into interleaved pieces.
  std::vector<mapping::Measurement> ms;
  for (std::size_t f = 0; f < mesh.num_faces(); ++f) {
    const double expect = mesh.face_areas()[f] / (s * s) * a.density;
    const auto n = static_cast<std::size_t>(expect) + (u(rng) < expect - std::floor(expect) ? 1 : 0);
    const int fi = static_cast<int>(f);
    const Eigen::Vector3d v0 = mesh.vertex(fi, 0).cast<double>();
    const Eigen::Vector3d e1 = mesh.vertex(fi, 1).cast<double>() - v0;
    const Eigen::Vector3d e2 = mesh.vertex(fi, 2).cast<double>() - v0;
    const Eigen::Vector3d nf = mesh.face_normals()[f].cast<double>();
    Eigen::Vector3d t1, t2;
    mapping::tangent_basis(nf, t1, t2);
    for (std::size_t i = 0; i < n; ++i) {
      double x = u(rng), y = u(rng);
      if (x + y > 1) {
        x = 1 - x;
        y = 1 - y;
      }
      const Eigen::Vector3d p = v0 + x * e1 + y * e2;
      const Eigen::Vector3d d = truth->sample(p, nf, fi).direction;
      double psi = std::atan2(d.dot(t2), d.dot(t1));
      psi = std::fmod(psi + 2 * std::numbers::pi, std::numbers::pi);
      mapping::Measurement m;
      m.time_ns = static_cast<std::int64_t>(ms.size());
      m.point = p.cast<float>();
      m.normal = nf.cast<float>();
      m.direction = d.cast<float>();
      m.azimuth_rad = static_cast<float>(psi);
      m.confidence = static_cast<float>(0.3 + 0.7 * u(rng));
      m.inclination_rad = static_cast<float>(std::acos(std::clamp(nf.z(), -1.0, 1.0)));
      m.distance_m = static_cast<float>(0.15 + 0.004 * (u(rng) - 0.5));
      m.triangle_id = fi;
      m.frame_id = static_cast<std::uint32_t>(ms.size() / 4096);
      ms.push_back(m);
    }
  }
  store::ScanStore db(a.store);
  const std::int64_t id = db.create_scan(
      {part.label, sim::make_named_part(a.part) ? "" : store::mesh_file_hash(a.part), "synthetic",
       "# cfrp-inspect report synth --field " + a.field + "\n"});
  db.set_state(id, store::ScanState::kScanning);
  const std::size_t per = std::max<std::size_t>(1, ms.size() / std::max(1, a.checkpoints));
  for (std::size_t i = 0; i < ms.size(); i += per) {
    map.insert(std::span(ms).subspan(i, std::min(per, ms.size() - i)), 2);
    const auto dirty = map.encode_dirty_bricks(false);
    std::vector<store::BrickView> views;
    for (const auto& b : dirty) views.push_back({b.key, b.bytes});
    db.checkpoint(id, views);
    map.clear_dirty();
  }
  const auto& c = map.counters();
  const json summary = {{"offered", c.offered},
                        {"accepted", c.accepted},
                        {"rejected_inclination", c.rejected_inclination},
                        {"rejected_distance", c.rejected_distance},
                        {"voxels", map.num_voxels()}};
  db.close_scan(id, store::ScanState::kDone, summary.dump());
  std::printf("scan %lld of %s: %zu measurements, %zu voxels, %zu bricks in %s\n",
              static_cast<long long>(id), part.label.c_str(), ms.size(), map.num_voxels(),
              map.num_bricks(), a.store.c_str());
}

}  // namespace

void add_report_commands(CLI::App& app) {
  auto a = std::make_shared<ReportArgs>();
  auto* report = app.add_subcommand(
      "report", "exports of a stored scan: fused_map.ply, PNG pictures, report.json");
  report->add_option("--store", a->store, "scan store (SQLite file); required");
  report->add_option("--scan", a->scan, "scan id (default: the newest scan with a fused map)");
  report->add_option("--out", a->out, "output directory; required");
  report->add_option("--part", a->part,
                     "procedural part name or mesh file (default: the scan's part)");
  report->add_option("--units", a->units, "unit of a mesh file: mm|m|cm|in")->capture_default_str();
  report->add_option("--nominal", a->nominal,
                     "nominal fibre field (per-face PLY, docs/fibre-field.md) for the deviation");
  report->add_option("--tolerance-deg", a->tolerance_deg, "deviation tolerance")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 90.0));
  report->add_option("--width", a->width, "picture width (px)")->capture_default_str();
  report->add_option("--height", a->height, "picture height (px)")->capture_default_str();
  report->add_flag("--no-pictures", a->no_pictures, "skip the PNG pictures");
  report->callback([a, report] {
    if (report->get_subcommands().empty()) run_report(*a);
  });

  auto sa = std::make_shared<SynthArgs>();
  auto* synth = report->add_subcommand(
      "synth", "write a synthetic scan of a part into a store (demos, documentation pictures)");
  synth->add_option("--part", sa->part, "procedural part name or mesh file")->required();
  synth->add_option("--units", sa->units, "unit of a mesh file")->capture_default_str();
  synth->add_option("--field", sa->field, "fibre field preset (ud0, weave, twill, ...)")
      ->capture_default_str();
  synth->add_option("--store", sa->store, "scan store to write (created if missing)")->required();
  synth->add_option("--nominal-out", sa->nominal_out,
                    "write the nominal field (no patch, no waviness) here");
  synth->add_option("--patch-deg", sa->patch_deg, "misalignment patch (0: none)")
      ->capture_default_str();
  synth->add_option("--patch-radius-mm", sa->patch_radius_mm)->capture_default_str();
  synth->add_option("--patch-x-mm", sa->patch_x_mm)->capture_default_str();
  synth->add_option("--patch-y-mm", sa->patch_y_mm)->capture_default_str();
  synth->add_option("--density", sa->density, "measurements per voxel area")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 50.0));
  synth->add_option("--checkpoints", sa->checkpoints)->capture_default_str();
  synth->add_option("--seed", sa->seed)->capture_default_str();
  synth->callback([sa] { run_synth(*sa); });
}

}  // namespace cfrp::tools
