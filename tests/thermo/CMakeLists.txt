# tests for thermo (and the simulated IR cell it is evaluated on)
cfrp_test(thermo_ppt_test SOURCES ppt_test.cc DEPS cfrp_thermo cfrp_sim_ir)
cfrp_test(thermo_segmentation_test SOURCES segmentation_test.cc DEPS cfrp_thermo)
cfrp_test(thermo_ir_cell_test SOURCES ir_cell_test.cc DEPS cfrp_thermo cfrp_sim_ir)
