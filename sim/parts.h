// Procedural test parts matching the published ones, in metres, as closed (watertight) solids.
//
// Part frame: X, Y span the footprint, centred on the origin; Z is up; the bottom face lies at
// Z = 0 and the inspected surface faces +Z. Faces are wound counter-clockwise seen from outside.
//
//   three_hills     400 × 400 × 20 mm, three rectangular hills with rounded flanks, ≈ 5 974 faces
//   spherical_bump  700 × 700 × 120 mm, a central hemisphere-like bump blended into a plate,
//                   ≈ 6 246 faces
//   complex_part    900 × 900 × 160 mm, automotive-like: ribs, fillets, a saddle, ≈ 81 690 faces
//
// Thread-safe free functions (pure).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "geometry/mesh.h"

namespace cfrp::sim {

geometry::TriangleMesh make_three_hills();
geometry::TriangleMesh make_spherical_bump();
geometry::TriangleMesh make_complex_part();

// The names above, in that order.
const std::vector<std::string>& part_names();
// The procedural part of that name, or nullopt.
std::optional<geometry::TriangleMesh> make_named_part(const std::string& name);

}  // namespace cfrp::sim
