# tests for sim
cfrp_test(sim_parts_test SOURCES parts_test.cc fibre_field_test.cc DEPS cfrp_sim)
cfrp_test(sim_renderer_test SOURCES renderer_test.cc DEPS cfrp_sim)
cfrp_test(sim_scan_path_test SOURCES scan_path_test.cc DEPS cfrp_sim)
cfrp_test(sim_config_test SOURCES sim_config_test.cc DEPS cfrp_sim)
cfrp_test(sim_seen_surface_test SOURCES seen_surface_test.cc DEPS cfrp_sim)
