# Curated warnings (STYLE.md): -Wall -Wextra -Wpedantic everywhere, and a list that are errors.
add_library(cfrp_warnings INTERFACE)
target_compile_options(cfrp_warnings INTERFACE
  -Wall -Wextra -Wpedantic
  -Werror=shadow -Werror=overloaded-virtual -Werror=missing-declarations -Werror=sign-compare
  -Werror=unused-result -Werror=non-virtual-dtor -Werror=pessimizing-move -Werror=reorder
  -Werror=return-type -Werror=switch -Werror=uninitialized -Werror=unused-variable
  -Werror=maybe-uninitialized)

# cfrp_module(NAME SOURCES ... DEPS ...): one library per module folder.
function(cfrp_module name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE cfrp_warnings)
endfunction()

# cfrp_test(NAME SOURCES ... DEPS ... [LABELS ...] [RESOURCE_LOCK ...]): a GoogleTest binary
# registered test by test with ctest, labelled unit by default.
function(cfrp_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;LABELS;RESOURCE_LOCK" ${ARGN})
  if(NOT ARG_LABELS)
    set(ARG_LABELS unit)
  endif()
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest_main GTest::gmock cfrp_warnings)
  target_compile_definitions(${name} PRIVATE
    CFRP_DEFAULT_DATA_DIR="${CFRP_DEFAULT_DATA_DIR}"
    CFRP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  set(props LABELS "${ARG_LABELS}")
  if(ARG_RESOURCE_LOCK)
    list(APPEND props RESOURCE_LOCK "${ARG_RESOURCE_LOCK}")
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${props})
endfunction()
