# tests for mapping
cfrp_test(mapping_projector_test SOURCES raster_projector_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_fibre_estimator_test SOURCES fibre_estimator_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_embree_agreement_test SOURCES embree_agreement_test.cc DEPS cfrp_mapping cfrp_sim)
# Own binary: it replaces the global operator new to count allocations.
cfrp_test(mapping_alloc_test SOURCES alloc_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_registration_test SOURCES registration_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_exporters_test SOURCES exporters_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_fusion_map_test SOURCES fusion_map_test.cc DEPS cfrp_mapping)
cfrp_test(mapping_coverage_deviation_test SOURCES coverage_deviation_test.cc DEPS cfrp_mapping cfrp_sim)
cfrp_test(mapping_refinement_test SOURCES refinement_test.cc DEPS cfrp_mapping cfrp_sim cfrp_calib)
cfrp_test(mapping_adaptive_window_test SOURCES adaptive_window_test.cc DEPS cfrp_mapping cfrp_sim cfrp_calib)
