# calib: sensor calibrations (dark frame, flat field, coupon, angle LUT) and their file.
cfrp_module(cfrp_calib
  SOURCES sensor_calibration.cc
  DEPS cfrp_mapping cfrp_sim cfrp_config)
