# daemon: synchronizer, pipeline stages, scan sessions, DDS, cfrp-inspectd.
# Synchronizer (pose ↔ frame time alignment).
set(sync_sources clock_model.cc synchronizer.cc)
# DDS bus: topics, QoS profiles, Publisher / CommandSource and their DDS implementations.
set(bus_sources dds_bus.cc publisher.cc)
# Service: systemd notifications and watchdog, heartbeats of the pipeline threads.
set(service_sources service_notify.cc)
# Pipeline: stage threads and queues from camera + poses to the fused map and the store.
set(pipeline_sources pipeline.cc)
# The daemon's config file, scan sessions and service loop (cfrp-inspectd).
set(service_app_sources daemon_config.cc service.cc)
cfrp_module(cfrp_daemon
  SOURCES ${sync_sources} ${bus_sources} ${service_sources}
    ${pipeline_sources} ${service_app_sources}
  DEPS cfrp_geometry cfrp_config cfrp_calib cfrp_mapping cfrp_store cfrp_idl cfrp_thirdparty PkgConfig::SYSTEMD)
target_link_libraries(cfrp_daemon PUBLIC cfrp_drivers)  # synchronizer: drivers::PoseSample
target_link_libraries(cfrp_daemon PUBLIC spdlog::spdlog)

add_executable(cfrp-inspectd cfrp_inspectd.cc)
target_link_libraries(cfrp-inspectd PRIVATE cfrp_daemon CLI11::CLI11 cfrp_warnings)
# Thermography scan runner (issue 8): flash, IR sequence, PPT, glue segmentation, defects.
target_sources(cfrp_daemon PRIVATE thermo_scan.cc)
# Thermography mode of the service ([thermo], START_SCAN / THERMO_IN_POSITION / STOP_SCAN).
target_sources(cfrp_daemon PRIVATE thermo_station.cc)
target_link_libraries(cfrp_daemon PUBLIC cfrp_thermo)
# PLC handshake over Modbus TCP ([plc]; the daemon serves the register map).
target_sources(cfrp_daemon PRIVATE plc_handshake.cc)
target_link_libraries(cfrp_daemon PRIVATE PkgConfig::MODBUS)
