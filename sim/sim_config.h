// The simulated cell's config file (sim.toml, reference: docs/sim-config.md) and the nominal
// sensor file (sensor.toml) that recordings carry.
//
// sim.toml has the tables [camera], [leds] (nominal sensor), [truth] (the hidden world: LED
// spread, lobe width, reflectance, noise), [path] and [cell]. sensor.toml has [camera] and
// [leds] only; both are read by the same functions, so a datasheet file can be shared.
// Strict: unknown keys, wrong types and out-of-range values are reported all at once with
// file:line (config::ConfigError).
#pragma once

#include <filesystem>

#include "sim/recording.h"
#include "sim/scan_path.h"
#include "sim/sensor.h"

namespace cfrp::sim {

struct SimConfig {
  SensorConfig sensor;
  ScanPathConfig path;
  CellConfig cell;
};

// Reads sim.toml over the defaults in `config` (keys absent from the file keep their values).
SimConfig load_sim_config(const std::filesystem::path& path, SimConfig config = {});
SimConfig parse_sim_config(std::string_view toml, std::string name, SimConfig config = {});

}  // namespace cfrp::sim
