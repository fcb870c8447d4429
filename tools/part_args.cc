#include "tools/part_args.h"

#include <cstdio>
#include <filesystem>

#include "sim/parts.h"
#include "tools/commands.h"

namespace cfrp::tools {

namespace fs = std::filesystem;

PartArg load_part(const std::string& part, const std::string& units) {
  if (auto m = sim::make_named_part(part)) return {part, std::move(*m)};
  if (!fs::exists(part)) {
    std::string names;
    for (const auto& n : sim::part_names()) names += (names.empty() ? "" : ", ") + n;
    throw UsageError("--part '" + part + "' is neither a procedural part (" + names +
                     ") nor an existing mesh file");
  }
  double unit_m;
  try {
    unit_m = geometry::parse_length_unit(units);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--units: ") + e.what());
  }
  geometry::MeshLoadOptions opt;
  opt.unit_m = unit_m;
  auto loaded = geometry::load_mesh(part, opt);
  if (loaded.report.degenerate_faces_dropped > 0) {
    std::printf("note: %zu degenerate faces dropped from %s\n",
                loaded.report.degenerate_faces_dropped, part.c_str());
  }
  return {part, std::move(loaded.mesh)};
}

std::unique_ptr<sim::FibreField> load_field(const std::string& field,
                                            const geometry::TriangleMesh& mesh) {
  if (fs::exists(field) && fs::is_regular_file(field)) return sim::load_fibre_field(field, mesh);
  try {
    return sim::make_fibre_field(sim::fibre_field_preset(field));
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--field: ") + e.what() + " (or give a field file)");
  }
}

}  // namespace cfrp::tools
