cfrp_module(cfrp_geometry
  SOURCES pose.cc camera.cc mesh.cc mesh_io.cc
  DEPS cfrp_thirdparty)
target_link_libraries(cfrp_geometry PRIVATE assimp::assimp)
