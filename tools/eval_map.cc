// cfrp-inspect eval map: a stored scan's fused map scored against the simulator's fibre field at
// each voxel's own point (evaluation only: reads the simulator's truth).
//   eval map --store FILE [--scan ID] --part NAME --field PRESET|FILE [--json FILE]
//            [--voxels-csv FILE]
// Per voxel: the in-plane axial angle between the fused direction and the true direction at the
// voxel's point and normal (sim::FibreField::sample), the figure `eval fibre` gives per pixel;
// like eval fibre, voxels on a gap of the field (coverage < 0.5: no fibre) are not scored.
// `report --nominal` compares with a per-face field instead, which misses the field's variation
// inside a face.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <string>
#include <vector>

#include "mapping/deviation.h"
#include "tools/commands.h"
#include "tools/part_args.h"
#include "tools/stored_map.h"

namespace cfrp::tools {
namespace {

struct EvalMapArgs {
  std::string store, part, field, units = "mm", json, voxels_csv;
  std::int64_t scan = 0;
  double flat_deg = 2.0;  // a voxel is "flat" when its normal is within this of the part's +z
};

// quantiles() (stored_map.h) with the voxel count.
nlohmann::json stats(const std::vector<double>& v) {
  nlohmann::json j = quantiles(v);
  if (!j.is_null()) j["voxels"] = v.size();
  return j;
}

void run_eval_map(const EvalMapArgs& a) {
  if (a.store.empty() || a.field.empty()) throw UsageError("eval map needs --store FILE and --field F");
  if (!(a.flat_deg > 0 && a.flat_deg < 90)) throw UsageError("--flat-deg must be in (0, 90)");
  StoredMap stored = load_stored_map(a.store, a.scan, a.part, a.units);
  const auto field = load_field(a.field, stored.part.mesh);
  const double cos_flat = std::cos(a.flat_deg * std::numbers::pi / 180);
  std::vector<double> all, flat, curved;
  std::uint64_t skipped = 0, on_gaps = 0, no_fibre = 0;
  std::ofstream csv;
  if (!a.voxels_csv.empty()) {
    csv.open(a.voxels_csv);
    if (!csv) throw std::runtime_error("cannot write " + a.voxels_csv);
    csv << "x_mm,y_mm,z_mm,nx,ny,nz,error_deg,confidence,inclination_deg,distance_mm,count,"
           "frame_id,triangle_id\n";
  }
  stored.map.for_each_voxel([&](const mapping::FusedVoxel& v) {
    if (!v.fibre) {  // the map's own "no fibre" voxels: nothing to score
      ++no_fibre;
      return;
    }
    const int faces = static_cast<int>(stored.part.mesh.num_faces());
    if (v.triangle_id < 0 || v.triangle_id >= faces || !v.direction.allFinite()) {
      ++skipped;
      return;
    }
    const sim::FibreSample sample =
        field->sample(v.point.cast<double>(), v.normal.cast<double>(), v.triangle_id);
    // A gap (resin between tows): no fibre to score against, as in eval fibre; its voxels are
    // counted apart (the map marks them itself: their confidence, the modulation, is low).
    if (sample.coverage < 0.5) {
      ++on_gaps;
      return;
    }
    const Eigen::Vector3f truth = sample.direction.cast<float>();
    const double deg = mapping::axial_deviation_rad(v.direction, truth, v.normal) * 180 /
                       std::numbers::pi;
    if (!std::isfinite(deg)) {
      ++skipped;
      return;
    }
    all.push_back(deg);
    if (csv.is_open()) {
      char row[256];
      std::snprintf(row, sizeof row, "%.3f,%.3f,%.3f,%.4f,%.4f,%.4f,%.4f,%.4f,%.3f,%.3f,%u,%u,%d\n",
                    v.point.x() * 1e3, v.point.y() * 1e3, v.point.z() * 1e3, v.normal.x(),
                    v.normal.y(), v.normal.z(), deg, v.confidence,
                    v.inclination_rad * 180 / std::numbers::pi, v.distance_m * 1e3, v.count,
                    v.frame_id, v.triangle_id);
      csv << row;
    }
    (std::abs(v.normal.z()) >= cos_flat ? flat : curved).push_back(deg);
  });
  const nlohmann::json j = {{"store", a.store},
                            {"scan", stored.scan.id},
                            {"part", stored.part.label},
                            {"field", a.field},
                            {"flat_deg", a.flat_deg},
                            {"voxels_in_map", stored.map.num_voxels()},
                            {"voxels_skipped", skipped},
                            {"voxels_on_gaps", on_gaps},
                            {"voxels_no_fibre", no_fibre},
                            {"azimuth_error_deg",
                             {{"all", stats(all)}, {"flat", stats(flat)}, {"curved", stats(curved)}}}};
  const auto line = [&](const char* name, const nlohmann::json& s) {
    if (s.is_null()) return;
    std::printf("  %-7s %8llu voxels  mean %.3f°  median %.3f°  p95 %.3f°\n", name,
                static_cast<unsigned long long>(s["voxels"].get<std::uint64_t>()),
                s["mean"].get<double>(), s["median"].get<double>(), s["p95"].get<double>());
  };
  std::printf("scan %lld of %s against the field %s (at each voxel's point):\n",
              static_cast<long long>(stored.scan.id), a.store.c_str(), a.field.c_str());
  line("all", j["azimuth_error_deg"]["all"]);
  line("flat", j["azimuth_error_deg"]["flat"]);
  line("curved", j["azimuth_error_deg"]["curved"]);
  std::printf("  not scored: %llu voxels on gaps (no fibre in the field), %llu invalid\n",
              static_cast<unsigned long long>(on_gaps), static_cast<unsigned long long>(skipped));
  if (csv.is_open() && !csv.flush()) throw std::runtime_error("cannot write " + a.voxels_csv);
  if (!a.json.empty()) {
    std::ofstream out(a.json);
    out << j.dump(2) << "\n";
    if (!out) throw std::runtime_error("cannot write " + a.json);
  }
}

}  // namespace

void add_eval_map_command(CLI::App& app) {
  CLI::App* eval = app.get_subcommand("eval");
  auto* cmd = eval->add_subcommand(
      "map", "a stored scan's fused map against the simulator's fibre field at each voxel");
  auto a = std::make_shared<EvalMapArgs>();
  cmd->add_option("--store", a->store, "scan store (SQLite)")->required();
  cmd->add_option("--scan", a->scan, "scan id (default: the newest with a fused map)");
  cmd->add_option("--part", a->part, "procedural part or mesh file (default: the scan's part)");
  cmd->add_option("--units", a->units, "mesh file units")->capture_default_str();
  cmd->add_option("--field", a->field, "fibre field preset or per-face file (the truth)")
      ->required();
  cmd->add_option("--flat-deg", a->flat_deg, "flat: normal within this of +z")
      ->capture_default_str();
  cmd->add_option("--json", a->json, "write the result here");
  cmd->add_option("--voxels-csv", a->voxels_csv,
                  "write one row per scored voxel (point, normal, error, view quality)");
  cmd->callback([a] { run_eval_map(*a); });
}

}  // namespace cfrp::tools
