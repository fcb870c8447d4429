# cfrp-bench: one executable, one source file per subcommand.
add_executable(cfrp-bench main.cc render_bench.cc projector_bench.cc register_bench.cc
  fusion_bench.cc)
target_include_directories(cfrp-bench PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(cfrp-bench PRIVATE cfrp_sim cfrp_mapping cfrp_calib nlohmann_json::nlohmann_json
  CLI11::CLI11 cfrp_warnings)
target_compile_definitions(cfrp-bench PRIVATE CFRP_DEFAULT_DATA_DIR="${CFRP_DEFAULT_DATA_DIR}")
# Thermography: PPT and segmentation benchmarks.
target_sources(cfrp-bench PRIVATE thermo_bench.cc)
target_link_libraries(cfrp-bench PRIVATE cfrp_thermo)
