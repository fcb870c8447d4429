cfrp_test(tools_cli_test SOURCES cli_test.cc DEPS cfrp_sim nlohmann_json::nlohmann_json
  ${OpenCV_LIBS} LABELS integration)
target_compile_definitions(tools_cli_test PRIVATE CFRP_INSPECT_BIN="$<TARGET_FILE:cfrp-inspect>")
add_dependencies(tools_cli_test cfrp-inspect)
