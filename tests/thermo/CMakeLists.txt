# tests for thermo (and the simulated IR cell it is evaluated on)
cfrp_test(thermo_ppt_test SOURCES ppt_test.cc DEPS cfrp_thermo cfrp_sim_ir)
