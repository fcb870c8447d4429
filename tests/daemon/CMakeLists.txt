# tests for daemon
# Real Cyclone DDS on loopback; each test process uses its own domain id and discovery tag.
cfrp_test(daemon_dds_test SOURCES dds_test.cc DEPS cfrp_daemon LABELS integration)
# Synchronizer and clock models with synthetic streams (no network).
cfrp_test(daemon_synchronizer_test SOURCES synchronizer_test.cc DEPS cfrp_daemon)
cfrp_test(daemon_service_notify_test SOURCES service_notify_test.cc DEPS cfrp_daemon)
# The pipeline in-process: simulator frames through fakes, real registration, fusion and store.
cfrp_test(daemon_pipeline_test SOURCES pipeline_test.cc DEPS cfrp_daemon cfrp_sim LABELS integration)
# cfrp-inspectd under a real sd_notify socket: READY/STATUS/WATCHDOG/RELOADING/STOPPING.
cfrp_test(daemon_inspectd_test SOURCES inspectd_test.cc DEPS cfrp_daemon LABELS integration
  RESOURCE_LOCK aravis)
target_compile_definitions(daemon_inspectd_test PRIVATE CFRP_INSPECTD="$<TARGET_FILE:cfrp-inspectd>")
add_dependencies(daemon_inspectd_test cfrp-inspectd)
# The systemd unit: systemd-analyze verify and security (offline) where systemd-analyze exists.
cfrp_test(daemon_systemd_unit_test SOURCES systemd_unit_test.cc DEPS cfrp_daemon)
target_compile_definitions(daemon_systemd_unit_test PRIVATE
  CFRP_UNIT="${CMAKE_BINARY_DIR}/systemd/build-tree/cfrp-inspectd.service")
add_dependencies(daemon_systemd_unit_test cfrp-inspectd cfrp-inspect)
# Thermography scan runner: scripted camera; end to end against the simulated IR cell on loopback.
cfrp_test(daemon_thermo_scan_test SOURCES thermo_scan_test.cc DEPS cfrp_daemon cfrp_sim_ir cfrp_sim
  LABELS integration RESOURCE_LOCK aravis)
# Acceptance 3: faults on the live simulated cell against the real cfrp-inspectd (loopback).
cfrp_test(daemon_fault_test SOURCES fault_test.cc cell_harness.cc
  DEPS cfrp_daemon cfrp_store cfrp_mapping SQLite::SQLite3 nlohmann_json::nlohmann_json
  LABELS integration RESOURCE_LOCK aravis)
target_include_directories(daemon_fault_test PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(daemon_fault_test PRIVATE CFRP_INSPECTD="$<TARGET_FILE:cfrp-inspectd>"
  CFRP_INSPECT_BIN="$<TARGET_FILE:cfrp-inspect>")
add_dependencies(daemon_fault_test cfrp-inspectd cfrp-inspect)
# cfrp-inspect view against an in-process DDS publisher: the PLY holds the published voxels.
cfrp_test(daemon_view_test SOURCES view_test.cc cell_harness.cc
  DEPS cfrp_daemon cfrp_store cfrp_mapping SQLite::SQLite3 LABELS integration)
target_include_directories(daemon_view_test PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(daemon_view_test PRIVATE CFRP_INSPECTD="$<TARGET_FILE:cfrp-inspectd>"
  CFRP_INSPECT_BIN="$<TARGET_FILE:cfrp-inspect>")
add_dependencies(daemon_view_test cfrp-inspect)
# Thermography through cfrp-inspectd ([thermo], ThermoStation): config, scripted sequences, and the
# daemon end to end against the simulated IR cell (GigE Vision + Modbus flash + DDS, loopback).
cfrp_test(daemon_thermo_service_test SOURCES thermo_scan_service_test.cc
  DEPS cfrp_daemon cfrp_sim_ir cfrp_sim SQLite::SQLite3 nlohmann_json::nlohmann_json
  LABELS integration RESOURCE_LOCK aravis)
target_compile_definitions(daemon_thermo_service_test PRIVATE
  CFRP_INSPECTD="$<TARGET_FILE:cfrp-inspectd>")
add_dependencies(daemon_thermo_service_test cfrp-inspectd)
target_link_libraries(daemon_thermo_service_test PRIVATE PkgConfig::MODBUS)
# The PLC handshake's Modbus TCP server against a real libmodbus client on loopback.
cfrp_test(daemon_plc_handshake_test SOURCES plc_handshake_test.cc DEPS cfrp_daemon
  LABELS integration)
target_link_libraries(daemon_plc_handshake_test PRIVATE PkgConfig::MODBUS)
