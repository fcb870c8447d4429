# cfrp_config: TOML -> typed, validated config structs; strict (unknown keys are errors); reload
# diffing. Public headers: document.h, table.h, config_error.h, pose_keys.h.
cfrp_module(cfrp_config
  SOURCES
    config_error.cc
    document.cc
    table.cc
    internal/nesting_scan.cc
    internal/state.cc
    pose_keys.cc
  DEPS tomlplusplus::tomlplusplus cfrp_geometry)
