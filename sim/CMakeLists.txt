cfrp_module(cfrp_sim
  SOURCES sensor.cc ray_caster.cc renderer.cc scan_path.cc recording.cc parts.cc fibre_field.cc
          sim_config.cc
  DEPS cfrp_geometry cfrp_config ${OpenCV_LIBS})
target_link_libraries(cfrp_sim PRIVATE embree nlohmann_json::nlohmann_json ZLIB::ZLIB)
# The live cell's devices: GigE Vision camera (Aravis fake), illumination (libmodbus), robot motion.
set(sim_live_sources gv_camera_server.cc illumination_server.cc robot_motion_server.cc)
target_sources(cfrp_sim PRIVATE ${sim_live_sources})
target_link_libraries(cfrp_sim PUBLIC cfrp_drivers PRIVATE PkgConfig::ARAVIS PkgConfig::MODBUS)

# Simulated robot pose stream over UDP (binary, RSI, EGM) with faults and ground truth.
set(sim_pose_sources pose_streamer.cc)
target_sources(cfrp_sim PRIVATE ${sim_pose_sources})

# The simulated IR cell (thermography, MODELS.md C): a small target of its own.
cfrp_module(cfrp_sim_ir
  SOURCES thermal_model.cc ir_cell.cc
  DEPS cfrp_geometry cfrp_sim ${OpenCV_LIBS} Threads::Threads)

# Calibration pattern images (chessboard, asymmetric circles) through the camera model.
target_sources(cfrp_sim PRIVATE pattern_render.cc pattern_cell.cc)
target_sources(cfrp_sim PRIVATE pattern_cell_camera.cc)  # the pattern cell camera as a GigE Vision device
target_sources(cfrp_sim PRIVATE seen_surface.cc)  # truth of what a scan saw (eval fibre --full-scan)
