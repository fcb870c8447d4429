# daemon: synchronizer, pipeline stages, scan sessions, DDS, cfrp-inspectd.
# Synchronizer (pose ↔ frame time alignment).
set(sync_sources clock_model.cc synchronizer.cc)
# DDS bus: topics, QoS profiles, Publisher / CommandSource and their DDS implementations.
set(bus_sources dds_bus.cc publisher.cc)
cfrp_module(cfrp_daemon
  SOURCES ${sync_sources} ${bus_sources}
  DEPS cfrp_geometry cfrp_idl cfrp_thirdparty)
target_link_libraries(cfrp_daemon PUBLIC cfrp_drivers)  # synchronizer: drivers::PoseSample
