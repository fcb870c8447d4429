# tests for daemon
# Real Cyclone DDS on loopback; each test process uses its own domain id and discovery tag.
cfrp_test(daemon_dds_test SOURCES dds_test.cc DEPS cfrp_daemon LABELS integration)
# Synchronizer and clock models with synthetic streams (no network).
cfrp_test(daemon_synchronizer_test SOURCES synchronizer_test.cc DEPS cfrp_daemon)
