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
# Acceptance 4: eval calib through the real robot-motion and Aravis drivers on 127.0.0.1, then the
# daemon config loads the cell calibration file it wrote (fake GV camera: one per address).
cfrp_test(calib_auto_loopback_test SOURCES auto_loopback_test.cc
  DEPS cfrp_daemon cfrp_sim nlohmann_json::nlohmann_json LABELS integration RESOURCE_LOCK aravis)
target_compile_definitions(calib_auto_loopback_test PRIVATE
  CFRP_INSPECT_BIN="$<TARGET_FILE:cfrp-inspect>" CFRP_INSPECTD="$<TARGET_FILE:cfrp-inspectd>")
add_dependencies(calib_auto_loopback_test cfrp-inspect cfrp-inspectd)
# Acceptance 4, second half (slow: ~7 min at load 6, ~25 at load 15 on 2 cores, mostly the cell's
# pre-rendering): calibrate through the real drivers, then the daemon
# scans the simulated cell with the file it wrote; azimuth error vs the true hand-eye's scan.
add_test(NAME calib_calibrated_scan_check
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/calibrated_scan_check.sh $<TARGET_FILE_DIR:cfrp-inspect>)
set_tests_properties(calib_calibrated_scan_check PROPERTIES LABELS "slow;integration"
  RESOURCE_LOCK aravis SKIP_RETURN_CODE 77 TIMEOUT 3600)
# DS1 method study (docs/calibration.md): a diagnostic program, not a test; not built by default.
add_executable(calib_ds1_methods EXCLUDE_FROM_ALL ds1_methods.cc)
target_link_libraries(calib_ds1_methods PRIVATE cfrp_calib cfrp_warnings)
target_compile_definitions(calib_ds1_methods PRIVATE CFRP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
