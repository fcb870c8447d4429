# Tests for cfrp_geometry (geometry/). Suites: MeshIo*Test, PoseTest, Camera*Test.
cfrp_test(geometry_mesh_io_test SOURCES mesh_io_test.cc DEPS cfrp_geometry)
cfrp_test(geometry_pose_test SOURCES pose_test.cc DEPS cfrp_geometry)
cfrp_test(geometry_camera_test SOURCES camera_test.cc DEPS cfrp_geometry ${OpenCV_LIBS})
