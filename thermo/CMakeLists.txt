# thermo: pulsed phase thermography, foreground, glue segmentation, comparison, defect areas.
cfrp_module(cfrp_thermo
  SOURCES ppt.cc heat_index.cc gated_comparison.cc bead_profile.cc segmentation.cc defects.cc
          frequency_choice.cc
          image_memory.cc
  DEPS cfrp_geometry cfrp_mapping ${OpenCV_LIBS} Threads::Threads)
# The PPT inner loop (u16 → float, two multiply-adds per pixel and bin) must vectorise.
set_source_files_properties(ppt.cc PROPERTIES COMPILE_OPTIONS "-O3")
# The defect report of a thermography scan (defects.json, top-view picture).
target_sources(cfrp_thermo PRIVATE defect_report.cc)
target_link_libraries(cfrp_thermo PUBLIC nlohmann_json::nlohmann_json)
