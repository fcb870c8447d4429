# thermo: pulsed phase thermography, foreground, glue segmentation, comparison, defect areas.
cfrp_module(cfrp_thermo
  SOURCES ppt.cc segmentation.cc defects.cc
  DEPS cfrp_geometry cfrp_mapping ${OpenCV_LIBS} Threads::Threads)
# The PPT inner loop (u16 → float, two multiply-adds per pixel and bin) must vectorise.
set_source_files_properties(ppt.cc PROPERTIES COMPILE_OPTIONS "-O3")
