# calib: sensor calibrations (dark frame, flat field, coupon, angle LUT) and their file.
cfrp_module(cfrp_calib
  SOURCES sensor_calibration.cc
  DEPS cfrp_mapping cfrp_sim cfrp_config)
# Camera intrinsics, hand-eye (closed forms + joint refinement), automatic procedure, part frame.
target_sources(cfrp_calib PRIVATE pattern.cc hand_eye.cc intrinsics.cc calibration_file.cc part_frame.cc auto_procedure.cc)
target_link_libraries(cfrp_calib PUBLIC ${OpenCV_LIBS})
