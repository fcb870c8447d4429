# tests for drivers
# Camera, illumination, robot motion (real drivers against the simulated cell over loopback).
cfrp_test(drivers_aravis_camera_test SOURCES aravis_camera_test.cc DEPS cfrp_drivers cfrp_sim
  LABELS integration RESOURCE_LOCK aravis)
cfrp_test(drivers_aravis_camera_slow_test SOURCES aravis_camera_slow_test.cc
  DEPS cfrp_drivers cfrp_sim LABELS slow RESOURCE_LOCK aravis)
# Pose stream: wire formats (unit) and the UDP source over loopback.
cfrp_test(drivers_pose_protocols_test SOURCES pose_protocols_test.cc DEPS cfrp_drivers)
cfrp_test(drivers_host_clock_test SOURCES host_clock_test.cc DEPS cfrp_drivers)
cfrp_test(drivers_pose_udp_test SOURCES pose_udp_test.cc DEPS cfrp_drivers LABELS integration)
cfrp_test(drivers_illumination_test SOURCES illumination_test.cc DEPS cfrp_drivers cfrp_sim
  LABELS integration)
cfrp_test(drivers_robot_motion_test SOURCES robot_motion_test.cc DEPS cfrp_drivers cfrp_sim
  LABELS integration)
cfrp_test(drivers_pose_stream_sim_test SOURCES pose_stream_sim_test.cc DEPS cfrp_drivers cfrp_sim
  LABELS integration)
