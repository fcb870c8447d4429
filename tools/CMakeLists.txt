add_executable(cfrp-inspect main.cc sim_commands.cc)
target_include_directories(cfrp-inspect PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(cfrp-inspect PRIVATE cfrp_sim CLI11::CLI11 cfrp_warnings)
