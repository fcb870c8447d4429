# tests for store
cfrp_test(store_scan_store_test SOURCES scan_store_test.cc DEPS cfrp_store SQLite::SQLite3)
# Crash test (acceptance 4 of issue 5): the child is a separate executable, killed with SIGKILL.
add_executable(store_crash_child crash_child.cc)
target_link_libraries(store_crash_child PRIVATE cfrp_store cfrp_warnings)
cfrp_test(store_crash_test SOURCES crash_test.cc DEPS cfrp_store LABELS integration)
target_compile_definitions(store_crash_test PRIVATE
  CFRP_CRASH_CHILD="$<TARGET_FILE:store_crash_child>")
add_dependencies(store_crash_test store_crash_child)
# The store with the real FusionMap (bricks round trip, exports).
cfrp_test(store_map_test SOURCES store_map_test.cc DEPS cfrp_store cfrp_mapping cfrp_sim LABELS integration)
