# tests for drivers
# Pose stream: wire formats (unit) and the UDP source over loopback.
cfrp_test(drivers_pose_protocols_test SOURCES pose_protocols_test.cc DEPS cfrp_drivers)
cfrp_test(drivers_pose_udp_test SOURCES pose_udp_test.cc DEPS cfrp_drivers LABELS integration)
