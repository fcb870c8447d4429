add_executable(cfrp-inspect main.cc part_args.cc sim_commands.cc eval_fibre.cc eval_map.cc
  report_commands.cc eval_sync.cc)
target_include_directories(cfrp-inspect PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(cfrp-inspect PRIVATE cfrp_sim cfrp_mapping nlohmann_json::nlohmann_json CLI11::CLI11 cfrp_warnings)
target_link_libraries(cfrp-inspect PRIVATE cfrp_calib)
target_link_libraries(cfrp-inspect PRIVATE cfrp_store)
target_sources(cfrp-inspect PRIVATE sim_cell.cc)
target_link_libraries(cfrp-inspect PRIVATE cfrp_daemon cfrp_drivers)  # eval sync
target_sources(cfrp-inspect PRIVATE calib_commands.cc eval_calib.cc)  # calib …, eval calib
target_sources(cfrp-inspect PRIVATE eval_thermo.cc)
target_link_libraries(cfrp-inspect PRIVATE cfrp_thermo cfrp_sim_ir)  # eval thermo
target_sources(cfrp-inspect PRIVATE view_command.cc)  # view (DDS subscriber)
target_sources(cfrp-inspect PRIVATE eval_daemon.cc)  # eval daemon
