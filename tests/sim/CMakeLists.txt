# tests for sim
cfrp_test(sim_parts_test SOURCES parts_test.cc fibre_field_test.cc DEPS cfrp_sim)
