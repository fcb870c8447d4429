// A stored scan's fused map, as `report` and `eval map` read it: the scan (by id, or the newest
// with bricks), its part (the given one, else the scan's; a mesh file must match the scan's mesh
// hash) and the map rebuilt from its bricks. The store is opened as the writer when no daemon
// holds it (recovering interrupted scans), otherwise read-only. Bad arguments: UsageError.
#pragma once

#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "mapping/fusion_map.h"
#include "store/scan_store.h"
#include "tools/part_args.h"

namespace cfrp::tools {

struct StoredMap {
  std::unique_ptr<store::ScanStore> db;
  store::ScanRecord scan;
  PartArg part;
  mapping::FusionMap map;
};

// scan_id 0: the newest scan with a fused map; part "": the part recorded with the scan.
StoredMap load_stored_map(const std::string& store_path, std::int64_t scan_id,
                          const std::string& part, const std::string& units);

// Summary of per-voxel figures for the JSON reports: mean, p05, median, p95, max (null if empty).
nlohmann::json quantiles(std::vector<double> v);

}  // namespace cfrp::tools
