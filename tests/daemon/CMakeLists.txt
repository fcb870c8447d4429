# tests for daemon
# Real Cyclone DDS on loopback; each test process uses its own domain id and discovery tag.
cfrp_test(daemon_dds_test SOURCES dds_test.cc DEPS cfrp_daemon LABELS integration)
# Synchronizer and clock models with synthetic streams (no network).
cfrp_test(daemon_synchronizer_test SOURCES synchronizer_test.cc DEPS cfrp_daemon)
cfrp_test(daemon_service_notify_test SOURCES service_notify_test.cc DEPS cfrp_daemon)
# The pipeline in-process: simulator frames through fakes, real registration, fusion and store.
cfrp_test(daemon_pipeline_test SOURCES pipeline_test.cc DEPS cfrp_daemon cfrp_sim LABELS integration)
