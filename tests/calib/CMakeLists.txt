# tests for calib
cfrp_test(calib_sensor_calibration_test SOURCES sensor_calibration_test.cc DEPS cfrp_calib)
# The angle LUT and the structure-tensor baseline live in mapping/ but belong to the calibration
# and evaluation work; their tests sit here.
cfrp_test(calib_angle_lut_test SOURCES angle_lut_test.cc DEPS cfrp_mapping)
cfrp_test(calib_structure_tensor_test SOURCES structure_tensor_test.cc DEPS cfrp_mapping)
cfrp_test(calib_hand_eye_test SOURCES hand_eye_test.cc DEPS cfrp_calib)
cfrp_test(calib_intrinsics_test SOURCES intrinsics_test.cc DEPS cfrp_calib)
cfrp_test(calib_part_frame_test SOURCES part_frame_test.cc DEPS cfrp_calib)
cfrp_test(calib_auto_procedure_test SOURCES auto_procedure_test.cc DEPS cfrp_calib)
cfrp_test(calib_pattern_render_test SOURCES pattern_render_test.cc DEPS cfrp_calib)
cfrp_test(calib_handeye_ds1_test SOURCES handeye_ds1_test.cc DEPS cfrp_calib LABELS integration)  # real data; skips when absent
