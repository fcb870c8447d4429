# libFuzzer targets, one per pose decoder. The decoders are recompiled here with coverage and
# ASan/UBSan instrumentation; geometry and protobuf are linked uninstrumented.
set(fuzz_flags -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)
list(TRANSFORM pose_protocol_sources PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/../)
add_library(cfrp_pose_protocols_fuzz STATIC ${pose_protocol_sources})
target_include_directories(cfrp_pose_protocols_fuzz PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_options(cfrp_pose_protocols_fuzz PRIVATE ${fuzz_flags})
target_link_libraries(cfrp_pose_protocols_fuzz PUBLIC cfrp_geometry cfrp_egm_proto ZLIB::ZLIB
  PRIVATE cfrp_warnings)

foreach(name binary rsi egm)
  add_executable(fuzz_pose_${name} fuzz_pose_${name}.cc)
  target_compile_options(fuzz_pose_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_options(fuzz_pose_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(fuzz_pose_${name} PRIVATE cfrp_pose_protocols_fuzz cfrp_warnings)
endforeach()
