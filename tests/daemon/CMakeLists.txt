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
