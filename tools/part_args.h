// Command-line arguments shared by subcommands: a part (procedural name or mesh file + unit) and
// a fibre field (preset name or per-face file). Errors in what the user typed are UsageErrors.
#pragma once

#include <memory>
#include <string>

#include "geometry/mesh.h"
#include "sim/fibre_field.h"

namespace cfrp::tools {

struct PartArg {
  std::string label;
  geometry::TriangleMesh mesh;
};

PartArg load_part(const std::string& part, const std::string& units);
std::unique_ptr<sim::FibreField> load_field(const std::string& field,
                                            const geometry::TriangleMesh& mesh);

}  // namespace cfrp::tools
